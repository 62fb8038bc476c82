"""gvdepth_node: live fused depth, per-cue depth and uncertainty, and a point cloud from Image + CameraInfo.

A thin rclpy layer over :class:`gvdepth_core.inference.predictor.Predictor`: message conversions come from
:mod:`gvdepth_ros.conversions` (outputs are published as bytes from :mod:`gvdepth_ros.cdr`), pairing from
:mod:`gvdepth_ros.sync`, parameters from
:mod:`gvdepth_ros.settings`. Subscription callbacks only pair and enqueue; worker threads
(``inference_workers``) run inference and publish `depth`, in arrival order (:mod:`gvdepth_ros.ordering`),
and a publisher thread sends the other outputs, so DDS callbacks never block. Every incoming frame is
either published or counted as dropped with a reason on /diagnostics.
"""
from __future__ import annotations

import contextlib
import queue
import sys
import threading
import time
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, LaserScan, PointCloud2

from gvdepth_core.inference.checkpoint import CheckpointError, bundled_checkpoint
from gvdepth_core.inference.gate import applied_gate
from gvdepth_core.inference.predictor import (SUPPORTED_ENCODINGS, InputError, Prediction, Predictor, image_to_rgb8,
                                             responsive_gil, usable_backend)
from gvdepth_core.temporal.temporal_depth import TemporalDepth
from gvdepth_core.inference.colour import colorize_depth
from gvdepth_core.inference.rectify import RectifierCache
from gvdepth_core.inference.scan import ground_from_optical, obstacle_scan
from gvdepth_core.geometry.transforms import mounting_from_transform

from .cdr import image_bytes, serialize_pointcloud2
from .tf import TfError, TransformBuffer
from .conversions import (DEPTH_CAMERA_INFO_TOPIC, DEPTH_TOPICS, POINTS_TOPIC, SCAN_TOPIC, CameraInfoMismatch,
                          UndecodableImage, UnsupportedLens, camera_info_fields, depth_topic_map, is_compressed,
                          laser_scan_fields, message_to_array, pointcloud2_fields, prediction_points, rectified_input,
                          scan_frame_name, static_transform_message)
from .motion import camera_pose
from .odometry import PitchHistory, PoseHistory
from .settings import PARAMETERS, SPECS, NodeSettings, scan_config, temporal_config, validate
from .stats import FrameStats
from .sync import StampSync, stamp_to_ns
from .workers import WorkerPool

NODE_NAME = "gvdepth_node"
#: Input encodings: the predictor's, plus 16UC1 read as mono16.
INPUT_ENCODINGS = SUPPORTED_ENCODINGS + ("16UC1",)


#: what ``ground_frame`` needs and PyPI's rclpy wheels lack
TF_MESSAGES_MISSING = ("ground_frame is set, but tf2_msgs cannot be imported: PyPI's rclpy wheels do not have it. "
                       "Run the node in a ROS 2 install with tf2_msgs (apt: ros-jazzy-tf2-msgs), or leave ground_frame "
                       "empty and set camera_height and camera_pitch (`gvdepth calibrate BAG --ground-frame FRAME "
                       "--write-params FILE` reads them from a bag's /tf_static)")


def tf_message_type():
    """tf2_msgs/TFMessage, or a clear error saying what to do without it."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError as err:
        raise RuntimeError(TF_MESSAGES_MISSING) from err
    return TFMessage


class FrameRejected(Exception):
    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


def build_predictor(settings: NodeSettings, warn=None) -> Predictor:
    checkpoint = settings.checkpoint or bundled_checkpoint()
    if not checkpoint:
        raise CheckpointError("no checkpoint given and no bundled model is installed; set the 'checkpoint' parameter")
    backend = usable_backend(settings.backend, checkpoint, warn) if settings.device == "cpu" else settings.backend
    return Predictor(checkpoint, backend=backend, device=settings.device, threads=settings.threads,
                     inference_height=settings.inference_height, max_depth_m=settings.max_depth,
                     warn=warn)


def _descriptor(spec) -> ParameterDescriptor:
    desc = ParameterDescriptor(name=spec.name, description=spec.description, read_only=spec.read_only)
    if spec.choices:
        desc.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.low is not None and spec.kind is float:
        desc.floating_point_range = [FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high))]
    elif spec.low is not None and spec.kind is int:
        desc.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high))]
    return desc


class DepthPipeline:
    """What the plain and the managed node share, as the steps of a lifecycle: :meth:`_load` (parameters validated,
    the model loaded) and :meth:`_open_outputs` (publishers, diagnostics, the worker and publisher threads) configure;
    :meth:`_open_inputs` (the subscriptions) activates; :meth:`_close_inputs` deactivates; :meth:`_close_outputs`
    cleans up. The plain node runs the first three at construction."""

    def _declare(self) -> None:
        self.stats = FrameStats()
        self._settings: NodeSettings | None = None
        self._predictor: Predictor | None = None
        self._lock = threading.Lock()  # guards settings/predictor swaps, the sync and odometry state
        self._last_log: dict[str, tuple[float, int]] = {}
        self._inputs: list = []
        self._outputs: list = []
        self._workers = None
        self._active = False
        self._scan_tf = "off"
        self._rectifiers = RectifierCache()
        self._transforms = TransformBuffer()
        self._roll = float("nan")
        self._poses = PoseHistory()  # odometry's full pose, for the temporal filter's motion
        self._temporal: dict[str, TemporalDepth] = {}  # per camera frame: each stream's own history
        self._temporal_last: dict[str, str] = {}  # the latest frame's temporal diagnostics
        self._temporal_resets = 0
        self._tf_motion = False  # /tf is subscribed for the temporal filter
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, _descriptor(spec))
        self.add_pre_set_parameters_callback(self._count_bad_parameters)
        self.add_on_set_parameters_callback(self._on_parameters)

    def _load(self) -> None:
        """Validate the parameters and load the model: a bad checkpoint or value fails here, with the reason."""
        values = {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}
        problems = [reason for name, value in values.items() if (reason := validate(name, value))]
        settings = NodeSettings(**{k: float(v) if SPECS[k].kind is float else v for k, v in values.items()}) \
            if not problems else None
        if settings is not None:
            try:
                scan_config(settings)
            except ValueError as err:
                problems.append(str(err))
        if problems:
            raise ValueError("invalid parameters: " + "; ".join(problems))
        if settings.ground_frame:
            tf_message_type()  # before the model: say at once what is missing
        if settings.temporal and settings.ego_motion == "tf":
            try:
                tf_message_type()
            except RuntimeError as err:
                raise RuntimeError("ego_motion is tf: " + str(err).replace("ground_frame is set, but ", "", 1)) from err
        predictor = build_predictor(settings, self.get_logger().warning)
        with self._lock:
            self._settings, self._predictor = settings, predictor
            self._sync = self._make_sync(settings)
            self._odometry = self._make_odometry(settings)
            self._pose = (settings.camera_height, settings.camera_pitch,
                          "parameter" if not settings.ground_frame else "waiting for tf")

    def _open_outputs(self) -> None:
        s = self._settings
        out_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)
        self._depth_pubs = {topic: self.create_publisher(Image, topic, out_qos) for topic in DEPTH_TOPICS}
        self._depth_info_pub = self.create_publisher(CameraInfo, DEPTH_CAMERA_INFO_TOPIC, out_qos)
        self._points_pub = self.create_publisher(PointCloud2, POINTS_TOPIC, out_qos)
        self._preview_pub = self.create_publisher(Image, "depth_preview", out_qos)
        self._scan_pub = self.create_publisher(LaserScan, SCAN_TOPIC, out_qos)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._outputs = [*self._depth_pubs.values(), self._depth_info_pub, self._points_pub, self._preview_pub,
                         self._scan_pub, self._diag_pub]
        self._tf_pub = None
        self._scan_tf = "off"
        if s.publish_scan_tf:
            try:
                from tf2_msgs.msg import TFMessage
            except ImportError:  # rclpy from PyPI wheels has no tf2_msgs: the user publishes the transform
                self._scan_tf = "not published: tf2_msgs is not installed (publish it yourself, docs/node.md)"
            else:
                latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
                self._tf_pub = self.create_publisher(TFMessage, "/tf_static", latched)
                self._outputs.append(self._tf_pub)
                self._scan_tf = "on the first frame"
        self._diag_timer = self.create_timer(s.diagnostics_period, self._publish_diagnostics)
        self._scan_frames: set[tuple[str, float, float]] = set()

        # Two stages: workers run inference and publish `depth` at once; the publisher resamples and
        # publishes the other outputs while the workers already run the next frames. The one-slot hand-off
        # makes a worker wait rather than drop when the publisher falls behind. With several workers,
        # frames overlap on the cores the publisher and DDS leave idle (one thread each scales better
        # than intra-op threads for these small convolutions; see docs/results/node_benchmark.md), and leave
        # in arrival order.
        self._outbox: queue.Queue = queue.Queue(maxsize=1)
        self._publisher = threading.Thread(target=self._publish_outputs, name="gvdepth-publisher", daemon=True)
        self._publisher.start()
        self._workers = WorkerPool(s.inference_workers, self._process, self._failed, self._drop)

    def _open_inputs(self) -> None:
        s = self._settings
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=s.qos_depth,
                         reliability=ReliabilityPolicy.BEST_EFFORT if s.qos_reliability == "best_effort"
                         else ReliabilityPolicy.RELIABLE)
        if s.image_transport == "compressed":  # image_transport's naming: the base topic (after remapping) + /compressed
            image = self.create_subscription(CompressedImage, self.resolve_topic_name("image") + "/compressed",
                                             self._on_image, qos)
        else:
            image = self.create_subscription(Image, "image", self._on_image, qos)
        self._inputs = [image, self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, qos)]
        wants_odometry = s.temporal and s.ego_motion in ("auto", "odom")
        if s.use_odometry_pitch or wants_odometry:
            self._inputs.append(self.create_subscription(Odometry, "odom", self._on_odometry, qos))
        self._tf_motion = s.temporal and s.ego_motion in ("auto", "tf") and self._tf_available()
        if s.ground_frame or self._tf_motion:
            TFMessage = tf_message_type()
            static = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self._inputs += [self.create_subscription(TFMessage, "/tf_static", self._on_tf_static, static),
                             self.create_subscription(TFMessage, "/tf", self._on_tf, 100)]
        self._active = True
        self.get_logger().info(
            f"active: {self._predictor.backend} on {s.device}, {s.inference_workers} worker(s) of {s.threads} thread(s), "
            f"inference height {self._predictor.inference_height.describe(self._predictor.band)}"
            f"{' (the model’s)' if s.inference_height == -1 else ''}, "
            f"{s.image_transport} images, "
            + (f"h and pitch from tf ({s.ground_frame} -> the image's frame)" if s.ground_frame
               else f"h={s.camera_height} m, pitch={s.camera_pitch} rad")
            + (", odometry pitch on" if s.use_odometry_pitch else "")
            + (f", temporal on (motion: {s.ego_motion}{'' if self._tf_motion or s.ego_motion != 'auto' else ', no /tf: odometry, then the camera'})"
               if s.temporal else ""))

    @staticmethod
    def _tf_available() -> bool:
        try:
            tf_message_type()
        except RuntimeError:
            return False
        return True

    def _close_inputs(self) -> None:
        """No new frames: subscriptions go, and frames still in flight are dropped as ``inactive`` (counted)."""
        self._active = False
        for subscription in self._inputs:
            self.destroy_subscription(subscription)
        self._inputs = []
        self._temporal.clear()  # an active node again starts each stream afresh

    def _close_outputs(self) -> None:
        self.stop()
        if getattr(self, "_diag_timer", None) is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        for publisher in self._outputs:
            self.destroy_publisher(publisher)
        self._outputs = []
        with self._lock:
            self._predictor = None

    # ---- parameters -----------------------------------------------------------------------------
    @staticmethod
    def _make_odometry(s: NodeSettings) -> PitchHistory:
        return PitchHistory(None if s.odometry_rest_from_first else s.odometry_rest_pitch, s.odometry_max_pitch_change)

    @staticmethod
    def _make_sync(s: NodeSettings) -> StampSync:
        return StampSync(slop_ns=int(s.sync_slop * 1e9), wait_ns=int(s.camera_info_wait * 1e9))

    def _count_bad_parameters(self, params: list[Parameter]) -> list[Parameter]:
        # Runs before rclpy applies the descriptors' ranges, so that every rejected value is counted.
        for p in params:
            reason = validate(p.name, p.value) if p.name in SPECS else None
            if reason is None and p.name in SPECS and SPECS[p.name].read_only and self._settings is not None:
                reason = f"{p.name} is read-only: set it at start-up"
            if reason:
                self.stats.reject("parameter", reason)
                self.get_logger().warning(f"parameter change rejected: {reason}")
        return params

    def _on_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for p in params:
            if p.name not in SPECS:
                continue
            reason = validate(p.name, p.value) or (f"{p.name} is read-only: set it at start-up"
                                                   if SPECS[p.name].read_only and self._settings is not None else None)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            changes[p.name] = float(p.value) if SPECS[p.name].kind is float else p.value
        if not changes or self._settings is None:  # unconfigured: configure reads the parameters
            return SetParametersResult(successful=True)
        new = self._settings.changed(**changes)
        try:
            scan_config(new)
        except ValueError as err:
            self.stats.reject("parameter", str(err))
            return SetParametersResult(successful=False, reason=str(err))
        predictor = self._predictor
        if new.predictor_key() != self._settings.predictor_key() or new.max_depth != self._settings.max_depth:
            try:
                predictor = build_predictor(new, self.get_logger().warning)
            except Exception as err:  # a missing checkpoint, a backend that cannot start, ...
                reason = f"cannot build the predictor: {err}"
                self.stats.reject("parameter", reason)
                return SetParametersResult(successful=False, reason=reason)
        with self._lock:
            if new.sync_slop != self._settings.sync_slop or new.camera_info_wait != self._settings.camera_info_wait:
                self._sync = self._make_sync(new)
            if (new.odometry_rest_from_first, new.odometry_rest_pitch, new.odometry_max_pitch_change) != \
                    (self._settings.odometry_rest_from_first, self._settings.odometry_rest_pitch,
                     self._settings.odometry_max_pitch_change):
                self._odometry = self._make_odometry(new)
            if temporal_config(new) != temporal_config(self._settings) or new.temporal != self._settings.temporal \
                    or new.predictor_key() != self._settings.predictor_key():
                self._temporal.clear()  # a new filter (or model) starts every stream's history afresh
            self._settings, self._predictor = new, predictor
        self.get_logger().info("parameters changed: " + ", ".join(f"{k}={v!r}" for k, v in changes.items()))
        return SetParametersResult(successful=True)

    # ---- subscriptions: pair, enqueue, never block ---------------------------------------------------------
    def _on_image(self, msg: Image) -> None:
        self.stats.frame_in()
        with self._lock:
            pairs = self._sync.add_image(stamp_to_ns(msg.header.stamp), msg) + self._sync.expire()
        self._dispatch(pairs)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        with self._lock:
            pairs = self._sync.add_info(stamp_to_ns(msg.header.stamp), msg)
        self._dispatch(pairs)

    def _on_tf_static(self, msg) -> None:
        with self._lock:
            self._transforms.add_static(msg)

    def _on_tf(self, msg) -> None:
        with self._lock:
            self._transforms.add_dynamic(msg)

    def _on_odometry(self, msg: Odometry) -> None:
        self.stats.odometry_received()
        s = self._settings
        try:
            if s.use_odometry_pitch:
                self._odometry.add(msg)
            if s.temporal and s.ego_motion in ("auto", "odom"):
                self._poses.add(msg)
        except InputError as err:
            self._reject_odometry(str(err))

    def _reject_odometry(self, reason: str) -> None:
        self.stats.reject("odometry", f"odometry ignored: {reason}")
        self.get_logger().warning(f"odometry ignored: {reason}", throttle_duration_sec=1.0)

    def _dispatch(self, pairs) -> None:
        for pair in pairs:
            if pair.info is None:
                self._drop("no_camera_info", f"image {pair.stamp_ns * 1e-9:.3f}: {pair.reason}")
                continue
            s = self._settings
            self._workers.submit((pair.image, pair.info, time.perf_counter()), s.queue_policy, s.queue_size)

    def _drop(self, reason: str, detail: str, log: bool = True) -> None:
        self.stats.drop(reason, detail)
        if not (log and detail):
            return
        # one line per rejected frame, but at most one a second per reason (a camera with the wrong encoding
        # would otherwise log at frame rate); the count on /diagnostics is exact either way
        now = time.monotonic()
        with self._lock:
            last, suppressed = self._last_log.get(reason, (-1e9, 0))
            if now - last < 1.0:
                self._last_log[reason] = (last, suppressed + 1)
                return
            self._last_log[reason] = (now, 0)
        more = f" (+{suppressed} more in the last second)" if suppressed else ""
        self.get_logger().warning(f"frame dropped ({reason}): {detail}{more}")

    # ---- one frame, on a worker ------------------------------------------------------------------
    def _failed(self, frame, err: Exception) -> None:
        if isinstance(err, FrameRejected):
            self._drop(err.reason, str(err))
        else:  # keep serving: an unexpected failure costs one frame, counted
            self._drop("inference_error", f"{type(err).__name__}: {err}")

    def _camera_pose(self, s: NodeSettings, stamp_ns: int, frame_id: str) -> tuple[float, float, str]:
        height, pitch, source = s.camera_height, s.camera_pitch, "parameter"
        if s.ground_frame:
            try:
                with self._lock:
                    transform = self._transforms.lookup(s.ground_frame, frame_id)
            except TfError as err:
                raise FrameRejected("no_ground_transform", f"{s.ground_frame} -> {frame_id!r}: {err}") from err
            height, pitch, self._roll = mounting_from_transform(transform)
            source = "tf"
        if not s.use_odometry_pitch:
            return height, pitch, source
        pitch, source = self._odometry.pitch_at(stamp_ns, pitch, s.odometry_timeout)  # the change on top of tf's
        return height, pitch, source

    def _process(self, frame: tuple[Image, CameraInfo, float], ticket: int) -> None:
        msg, info, ready = frame
        with self._lock:
            s, predictor = self._settings, self._predictor
        if not self._active or predictor is None:
            raise FrameRejected("inactive", "the node was deactivated while the frame waited")
        compressed = is_compressed(msg)
        if not compressed and msg.encoding not in INPUT_ENCODINGS:
            raise FrameRejected("unsupported_encoding", f"encoding {msg.encoding!r} is not one of {', '.join(INPUT_ENCODINGS)}")
        if not compressed:
            self._check_size(msg.width, msg.height, s)
        try:  # a compressed image decodes here, on the worker, never on the executor thread
            array, encoding = message_to_array(msg)
        except UndecodableImage as err:
            raise FrameRejected("undecodable_image", str(err)) from err
        except InputError as err:
            raise FrameRejected("bad_image", str(err)) from err
        if compressed:
            self._check_size(array.shape[1], array.shape[0], s)
        stamp = stamp_to_ns(msg.header.stamp)
        height_m, pitch_rad, source = self._camera_pose(s, stamp, msg.header.frame_id)
        self._pose = (height_m, pitch_rad, source)
        try:
            frame = rectified_input(array, encoding, info, height_m=height_m, pitch_rad=pitch_rad,
                                    use_projection=s.use_projection_matrix, rectifiers=self._rectifiers,
                                    rectified=s.rectified_input)
        except CameraInfoMismatch as err:
            raise FrameRejected("camera_info_mismatch", str(err)) from err
        except UnsupportedLens as err:
            raise FrameRejected("unsupported_distortion", str(err)) from err
        except InputError as err:
            raise FrameRejected("bad_camera_info", str(err)) from err
        array, camera = frame.array, frame.camera
        wanted = [t for t, pub in self._depth_pubs.items() if pub.get_subscription_count()]
        want_info = "depth" in wanted or self._depth_info_pub.get_subscription_count() > 0
        want_points = self._points_pub.get_subscription_count() > 0
        want_preview = self._preview_pub.get_subscription_count() > 0
        want_scan = self._scan_pub.get_subscription_count() > 0 or self._tf_pub is not None and not self._scan_frames
        if not (wanted or want_info or want_points or want_preview or want_scan):
            raise FrameRejected("no_subscribers", "")
        pred = predictor.predict(array, camera, encoding)
        gate = applied_gate(s.depth_max_relative_uncertainty, predictor.recommended_gate)
        depth = None
        if not s.temporal:
            if gate > 0:  # every output that shows the fused depth shows the gated one
                pred.depth = depth_topic_map(pred, "depth", gate)
            depth = image_bytes(msg.header, pred.depth, "32FC1") if "depth" in wanted else None  # before the wait
        rgb = image_to_rgb8(array, encoding) if s.temporal else None
        with self._workers.turn(ticket):
            if s.temporal:  # in arrival order: each frame's history is the frames before it
                pred = self._temporal_step(s, msg.header.frame_id, stamp, rgb, pred)
                if gate > 0:
                    pred.depth = depth_topic_map(pred, "depth", gate)
                depth = image_bytes(msg.header, pred.depth, "32FC1") if "depth" in wanted else None
            if depth is not None:  # first, so that latency is inference plus one message
                self._depth_pubs["depth"].publish(depth)
            if want_info:  # the (rectified) pinhole camera of every depth map, for depth_image_proc and RViz
                self._depth_info_pub.publish(self._depth_camera_info(msg, pred.camera))
            # frame paired -> depth sent: what the node adds to the transport, as diagnostics' latency_ms; and from
            # the image's stamp (ROS time), what the depth's consumer sees
            latency_ms = (time.perf_counter() - ready) * 1000.0
            stamp_latency_ms = (self.get_clock().now().nanoseconds - stamp) / 1e6
            points_gate = applied_gate(s.points_max_relative_uncertainty, predictor.recommended_gate)
            self._outbox.put((msg, pred, array, encoding, s, [t for t in wanted if t != "depth"], want_points,
                              points_gate, want_preview, want_scan, gate, latency_ms, stamp_latency_ms))

    def _temporal_step(self, s: NodeSettings, frame_id: str, stamp: int, rgb: np.ndarray, pred: Prediction) -> Prediction:
        """The frame through its camera's temporal filter, with the camera's pose from /tf or odometry where the
        robot has one for the stamp (else the camera's images, or a restart)."""
        temporal = self._temporal.get(frame_id)
        if temporal is None:
            temporal = self._temporal[frame_id] = TemporalDepth(temporal_config(s), s.ego_motion)
        with self._lock:
            pose, source, why = camera_pose(s.ego_motion, frame_id, stamp, pred.network_camera,
                                            self._transforms if self._tf_motion else None,
                                            self._poses if s.ego_motion in ("auto", "odom") else None,
                                            s.temporal_world_frame, s.odometry_timeout)
        step = temporal.update(pred, stamp, rgb, pose, source if pose is not None else "tf")
        diagnostics = step.diagnostics()
        if step.step.reset:
            self._temporal_resets += 1
        self._temporal_last = {f"temporal.{k}": str(v) for k, v in diagnostics.items()
                               if k in ("ego_motion", "reset", "history_share", "stereo_pixels", "keyframe_baseline_m",
                                        "temporal_ms", "pixel_resets")}
        self._temporal_last["temporal.no_pose"] = why
        return step.prediction

    def _publish_outputs(self) -> None:
        while (job := self._outbox.get()) is not None:
            (msg, pred, array, encoding, s, topics, want_points, points_gate, want_preview, want_scan, depth_gate,
             latency_ms, stamp_latency_ms) = job
            try:
                for topic in topics:
                    self._depth_pubs[topic].publish(image_bytes(msg.header, depth_topic_map(pred, topic), "32FC1"))
                if want_points:
                    self._points_pub.publish(self._point_cloud(msg, pred, array, encoding, s, points_gate))
                if want_preview:
                    preview = colorize_depth(pred.depth, max_depth=s.max_depth)
                    self._preview_pub.publish(image_bytes(msg.header, preview, "bgr8"))
                if want_scan:
                    self._publish_scan(msg, pred, s, depth_gate)
            except Exception as err:  # counted like any failed frame; the next one is published as usual
                self._drop("publish_error", f"{type(err).__name__}: {err}")
                continue
            self.stats.frame_out(pred.inference_ms, latency_ms, stamp_latency_ms)

    @staticmethod
    def _check_size(width: int, height: int, s: NodeSettings) -> None:
        if width < 2 or height < 2 or width * height > s.max_image_pixels:
            raise FrameRejected("bad_image_size", f"image {width}x{height} is outside 2x2 .. "
                                                  f"max_image_pixels={s.max_image_pixels}")

    @staticmethod
    def _depth_camera_info(msg, camera) -> CameraInfo:
        fields = camera_info_fields(camera)
        info = CameraInfo(**{k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in fields.items()})
        info.header = msg.header
        return info

    @staticmethod
    def _point_cloud(msg: Image, pred: Prediction, array: np.ndarray, encoding: str, s: NodeSettings,
                     gate: float) -> bytes:
        points = prediction_points(pred, array, encoding, stride=s.points_stride, max_range=s.points_max_range,
                                   max_relative_uncertainty=gate, rgb=s.points_rgb,
                                   organized=s.points_organized)
        return serialize_pointcloud2(msg.header, pointcloud2_fields(points, copy=False))

    def _publish_scan(self, msg: Image, pred: Prediction, s: NodeSettings, gate: float) -> None:
        """``obstacle_scan`` from the published depth (gated as it is) at the network's resolution, in the ground frame
        under the camera, stamped as the image; its frame's transform from the optical frame goes on /tf_static
        (once per frame name and pose)."""
        frame = scan_frame_name(msg.header.frame_id, s.scan_frame_id)
        if self._tf_pub is not None:
            # the mounting (parameters, or tf's to 0.1 mm / 0.1 mrad), not odometry's pitch: a latched message per change
            height, pitch = (round(pred.camera.height_m, 4), round(pred.camera.pitch_rad, 4)) if s.ground_frame else \
                (s.camera_height, s.camera_pitch)
            key = (frame, height, pitch)
            if key not in self._scan_frames:
                mounting = pred.camera.with_pose(height, pitch)
                self._tf_pub.publish(static_transform_message(msg.header, frame, np.linalg.inv(ground_from_optical(mounting))))
                self._scan_frames.add(key)
                self._scan_tf = f"{msg.header.frame_id} -> {frame} on /tf_static"
        if self._scan_pub.get_subscription_count() == 0:
            return
        scan = obstacle_scan(pred.network_gated_depth(gate), pred.network_camera, scan_config(s), stride=s.scan_stride)
        out = LaserScan(**laser_scan_fields(scan))
        out.header.stamp, out.header.frame_id = msg.header.stamp, frame
        self._scan_pub.publish(out)

    # ---- diagnostics and shutdown ----------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        with self._lock:
            expired = self._sync.expire()
        self._dispatch(expired)
        values = self.stats.snapshot()
        height_m, pitch_rad, source = self._pose
        s = self._settings
        values.update(camera_height=f"{height_m:.4f}", camera_pitch=f"{pitch_rad:.6f}", pose_source=source,
                      camera_roll="" if self._roll != self._roll else f"{self._roll:.6f}", image_transport=s.image_transport,
                      backend=(self._predictor or s).backend, queue_policy=s.queue_policy, scan_frame_tf=self._scan_tf,
                      active=str(self._active).lower())
        values["temporal"] = "on" if s.temporal else "off"
        if s.temporal:
            values.update(self._temporal_last, **{"temporal.restarts": str(self._temporal_resets)})
        predictor = self._predictor
        if predictor is None:
            return
        values["inference_height"] = predictor.inference_height.describe(predictor.band)
        if predictor.band is not None:
            values["model_band"] = "{}-{}".format(*predictor.band.train_heights)
        values["resolution_warning"] = predictor.out_of_band or ""
        dropped = int(values["frames_dropped"]) - int(values.get("dropped.no_subscribers", 0))
        level = DiagnosticStatus.OK
        message = f"{values['frames_out']} of {values['frames_in']} frames published"
        expected = ("parameter", "odometry", "tf")
        if dropped or source not in expected:
            level = DiagnosticStatus.WARN
            message += f", {dropped} dropped" + (f", pitch from {source}" if source not in expected else "")
        if predictor.out_of_band:
            level = DiagnosticStatus.WARN
            message += ", inference height outside the model's training band"
        status = DiagnosticStatus(level=level, name=f"{self.get_name()}: depth", message=message,
                                  hardware_id=s.device, values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)

    def stop(self) -> None:
        """End the worker and publisher threads (what they hold is published first); idempotent."""
        if self._workers is None:
            return
        self._workers.stop()
        with contextlib.suppress(queue.Full):  # the publisher drains what the worker handed over, then ends
            self._outbox.put(None, timeout=10.0)
        self._publisher.join(timeout=10.0)
        self._workers = None


class DepthNode(DepthPipeline, Node):
    """The plain node: configured and active from construction to shutdown."""

    def __init__(self, **kwargs: Any):
        Node.__init__(self, NODE_NAME, **kwargs)
        self._declare()
        self._load()
        self._open_outputs()
        self._open_inputs()


class LifecycleDepthNode(DepthPipeline, LifecycleNode):
    """The managed node (Nav2's lifecycle): configure loads the model and creates the outputs, activate subscribes,
    deactivate unsubscribes, cleanup releases everything; outputs only while active."""

    def __init__(self, **kwargs: Any):
        LifecycleNode.__init__(self, NODE_NAME, **kwargs)
        self._declare()

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._load()
            self._open_outputs()
        except Exception as err:  # a bad checkpoint or parameter: the transition fails, the node stays unconfigured
            self.get_logger().error(f"configure failed: {err}")
            self._close_outputs()
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._open_inputs()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close_inputs()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close_inputs()
        self._close_outputs()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self.on_cleanup(state)


#: glibc mallopt parameters
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -3, -8
#: blocks below this come from the heap, which keeps its pages: every per-frame array (a 1.4 MB image, 1.9 MB maps)
HEAP_MMAP_THRESHOLD = 32 * 1024 * 1024
#: the heap gives memory back above this much free at its top
HEAP_TRIM_THRESHOLD = 64 * 1024 * 1024


def tune_heap() -> None:
    """glibc's heap, set for a long-running multi-threaded process of megabyte arrays: every block below 32 MB from
    the heap, which keeps its pages (trimmed only beyond 64 MB free), and two arenas instead of eight per core.

    Why: a mapped block is unmapped when freed, so each of the ~40 megabyte arrays a frame allocates (maps,
    serialized messages, the received image) faulted its pages in again. Measured on the 2-core VM at 10 Hz with every
    output subscribed (docs/results/node_benchmark.md): the node took 1.60 cores and published 9.4-9.9 Hz with
    stamp -> depth p95 ~310 ms when blocks from 128 kB were mapped; 1.1 cores, 10.0 Hz and p95 ~115 ms with this,
    for ~70 MB more RSS (340 -> 410 MB). Environment variables MALLOC_MMAP_THRESHOLD_, MALLOC_TRIM_THRESHOLD_ and
    MALLOC_ARENA_MAX still win; a no-op off glibc."""
    import ctypes
    import os

    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return
    for name, parameter, value in (("MALLOC_MMAP_THRESHOLD_", _M_MMAP_THRESHOLD, HEAP_MMAP_THRESHOLD),
                                   ("MALLOC_TRIM_THRESHOLD_", _M_TRIM_THRESHOLD, HEAP_TRIM_THRESHOLD),
                                   ("MALLOC_ARENA_MAX", _M_ARENA_MAX, 2)):
        if name not in os.environ:
            libc.mallopt(parameter, value)


def main(argv: list[str] | None = None, lifecycle: bool = False) -> int:
    tune_heap()
    rclpy.init(args=argv if argv is not None else sys.argv)
    try:
        node = LifecycleDepthNode() if lifecycle else DepthNode()
    except Exception as err:  # bad checkpoint or parameters: one clear line, non-zero exit
        print(f"gvdepth_node: cannot start: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    # One executor thread: callbacks only pair and enqueue, and inference runs in the node's own worker.
    # (rclpy's MultiThreadedExecutor busy-polls while a callback of a busy group is ready: a core at 85%.)
    # A parameter change that rebuilds the predictor blocks this thread for its build time.
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        with responsive_gil():  # the worker, the publisher and this thread share one GIL
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A signal shuts the context down while spin() builds its wait set: rcl reports the invalid context
        # as an error. That is the shutdown we asked for; anything else is not.
        if rclpy.ok():
            raise
    finally:
        node.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def lifecycle_main(argv: list[str] | None = None) -> int:
    """gvdepth_lifecycle_node: the managed node, unconfigured until a lifecycle manager configures it."""
    return main(argv, lifecycle=True)


if __name__ == "__main__":
    sys.exit(main())

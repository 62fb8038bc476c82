"""A DDS peer of the node for tests and benchmarks: runs gvdepth_node as a subprocess in its own ROS domain,
publishes inputs to it and collects everything it publishes.

Discovery stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and uses the project's Fast DDS
profile, so large reliable messages do not stall.
"""
from __future__ import annotations

import itertools
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, LaserScan, PointCloud2

from gvdepth_core.geometry.formulas import Camera

from gvdepth_ros.conversions import array_to_image_fields, camera_info_fields

FASTDDS_PROFILE = Path(__file__).resolve().parents[1] / "params" / "fastdds.xml"
OUTPUT_TOPICS = {"depth": Image, "depth_focal": Image, "depth_vertical": Image, "uncertainty_focal": Image,
                 "uncertainty_vertical": Image, "points": PointCloud2, "depth_preview": Image,
                 "obstacle_scan": LaserScan, "depth/camera_info": CameraInfo}
_domains = itertools.count((os.getpid() * 7) % 100)


def next_domain_id() -> int:
    """A ROS domain id not used before by this process (1..200)."""
    return 1 + next(_domains) % 200


def ros_environment(domain_id: int) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    if FASTDDS_PROFILE.is_file():
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)
    return env


def stamp(ns: int):
    from builtin_interfaces.msg import Time

    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def image_message(array: np.ndarray, encoding: str, stamp_ns: int, frame_id: str = "camera_optical") -> Image:
    msg = Image(**array_to_image_fields(array, encoding))
    msg.header.stamp, msg.header.frame_id = stamp(stamp_ns), frame_id
    return msg


def compressed_message(bgr_or_grey: np.ndarray, stamp_ns: int, frame_id: str = "camera_optical",
                       codec: str = "jpeg") -> CompressedImage:
    """What image_transport's compressed plugin publishes for a bgr8 (or mono8) image: JPEG (quality 95) or PNG."""
    import cv2

    ok, data = cv2.imencode(".jpg" if codec == "jpeg" else ".png", bgr_or_grey,
                            [cv2.IMWRITE_JPEG_QUALITY, 95] if codec == "jpeg" else [])
    assert ok
    encoding = "bgr8" if bgr_or_grey.ndim == 3 else "mono8"
    msg = CompressedImage(format=f"{encoding}; {codec} compressed {encoding}", data=data.tobytes())
    msg.header.stamp, msg.header.frame_id = stamp(stamp_ns), frame_id
    return msg


def header_stamp_ns(serialized: bytes) -> int:
    """The header stamp (ns) of a serialized message whose first field is a std_msgs/Header.

    CDR: a 4-byte encapsulation header (byte 1 is 1 for little endian), then sec (int32), nanosec (uint32).
    """
    sec, nanosec = struct.unpack_from("<iI" if serialized[1] == 1 else ">iI", serialized, 4)
    return sec * 1_000_000_000 + nanosec


def camera_info_message(camera: Camera, stamp_ns: int, frame_id: str = "camera_optical") -> CameraInfo:
    msg = CameraInfo(**{k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in camera_info_fields(camera).items()})
    msg.header.stamp, msg.header.frame_id = stamp(stamp_ns), frame_id
    return msg


def odometry_message(pitch_nose_up_rad: float, stamp_ns: int, pose: np.ndarray | None = None) -> Odometry:
    """Odometry whose orientation is a pure pitch (REP-103: rotation about +y is nose down), or whose pose is
    ``pose`` (4x4 odom_from_base_link)."""
    msg = Odometry()
    if pose is None:
        half = -pitch_nose_up_rad / 2.0
        msg.pose.pose.orientation.y, msg.pose.pose.orientation.w = float(np.sin(half)), float(np.cos(half))
    else:
        from gvdepth_core.geometry.transforms import quaternion_from_matrix

        position, orientation = msg.pose.pose.position, msg.pose.pose.orientation
        position.x, position.y, position.z = (float(v) for v in pose[:3, 3])
        orientation.x, orientation.y, orientation.z, orientation.w = (float(v) for v in quaternion_from_matrix(pose[:3, :3]))
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp(stamp_ns), "odom", "base_link"
    return msg


class NodeProcess:
    """gvdepth_node in a subprocess: ``NodeProcess(domain, checkpoint=..., camera_height=1.65, ...)``."""

    def __init__(self, domain_id: int, params_file: str | Path | None = None, lifecycle: bool = False,
                 **parameters: Any):
        self.log = tempfile.NamedTemporaryFile("w+", prefix="gvdepth_node_", suffix=".log", delete=False)
        entry = "lifecycle_main" if lifecycle else "main"  # the two executables, gvdepth_node and gvdepth_lifecycle_node
        args = [sys.executable, "-c", f"import sys; from gvdepth_ros.node import {entry}; sys.exit({entry}())",
                "--ros-args"]
        if params_file is not None:
            args += ["--params-file", str(params_file)]
        for name, value in parameters.items():
            args += ["-p", f"{name}:={_yaml_value(value)}"]
        self.process = subprocess.Popen(args, env=ros_environment(domain_id), stdout=self.log, stderr=subprocess.STDOUT)

    def output(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text()

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f"'{value}'" if value else "''"
    return repr(value)


class Peer:
    """The test side: publishers for the node's inputs, subscriptions to all its outputs, a parameter client."""

    def __init__(self, domain_id: int, node_name: str = "gvdepth_node", count_only: tuple[str, ...] = ()):
        """``count_only`` topics are received undecoded and not kept: only their arrival times and header
        stamps are (``arrival``, ``stamps``). A benchmark's subscriber then costs little CPU and memory on
        the machine the node runs on, while the node still builds and sends everything."""
        # This process's participant needs the same discovery range and transport profile as the node's:
        # read at context creation, so set them first.
        env = ros_environment(domain_id)
        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE"):
            if key in env:
                os.environ[key] = env[key]
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        # one name per domain: two peers in one process (the benchmark's node and echo) must not share a logger
        self.node = rclpy.create_node(f"gvdepth_test_peer_{domain_id}", context=self.context)
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.image_pub = self.node.create_publisher(Image, "image", reliable)
        self.compressed_pub = self.node.create_publisher(CompressedImage, "image/compressed", reliable)
        self.info_pub = self.node.create_publisher(CameraInfo, "camera_info", reliable)
        self.odom_pub = self.node.create_publisher(Odometry, "odom", reliable)
        self.received: dict[str, list] = defaultdict(list)
        self.arrival: dict[str, list[float]] = defaultdict(list)
        self.stamps: dict[str, list[int]] = defaultdict(list)
        self._cond = threading.Condition()
        self._count_only = frozenset(count_only)
        self.subscriptions = {topic: self.node.create_subscription(kind, topic, self._collector(topic), reliable,
                                                                   raw=topic in count_only)
                              for topic, kind in OUTPUT_TOPICS.items()}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._collector("/diagnostics"), 10)
        self.param_client = self.node.create_client(SetParameters, f"/{node_name}/set_parameters")
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._spinner = threading.Thread(target=self._spin, daemon=True)
        self._spinner.start()

    def _spin(self) -> None:
        # spin_once in a loop we can stop: closing while Executor.spin() runs can leave it polling hot
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down while spinning
                return

    def _collector(self, topic: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            with self._cond:
                if topic in self._count_only:
                    self.stamps[topic].append(header_stamp_ns(msg))
                else:
                    self.received[topic].append(msg)
                self.arrival[topic].append(time.perf_counter())
                self._cond.notify_all()
        return callback

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 30.0, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
                self._cond.wait(min(left, 0.1))

    def wait_connected(self, timeout: float = 60.0, topics: tuple[str, ...] = tuple(OUTPUT_TOPICS),
                       odometry: bool = False, camera_info: bool = True, parameters: bool = True,
                       compressed: bool = False) -> None:
        """Wait until the node subscribes to our inputs (``compressed``: to image/compressed, not image) and publishes
        the outputs we listen to (and serves parameters: a stand-in that does not is waited for with
        ``parameters=False``)."""
        pubs = [self.compressed_pub if compressed else self.image_pub] + ([self.info_pub] if camera_info else []) + ([self.odom_pub] if odometry else [])
        self.wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs)
                      and all(self.subscriptions[t].get_publisher_count() > 0 for t in topics)
                      and (not parameters or self.param_client.service_is_ready()), timeout, "the node to connect")
        # Matching is seen from our side only; the node's readers may match our writers a little later, and
        # a volatile reader discards what came before. Give discovery (0.1 s announcements) time to settle.
        time.sleep(1.0)

    def send(self, image: Image | CompressedImage, info: CameraInfo | None) -> None:
        if info is not None:
            self.info_pub.publish(info)
        (self.compressed_pub if isinstance(image, CompressedImage) else self.image_pub).publish(image)

    def count(self, topic: str) -> int:
        with self._cond:
            return len(self.arrival[topic])

    def diagnostics(self) -> dict[str, str]:
        """Key/values of the newest /diagnostics status of the node."""
        with self._cond:
            arrays = list(self.received["/diagnostics"])
        for array in reversed(arrays):
            for status in array.status:
                if status.name.startswith("gvdepth_node"):
                    return {kv.key: kv.value for kv in status.values}
        return {}

    def wait_diagnostics(self, predicate: Callable[[dict[str, str]], bool], timeout: float = 20.0, what: str = "") -> dict:
        self.wait_for(lambda: bool(self.diagnostics()) and predicate(self.diagnostics()), timeout,
                      what or "diagnostics")
        return self.diagnostics()

    def set_parameters(self, timeout: float = 30.0, **values: Any) -> list:
        request = SetParameters.Request()
        for name, value in values.items():
            if isinstance(value, bool):
                pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
            elif isinstance(value, int):
                pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
            elif isinstance(value, float):
                pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
            else:
                pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(value))
            request.parameters.append(ParameterMsg(name=name, value=pv))
        future = self.param_client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError("set_parameters did not answer")
            time.sleep(0.01)
        return future.result().results

    def lifecycle(self, transition: str, node_name: str = "gvdepth_node", timeout: float = 60.0) -> str:
        """Trigger a lifecycle transition (configure, activate, deactivate, cleanup, shutdown) through the node's
        lifecycle services; returns the state it is in afterwards (e.g. "inactive")."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState, GetState

        ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP,
               "shutdown": Transition.TRANSITION_UNCONFIGURED_SHUTDOWN}
        if not hasattr(self, "_lifecycle_clients"):
            self._lifecycle_clients = (self.node.create_client(ChangeState, f"/{node_name}/change_state"),
                                       self.node.create_client(GetState, f"/{node_name}/get_state"))
        change, get = self._lifecycle_clients
        self.wait_for(lambda: change.service_is_ready() and get.service_is_ready(), timeout, "the lifecycle services")

        def call(client, request):
            future = client.call_async(request)
            deadline = time.monotonic() + timeout
            while not future.done():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{transition} did not answer")
                time.sleep(0.01)
            return future.result()
        if transition != "get":
            request = ChangeState.Request()
            request.transition.id = ids[transition]
            call(change, request)
        return call(get, GetState.Request()).current_state.label

    def close(self) -> None:
        self._stop.set()
        self._spinner.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

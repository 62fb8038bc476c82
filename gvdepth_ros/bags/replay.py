"""`gvdepth replay`: run the predictor over recorded drives and score every cue against the LiDAR.

The LiDAR scans, /tf_static and odometry are read first (on the scoring thread, beside the first predictions,
unless odometry is needed for them); images are paired with CameraInfo by stamp (the same
:class:`StampSync` as the node) and predicted; the scan nearest in time is projected into the image, and
fused depth and each cue are scored over the same pixels. Frames that cannot be scored are reported with the reason;
a bag that breaks off part-way keeps every frame read before the break.
"""
from __future__ import annotations

import csv
import json
from concurrent.futures import ThreadPoolExecutor
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gvdepth_core.geometry.formulas import sparse_depth, transform_points
from gvdepth_core.inference.scan import ScanConfig, ground_from_optical, obstacle_scan, score_scan
from gvdepth_core.evaluation.video_metrics import SequenceScorer, video_summary
from gvdepth_core.evaluation.metrics import METRIC_NAMES, garg_crop_mask
from gvdepth_core.evaluation.scoring import CUES, ScoreBoard, format_report, skipped_reasons
from gvdepth_core.inference.gate import MODEL_GATE, applied_gate
from gvdepth_core.inference.predictor import InputError, Prediction, Predictor, image_to_rgb8, responsive_gil

from ..odometry import PitchHistory
from gvdepth_core import DEFAULT_CAMERA_HEIGHT_M
from gvdepth_core.inference.rectify import RectifierCache
from gvdepth_core.temporal.depth_filter import FilterConfig
from gvdepth_core.temporal.temporal_depth import TemporalDepth

from ..conversions import (DEPTH_CAMERA_INFO_TOPIC, DEPTH_TOPICS, POINTS_TOPIC, SCAN_TOPIC, depth_topic_map,
                           frame_input, prediction_points, scan_frame_name)
from ..settings import scan_config, temporal_config
from ..sync import StampSync, stamp_to_ns
from .frames import SHARD_MARGIN_NS, BagContext, BagError, camera_info_topic_of, pick_topic, widen
from .io import BagReader, BagWriter
from ..tf import StaticTfTree, TfError

#: the namespace of the node's outputs in an output bag (/gvdepth/depth, /gvdepth/points, ...)
OUTPUT_NAMESPACE = "/gvdepth"
#: the name replay's callers know for a bag that cannot be used
ReplayError = BagError


@dataclass
class ReplayOptions:
    image_topic: str | None = None
    camera_info_topic: str | None = None
    lidar_topic: str | None = None
    odom_topic: str | None = None  # per-frame pitch, as in the node's use_odometry_pitch
    odometry_timeout_s: float = 0.5
    #: the vehicle's pitch at rest (rad, nose up); None: the bag's first odometry message (odometry_rest_from_first)
    odometry_rest_pitch: float | None = None
    #: odometry whose pitch differs from rest by more than this (rad) is ignored, as the node ignores it
    odometry_max_pitch_change: float = 0.25
    lidar_to_camera: np.ndarray | None = None  # overrides /tf_static
    height_m: float = DEFAULT_CAMERA_HEIGHT_M
    pitch_rad: float = 0.0
    use_projection: bool = False
    #: the node's rectified_input: P's camera, neither D nor R applied
    rectified_input: bool = False
    #: a frame on the ground (z up): each frame's h and θ from the bag's TF between it and the image's frame
    ground_frame: str = ""
    #: largest image/CameraInfo stamp difference that still pairs (s), the node's sync_slop
    sync_slop: float = 0.0
    max_lidar_offset_s: float = 0.1
    min_depth_m: float = 1e-3
    max_depth_m: float = 80.0
    garg_crop: bool = False
    #: the output bag's /gvdepth/depth is NaN where fused σ/D exceeds this (0: ungated; -1: the model's
    #: recommended gate), as the node's depth_max_relative_uncertainty; scoring stays on the ungated depth, and
    #: the report's gate table says what each threshold keeps and removes
    depth_max_relative_uncertainty: float = MODEL_GATE
    #: the obstacle scan (the node's ``scan_*`` parameters): built from the published depth, scored against the
    #: same scan of the LiDAR and written to the output bag in ``scan_frame_id`` (empty: ``<optical frame>_ground``)
    scan: ScanConfig = field(default_factory=ScanConfig)
    scan_frame_id: str = ""
    #: the node's ``temporal``: each frame fused with the ones before (None: single frames); what is published and
    #: scored is the filtered depth, and the single frame is scored beside it (``single_frame`` in the report)
    temporal: FilterConfig | None = None
    #: the node's ``ego_motion``: the bag's /tf (or odometry, with --odom-topic), or the camera's images
    ego_motion: str = "auto"

    @classmethod
    def from_settings(cls, settings, **options: Any) -> "ReplayOptions":
        """The node's parameters the replay applies (:func:`~gvdepth_ros.settings.tool_settings`: defaults, a params
        file, flags), as the node applies them, plus the replay's own ``options`` (topics, scoring range...)."""
        return cls(height_m=settings.camera_height, pitch_rad=settings.camera_pitch,
                   use_projection=settings.use_projection_matrix, rectified_input=settings.rectified_input,
                   ground_frame=settings.ground_frame,
                   odometry_timeout_s=settings.odometry_timeout,
                   odometry_rest_pitch=None if settings.odometry_rest_from_first else settings.odometry_rest_pitch,
                   odometry_max_pitch_change=settings.odometry_max_pitch_change, sync_slop=settings.sync_slop,
                   depth_max_relative_uncertainty=settings.depth_max_relative_uncertainty,
                   scan=scan_config(settings), scan_frame_id=settings.scan_frame_id,
                   temporal=temporal_config(settings) if settings.temporal else None, ego_motion=settings.ego_motion,
                   **options)


@dataclass
class FrameResult:
    stamp_ns: int
    status: str  # "scored" or "skipped"
    reason: str = ""
    gt_points: int = 0
    lidar_offset_ms: float = math.nan
    pitch_rad: float = math.nan
    pose_source: str = "parameter"
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)
    bag: str = ""  # the source it came from: frames of two bags with the same stamps stay apart
    #: on a bag with ego-motion: the photometric error and TAE (gvdepth_core.evaluation.video_metrics), else empty
    video: dict[str, float | None] = field(default_factory=dict)
    #: with temporal on: the single frame's metrics and video metrics beside the filtered ones, and what the
    #: filter did (its source of motion, restarts, history, motion stereo)
    single_metrics: dict[str, dict[str, float]] = field(default_factory=dict)
    single_video: dict[str, float | None] = field(default_factory=dict)
    temporal: dict[str, Any] = field(default_factory=dict)

    def row(self) -> dict[str, Any]:
        out = {"bag": self.bag, "stamp": self.stamp_ns, "status": self.status, "reason": self.reason, "gt_points": self.gt_points,
               "lidar_offset_ms": self.lidar_offset_ms, "pitch_rad": self.pitch_rad, "pose_source": self.pose_source}
        for cue in CUES:
            for name in METRIC_NAMES:
                out[f"{cue}_{name}"] = self.metrics.get(cue, {}).get(name, math.nan)
        return out


class Replay:
    """Runs :meth:`run` over ``paths`` (read as one recording); results in ``frames``, aggregate in :meth:`summary`.

    ``span`` [start, stop) in receive ns: only the images received in it (a fleet's shard of a long bag), with
    the CameraInfo, LiDAR and odometry around them. ``source`` names the bag in each frame's ``bag``.
    """

    def __init__(self, paths: Sequence[str | Path], predictor: Predictor, options: ReplayOptions | None = None,
                 span: tuple[int, int] | None = None, source: str | None = None):
        self.paths, self.predictor, self.options = list(paths), predictor, options or ReplayOptions()
        self.span, self.source = span, source if source is not None else ", ".join(map(str, self.paths))
        self.frames: list[FrameResult] = []
        self.read_errors: list[str] = []
        #: why the video metrics were not scored, where the bag's ego-motion does not reach the camera (said once: a
        #: bag whose odometry serves the pitch alone is not a damaged bag)
        self.video_unavailable = ""
        self.board = ScoreBoard(self.options.min_depth_m, self.options.max_depth_m)
        self.odometry = PitchHistory(self.options.odometry_rest_pitch, self.options.odometry_max_pitch_change, size=None)
        self._scan_frame: tuple[str, Any] | None = None  # the first written frame's optical frame and camera
        self._motion = None  # the camera's pose by (frame, stamp) where the bag has ego-motion
        self._video_window: list = []
        self._first_scored = False
        self._gt: dict[int, np.ndarray] = {}
        self._sequence = SequenceScorer(self.options.max_depth_m)
        self._rectifiers = RectifierCache()
        #: with temporal on, the single frame scored beside the filtered depth
        self.single_board = ScoreBoard(self.options.min_depth_m, self.options.max_depth_m, preview_frames=0) \
            if self.options.temporal is not None else None
        self._single_sequence = SequenceScorer(self.options.max_depth_m)
        self._temporal = TemporalDepth(self.options.temporal, self.options.ego_motion) \
            if self.options.temporal is not None else None

    def run(self, progress: Callable[[int], None] | None = None,
            write_bag: str | Path | None = None, preview_frames: int = 3) -> "Replay":
        with responsive_gil():  # prediction here and scoring on the second thread share one GIL
            return self._run(progress, write_bag, preview_frames)

    def _run(self, progress, write_bag, preview_frames) -> "Replay":
        opts = self.options
        self.board.preview_frames = preview_frames
        self._scorer, self._pending = ThreadPoolExecutor(max_workers=1), []
        self._context = BagContext()
        try:
            reader = BagReader(self.paths)
        except Exception as err:
            raise ReplayError(f"cannot open {', '.join(map(str, self.paths))}: {err}") from err
        with reader:
            image_topic = pick_topic(reader.topics, "image", opts.image_topic)
            info_topic = camera_info_topic_of(reader.topics, image_topic, opts.camera_info_topic)
            lidar_topic = pick_topic(reader.topics, "lidar", opts.lidar_topic, required=False)
            tf_topic = "/tf_static" if "/tf_static" in reader.topics else None
            if opts.odom_topic and opts.odom_topic not in reader.topics:
                raise ReplayError(f"--odom-topic {opts.odom_topic} is not in the bag; topics: {', '.join(sorted(reader.topics))}")
            self._mounting = None
            if opts.ground_frame:
                from .egomotion import GroundMounting

                self._mounting = GroundMounting(reader, opts.ground_frame)
            if opts.odom_topic:  # predictions need the pitch, so odometry (with LiDAR and TF) is read first
                self._read_context(lidar_topic, tf_topic, opts.odom_topic)
            else:  # the scoring thread reads LiDAR and TF while the first frames are predicted
                self._pending.append(self._scorer.submit(self._read_context, lidar_topic, tf_topic, None))
            self._motion = self._ego_motion(reader)
            sync = StampSync(slop_ns=int(opts.sync_slop * 1e9), wait_ns=int(1e18), max_images=1000)
            writer = BagWriter(write_bag, "mcap") if write_bag else None
            start, stop = self.span or (None, None)
            window = (None, None) if self.span is None else widen(self.span, SHARD_MARGIN_NS)
            try:
                for item in reader.messages([image_topic, info_topic], *window):
                    if item.topic == image_topic and self.span is not None and not start <= item.timestamp_ns < stop:
                        continue  # another shard's image (its CameraInfo may still pair one of ours)
                    if item.message is None:
                        self.read_errors.append(f"{item.topic}: {item.error}")
                        if item.topic == image_topic:
                            self.frames.append(FrameResult(item.timestamp_ns, "skipped", f"image: {item.error}",
                                                           bag=self.source))
                        continue
                    stamp = stamp_to_ns(item.message.header.stamp)
                    if item.topic == info_topic:
                        pairs = sync.add_info(stamp, item.message)
                    else:
                        pairs = sync.add_image(stamp, item.message)
                    for pair in pairs:
                        self._frame(pair, lidar_topic is not None, writer)
                        if progress:
                            progress(len(self.frames))
                for pair in sync.flush():
                    self._frame(pair, lidar_topic is not None, writer)
                self._queue_video(None)  # the last frame, with the frame before it only
                for future in self._pending:
                    future.result()
                if writer is not None and self._context is not None:
                    self._write_static_tf(writer)
            finally:
                self._scorer.shutdown(wait=True)
                if writer:
                    writer.close()
            self.read_errors.extend(reader.errors)
        self.frames.sort(key=lambda f: f.stamp_ns)
        return self

    def _read_context(self, lidar_topic: str | None, tf_topic: str | None, odom_topic: str | None) -> None:
        """LiDAR scans, static TF and odometry, from a reader of its own (it may run on the scoring thread)."""
        opts, window = self.options, None
        if self.span is not None:
            margin = SHARD_MARGIN_NS + int(max(opts.max_lidar_offset_s, opts.odometry_timeout_s) * 1e9)
            window = widen(self.span, margin)
        try:
            with BagReader(self.paths) as reader:
                self._context = BagContext.read(reader, lidar_topic, tf_topic, odom_topic, self.odometry, window)
            self.read_errors.extend(self._context.errors)
        except Exception as err:  # the frames are still predicted; each says why it was not scored
            self.read_errors.append(f"reading LiDAR/TF: {type(err).__name__}: {err}")

    # ---- one frame -------------------------------------------------------------------------------------
    def _frame(self, pair, has_lidar: bool, writer: BagWriter | None) -> None:
        opts = self.options
        result = FrameResult(pair.stamp_ns, "skipped", bag=self.source)
        self.frames.append(result)
        if pair.info is None:
            result.reason = pair.reason
            return
        height, pitch = opts.height_m, opts.pitch_rad
        if self._mounting is not None:
            try:
                height, pitch, _ = self._mounting.at(pair.image.header.frame_id, pair.stamp_ns)
            except TfError as err:
                result.reason = str(err)
                return
            result.pose_source = "tf"
        if opts.odom_topic:  # the odometry's pitch change, on top of the mounting's
            pitch, result.pose_source = self.odometry.pitch_at(pair.stamp_ns, pitch, opts.odometry_timeout_s)
        result.pitch_rad = pitch
        try:
            frame = frame_input(pair.image, pair.info, height_m=height, pitch_rad=pitch,
                                use_projection=opts.use_projection, rectifiers=self._rectifiers,
                                rectified=opts.rectified_input)
            array, encoding, camera = frame.array, frame.encoding, frame.camera
            pred = self.predictor.predict(array, camera, encoding)
        except InputError as err:
            result.reason = str(err)
            return
        single = pred
        rgb = image_to_rgb8(array, encoding) if self._motion is not None or self._temporal is not None else None
        if self._temporal is not None:
            pred = self._temporal_step(result, pair, rgb, pred)
        if self._motion is not None:
            self._queue_video((result, pair.image.header.frame_id, rgb, camera, pred.depth,
                               single.depth if single is not pred else None))
        if writer is not None:
            self._write_outputs(writer, pair, array, encoding, pred,
                                applied_gate(opts.depth_max_relative_uncertainty, self.predictor.recommended_gate),
                                opts)
        if not has_lidar:
            result.reason = "no LiDAR scan in the bag"
            return
        # LiDAR projection and scoring run on the other core while the next frame is predicted
        self._pending.append(self._scorer.submit(self._score, result, pair, frame, pred, single))

    def _temporal_step(self, result: FrameResult, pair, rgb: np.ndarray, pred: Prediction) -> Prediction:
        """The frame through the temporal filter, in stamp order, its pose from the bag's ego-motion (/tf, or
        odometry with --odom-topic) where it has one for the frame."""
        from gvdepth_core.geometry.poses import EgoMotionError

        pose, source = None, "odom" if self.options.odom_topic else "tf"
        if self._motion is not None and self.options.ego_motion in ("auto", source):
            try:
                pose = self._motion(pair.image.header.frame_id, pair.stamp_ns)
            except (EgoMotionError, TfError):
                pose = None  # the filter restarts (or the camera's images carry it): said in the frame's diagnostics
        step = self._temporal.update(pred, pair.stamp_ns, rgb, pose, source)
        result.temporal = step.diagnostics()
        return step.prediction

    def _score(self, result: FrameResult, pair, frame, pred: Prediction, single: Prediction | None = None) -> None:
        array, encoding, camera = frame.array, frame.encoding, frame.camera
        opts, context = self.options, self._context
        nearest, result.lidar_offset_ms = context.nearest_scan(pair.stamp_ns)
        if nearest is None:
            result.reason = "no LiDAR scan in the bag" if self.span is None else \
                f"no LiDAR scan within {SHARD_MARGIN_NS / 1e9 + opts.max_lidar_offset_s:g} s"
            return
        if abs(result.lidar_offset_ms) > opts.max_lidar_offset_s * 1e3:
            result.reason = f"nearest LiDAR scan is {result.lidar_offset_ms:.0f} ms away (max {opts.max_lidar_offset_s * 1e3:.0f})"
            return
        try:
            transform = opts.lidar_to_camera if opts.lidar_to_camera is not None else \
                context.tree.lookup(pair.image.header.frame_id, nearest.frame_id)
        except TfError as err:
            result.reason = f"LiDAR to camera: {err}; pass --lidar-to-camera"
            return
        # /tf reaches the raw camera's optical frame; a rectified image's camera is R of it
        gt = sparse_depth(transform_points(frame.raw_to_camera(transform), nearest.xyz), camera)
        self._gt[result.stamp_ns] = gt  # for the video metrics above the LiDAR's top row
        mask = np.isfinite(gt) & (gt >= opts.min_depth_m) & (gt <= opts.max_depth_m)
        if opts.garg_crop:
            mask &= garg_crop_mask(*gt.shape)
        result.gt_points = int(mask.sum())
        if result.gt_points == 0:
            result.reason = "no LiDAR point projects into the image"
            return
        result.status = "scored"
        result.metrics = self.board.score(pred, gt, mask, image_to_rgb8(array, encoding), camera,
                                          self.predictor.layout_prior)
        if self.single_board is not None and single is not None:
            result.single_metrics = self.single_board.score(single, gt, mask, None, camera, self.predictor.layout_prior)
        # the scan the node would publish (gated depth) against the same scan of the LiDAR's returns
        gate = applied_gate(opts.depth_max_relative_uncertainty, self.predictor.recommended_gate)
        reference = obstacle_scan(np.where(mask, gt, np.nan), camera, opts.scan)
        for board, scored in ((self.board, pred), (self.single_board, single)):
            if board is not None and scored is not None:
                published = obstacle_scan(scored.network_gated_depth(gate), scored.network_camera, opts.scan)
                board.scans.add(score_scan(published, reference))

    # ---- on video: a frame is scored once its next frame has been predicted --------------------------------------
    def _ego_motion(self, reader: BagReader):
        """``pose_at(frame_id, stamp)`` of the camera (the bag's /tf, or --odom-topic with /tf_static), or None."""
        from ..tf import tf_camera_track
        from .egomotion import TF_TOPIC, odometry_camera_track, read_dynamic_tf

        if not (self.options.odom_topic or TF_TOPIC in reader.topics):
            return None
        with BagReader(self.paths) as own:
            static = StaticTfTree()
            if "/tf_static" in own.topics:
                for item in own.messages(["/tf_static"]):
                    if item.message is not None:
                        static.add_message(item.message)
            dynamic = read_dynamic_tf(own) if not self.options.odom_topic else None
            odometry = {}

            def pose_at(frame_id: str, stamp: int):
                if dynamic is not None:
                    return tf_camera_track(dynamic, static, frame_id, [stamp]).at(stamp)
                if frame_id not in odometry:
                    with BagReader(self.paths) as again:
                        odometry[frame_id] = odometry_camera_track(again, self.options.odom_topic, static, frame_id)
                return odometry[frame_id].at(stamp)
        return pose_at

    def _queue_video(self, frame) -> None:
        """Keep the last three predicted frames and score each once its next one is in (the last at the end, ``frame``
        None), on the scoring thread, in order, so that each frame's TAE sees the frame before it."""
        window = self._video_window
        if frame is None:  # the end: the last frame, with the one before it only
            if len(window) >= 2:
                self._pending.append(self._scorer.submit(self._score_video, window[-1], window[-2], None))
            return
        window.append(frame)
        if len(window) == 2 and not self._first_scored:  # the first frame: the next one only
            self._first_scored = True
            self._pending.append(self._scorer.submit(self._score_video, window[0], None, window[1]))
        elif len(window) == 3:
            self._pending.append(self._scorer.submit(self._score_video, window[1], window[0], window[2]))
            window.pop(0)

    def _score_video(self, current, before, after) -> None:
        from gvdepth_core.data.base import Sample, SourceFrame
        from gvdepth_core.geometry.poses import EgoMotionError, relative_motion

        result, frame_id, rgb, camera, depth, single_depth = current
        try:
            pose = self._motion(frame_id, result.stamp_ns)
            sources = [SourceFrame(n[2], n[3], relative_motion(pose, self._motion(n[1], n[0].stamp_ns)), offset,
                                   str(n[0].stamp_ns))
                       for n, offset in ((before, -1), (after, 1)) if n is not None]
        except (EgoMotionError, TfError) as err:
            self.video_unavailable = self.video_unavailable or str(err)
            return
        gt = self._gt.pop(result.stamp_ns, None)
        sample = Sample(str(result.stamp_ns), rgb, camera, gt if gt is not None else np.full(depth.shape, np.nan, np.float32),
                        result.stamp_ns, sources=sources)
        result.video = self._sequence.score(sample, depth)
        if single_depth is not None:
            result.single_video = self._single_sequence.score(sample, single_depth)

    def _write_static_tf(self, writer: BagWriter) -> None:
        """The input's static transforms, so that a viewer can place the points (stamped at the first frame)."""
        stamp = min((f.stamp_ns for f in self.frames), default=0)
        for parent, child, transform in self._context.tree.transforms():
            writer.static_transform("/tf_static", parent, child, transform, stamp)
        if self._scan_frame is not None:  # where the scan is: the ground-aligned frame under the camera
            optical, camera = self._scan_frame
            writer.static_transform("/tf_static", optical, scan_frame_name(optical, self.options.scan_frame_id),
                                    np.linalg.inv(ground_from_optical(camera)), stamp)

    def _write_outputs(self, writer: BagWriter, pair, array: np.ndarray, encoding: str, pred: Prediction,
                       max_relative_uncertainty: float, opts: ReplayOptions) -> None:
        frame, stamp = pair.image.header.frame_id, pair.stamp_ns
        if self._scan_frame is None:
            self._scan_frame = (frame, pred.camera)
        writer.image("/camera/image", array, encoding, stamp, frame)
        writer.camera_info("/camera/camera_info", pred.camera, stamp, frame)
        writer.camera_info(f"{OUTPUT_NAMESPACE}/{DEPTH_CAMERA_INFO_TOPIC}", pred.camera, stamp, frame)
        for topic in DEPTH_TOPICS:  # every output the node publishes, under the node's topic names
            writer.image(f"{OUTPUT_NAMESPACE}/{topic}", depth_topic_map(pred, topic, max_relative_uncertainty), "32FC1",
                         stamp, frame)
        # the node's default points (every 2nd pixel, to 80 m), gated as the depth is
        writer.point_cloud(f"{OUTPUT_NAMESPACE}/{POINTS_TOPIC}", prediction_points(
            pred, array, encoding, max_relative_uncertainty=max_relative_uncertainty), stamp, frame)
        scan = obstacle_scan(pred.network_gated_depth(max_relative_uncertainty), pred.network_camera, opts.scan)
        writer.laser_scan(f"{OUTPUT_NAMESPACE}/{SCAN_TOPIC}", scan, stamp, scan_frame_name(frame, opts.scan_frame_id))

    # ---- results --------------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        return replay_summary(self.frames, self.board, self.read_errors, self.video_unavailable, self.single_board)

    def write_reports(self, out_dir: str | Path) -> dict[str, Path]:
        return write_replay_reports(self.summary(), self.frames, self.board, out_dir)


def replay_summary(frames: Sequence[FrameResult], board: ScoreBoard, read_errors: Sequence[str],
                   video_unavailable: str = "", single_board: ScoreBoard | None = None) -> dict[str, Any]:
    """metrics.json of a replay: frames are pooled (a mean over every scored frame, pixels pooled), whichever
    bags and shards they came from. With temporal on (``single_board``), ``single_frame`` scores the single frames
    on the same pixels, beside the filtered depth the rest of the report scores."""
    scored = [f for f in frames if f.status == "scored"]
    per_frame = [{"bag": f.bag, "stamp": f.stamp_ns, "status": f.status, "reason": f.reason, "gt_points": f.gt_points,
                  "lidar_offset_ms": None if math.isnan(f.lidar_offset_ms) else f.lidar_offset_ms,
                  "pitch_rad": None if math.isnan(f.pitch_rad) else f.pitch_rad, "pose_source": f.pose_source,
                  **{cue: f.metrics.get(cue) for cue in CUES}, **({"video": f.video} if f.video else {}),
                  **({"temporal": f.temporal} if f.temporal else {})}
                 for f in frames]
    single = {}
    if single_board is not None:
        single_video = [{"video": f.single_video} for f in frames if f.single_video]
        single = {"single_frame": {
            "metrics": single_board.mean_metrics([f.single_metrics for f in scored if f.single_metrics]),
            "regions": single_board.region_table(), "scan": single_board.scans.summary(),
            "video": video_summary(single_video)}}
    return {"frames_total": len(frames), "frames_scored": len(scored),
            "frames_skipped": len(frames) - len(scored), "skipped_reasons": skipped_reasons(per_frame),
            "read_errors": list(dict.fromkeys(read_errors)),
            "metrics": board.mean_metrics([f.metrics for f in scored]), "depth_bins": board.depth_bins(),
            "uncertainty": board.uncertainty(), "regions": board.region_table(), "scan": board.scans.summary(),
            "video": video_summary(per_frame), **({"video_unavailable": video_unavailable} if video_unavailable else {}),
            **single, "per_frame": per_frame}


def write_replay_reports(summary: dict[str, Any], frames: Sequence[FrameResult], board: ScoreBoard,
                         out_dir: str | Path) -> dict[str, Path]:
    """metrics.json, frames.csv, report.md and the plots of a replay (one bag or a fleet)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"metrics": out / "metrics.json", "frames": out / "frames.csv", "report": out / "report.md"}
    paths["metrics"].write_text(json.dumps(summary, indent=2, default=float))
    with paths["frames"].open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(FrameResult(0, "").row()))
        writer.writeheader()
        writer.writerows(fr.row() for fr in frames)
    paths["report"].write_text(format_report(summary, "GVDepth replay report"))
    paths.update(board.write_plots(out))
    return paths

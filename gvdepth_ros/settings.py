"""The node's parameters as data: names, types, defaults, ranges and docs, and one immutable settings object.

No rclpy import: the node declares its parameters from :data:`PARAMETERS`, and the parameter callback
calls :func:`validate` before swapping in a new :class:`NodeSettings`. docs/node.md's parameter table is made
from the same list (``python -m gvdepth_ros.settings --write docs/node.md``; a test fails when they differ).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, make_dataclass, replace
from pathlib import Path
from typing import Any

from gvdepth_core import DEFAULT_CAMERA_HEIGHT_M
from gvdepth_core.inference.gate import applied_gate
from gvdepth_core.inference.resolution import InferenceHeight


@dataclass(frozen=True)
class Spec:
    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False  # changing it needs a restart (subscriptions are created at start-up)
    rebuilds_predictor: bool = False

    @property
    def kind(self) -> type:
        return type(self.default)


PARAMETERS: tuple[Spec, ...] = (
    Spec("checkpoint", "", "GVDepth checkpoint path; empty = the bundled model", rebuilds_predictor=True),
    Spec("backend", "onnxruntime-int8", "inference backend: onnxruntime-int8 (the decoder and UNets in INT8 from the "
         "checkpoint's calibration, `gvdepth quantize`; fp32 onnxruntime, with a warning, for a checkpoint without one "
         "or on cuda), onnxruntime (fp32, ~2x torch on a CPU) or torch; see docs/results/speed.md",
         choices=("onnxruntime-int8", "onnxruntime", "torch"), rebuilds_predictor=True),
    Spec("device", "cpu", "inference device", choices=("cpu", "cuda"), rebuilds_predictor=True),
    Spec("threads", 1, "intra-op threads for inference", 1, 64, rebuilds_predictor=True),
    Spec("inference_workers", 2, "frames predicted at once, each on its own thread with `threads` intra-op "
         "threads; outputs still leave in arrival order", 1, 16, read_only=True),
    Spec("inference_height", -1, "network input height in pixels (width keeps the aspect ratio); -1 = the model's "
         "recommended height (its checkpoint's resolution band), 0 = native size; at least 32 otherwise",
         -1, 4096, rebuilds_predictor=True),
    Spec("camera_height", DEFAULT_CAMERA_HEIGHT_M, "camera height above the ground plane (m)", 0.05, 20.0),
    Spec("camera_pitch", 0.0, "camera pitch (rad), negative looks down", -0.5, 0.5),
    Spec("use_projection_matrix", False, "read intrinsics from CameraInfo.p (rectified images) instead of .k; a "
         "CameraInfo with distortion (plumb_bob, rational_polynomial, equidistant) is always rectified to P's camera"),
    Spec("rectified_input", False, "the images are already rectified (image_proc's image_rect): intrinsics from "
         "CameraInfo.p, and neither its distortion nor its R is applied (a KITTI bag's CameraInfo keeps R_rect_00 for "
         "images that are rectified already)"),
    Spec("image_transport", "raw", "the input image's transport: raw (sensor_msgs/Image on 'image') or compressed "
         "(sensor_msgs/CompressedImage, JPEG or PNG as image_transport's compressed plugin writes them, on "
         "'image/compressed')", choices=("raw", "compressed"), read_only=True),
    Spec("ground_frame", "", "a frame on the ground with z up (e.g. base_footprint): when set, camera_height and "
         "camera_pitch come from the transform between it and the image's frame_id on /tf_static and /tf (needs "
         "tf2_msgs, from a ROS install); empty = the camera_height and camera_pitch parameters", read_only=True),
    Spec("use_odometry_pitch", False, "add the odometry pitch change to camera_pitch (subscribes to 'odom')",
         read_only=True),
    Spec("odometry_rest_pitch", 0.0, "vehicle pitch at rest (rad, nose up positive) when not taken from the first message",
         -0.5, 0.5),
    Spec("odometry_rest_from_first", True, "take the rest pitch from the first odometry message"),
    Spec("odometry_timeout", 0.5, "odometry older than this (s) is stale: fall back to camera_pitch", 0.01, 60.0),
    Spec("odometry_max_pitch_change", 0.25, "reject odometry whose pitch differs from rest by more than this (rad)",
         0.001, 1.0),
    Spec("max_depth", 80.0, "depth beyond this (m) is published as NaN", 1.0, 1000.0),
    Spec("points_stride", 2, "publish every n-th pixel in each direction in 'points'", 1, 64),
    Spec("points_max_range", 80.0, "drop points farther than this (m) from 'points'", 0.1, 1000.0),
    Spec("points_max_relative_uncertainty", -1.0, "drop points whose fused relative uncertainty σ/D exceeds this; "
         "-1 = the model's recommended gate (its checkpoint's; none: keep all), 0 = keep all "
         "(docs/results/real_accuracy.md says what each value keeps and removes)", -1.0, 100.0),
    Spec("depth_max_relative_uncertainty", -1.0, "publish NaN in 'depth' where σ/D exceeds this; -1 = the model's "
         "recommended gate (none: publish all), 0 = publish all", -1.0, 100.0),
    Spec("points_organized", False, "keep the strided image grid in 'points' (invalid points become NaN)"),
    Spec("points_rgb", False, "add an rgb field (packed float32, PCL convention) to 'points'"),
    Spec("scan_min_height", 0.2, "'obstacle_scan': lowest height above the h/θ ground plane (m) of a point that is an "
         "obstacle", 0.0, 10.0),
    Spec("scan_max_height", 2.0, "'obstacle_scan': highest such height (m); above it (overhangs, tree tops) is clear", 0.01, 20.0),
    Spec("scan_angle_increment", math.radians(0.25), "'obstacle_scan' bearing step (rad)", 1e-4, 0.5),
    Spec("scan_range_min", 0.3, "'obstacle_scan' range_min (m); nearer obstacles are -inf (REP-117)", 0.0, 10.0),
    Spec("scan_range_max", 40.0, "'obstacle_scan' range_max (m); a bearing with depth but no obstacle within it is "
         "+inf, one without valid depth NaN", 0.5, 1000.0),
    Spec("scan_stride", 1, "'obstacle_scan' reads every n-th pixel in each direction of the network-resolution depth",
         1, 16),
    Spec("scan_frame_id", "", "the scan's ground-aligned frame (x forward, z up, origin on the ground under the "
         "camera); empty = '<image frame_id>_ground'"),
    Spec("publish_scan_tf", True, "publish the optical frame -> scan frame transform on /tf_static (needs tf2_msgs; "
         "without it, publish that transform yourself: docs/node.md)", read_only=True),
    Spec("temporal", False, "fuse each frame with the ones before through the camera's motion (a per-pixel depth "
         "filter and motion stereo, docs/temporal.md): 'depth', 'points' and 'obstacle_scan' carry the filtered depth "
         "and σ, 'depth_focal' / 'depth_vertical' stay the frame's own cues; it restarts on a time jump, a lost pose "
         "or a sharp turn"),
    Spec("ego_motion", "auto", "where temporal takes the camera's motion from: tf (temporal_world_frame -> the "
         "image's frame on /tf, needs tf2_msgs), odom (the pose of nav_msgs/Odometry on 'odom' with the camera's "
         "mounting), visual (the camera's images, scaled by the h/θ ground), auto (the first of them a frame has)",
         choices=("auto", "tf", "odom", "visual"), read_only=True),
    Spec("temporal_world_frame", "odom", "the fixed frame whose /tf chain to the camera gives temporal's motion",
         read_only=True),
    Spec("temporal_min_baseline", 0.3, "motion stereo's keyframe: the latest frame at least this far (m) from the "
         "current one", 0.05, 5.0),
    Spec("temporal_reset_sigmas", 5.0, "a pixel whose prediction disagrees with its history by more than this many "
         "σ restarts from the prediction (a moving object, an occlusion)", 1.0, 20.0),
    Spec("temporal_max_gap", 0.5, "frames further apart than this (s) restart the filter", 0.05, 10.0),
    Spec("sync_slop", 0.0, "largest image/CameraInfo stamp difference that still pairs (s); 0 = exact", 0.0, 1.0),
    Spec("camera_info_wait", 0.5, "how long (s, in stamps) an image waits for its CameraInfo before it is dropped",
         0.0, 10.0),
    Spec("queue_policy", "latest", "latest: drop older frames while busy (counted); all: process every frame",
         choices=("latest", "all")),
    Spec("queue_size", 100, "frames held at most with queue_policy 'all' (overflow is counted)", 1, 10000),
    Spec("max_image_pixels", 4096 * 4096, "reject images with more pixels", 4, 8192 * 8192),
    Spec("qos_reliability", "best_effort", "input subscriptions' reliability (best_effort = SensorDataQoS)",
         choices=("best_effort", "reliable"), read_only=True),
    Spec("qos_depth", 5, "input subscriptions' history depth", 1, 1000, read_only=True),
    Spec("diagnostics_period", 1.0, "period of /diagnostics (s)", 0.05, 60.0, read_only=True),
)

SPECS = {spec.name: spec for spec in PARAMETERS}


def _changed(self, **values: Any):
    return replace(self, **values)


def _predictor_key(self) -> tuple:
    """What the predictor is built from; a change rebuilds it."""
    return tuple(getattr(self, s.name) for s in PARAMETERS if s.rebuilds_predictor)


#: One immutable object holding every parameter's current value (fields and defaults from PARAMETERS).
NodeSettings = make_dataclass("NodeSettings", [(s.name, s.kind, s.default) for s in PARAMETERS], frozen=True,
                              namespace={"changed": _changed, "predictor_key": _predictor_key})


def scan_config(settings):
    """The :class:`~gvdepth_core.inference.scan.ScanConfig` of the ``scan_*`` parameters (ValueError for an inconsistent pair,
    such as scan_min_height >= scan_max_height)."""
    from gvdepth_core.inference.scan import ScanConfig

    return ScanConfig(settings.scan_min_height, settings.scan_max_height, settings.scan_angle_increment,
                      settings.scan_range_min, settings.scan_range_max)


def temporal_config(settings):
    """The :class:`~gvdepth_core.temporal.depth_filter.FilterConfig` of the ``temporal_*`` parameters."""
    from dataclasses import replace as with_values

    from gvdepth_core.temporal.depth_filter import FilterConfig

    base = FilterConfig()
    return with_values(base, reset_sigmas=settings.temporal_reset_sigmas, max_gap_s=settings.temporal_max_gap,
                       stereo=with_values(base.stereo, min_baseline_m=settings.temporal_min_baseline,
                                          max_baseline_m=max(base.stereo.max_baseline_m, settings.temporal_min_baseline)))


#: the σ/D gates: -1 (the model's recommended gate), 0 (off) or a positive σ/D
GATES = ("points_max_relative_uncertainty", "depth_max_relative_uncertainty")


def validate(name: str, value: Any) -> str | None:
    """None when ``value`` is acceptable for parameter ``name``, else the reason."""
    spec = SPECS.get(name)
    if spec is None:
        return f"unknown parameter {name!r}"
    if spec.kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, spec.kind) or (spec.kind is int and isinstance(value, bool)):
        return f"{name} must be {spec.kind.__name__}, got {type(value).__name__}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{name} must be finite, got {value}"
    if spec.low is not None and not (spec.low <= value <= spec.high):
        return f"{name}={value} is outside [{spec.low}, {spec.high}]"
    if name == "inference_height":
        try:
            InferenceHeight(value)
        except ValueError as err:
            return f"inference_height={value}: {err}"
    if name in GATES:
        try:
            applied_gate(value, None)
        except ValueError as err:
            return f"{name}={value}: {err}"
    if spec.choices and value not in spec.choices:
        return f"{name} must be one of {', '.join(spec.choices)}, got {value!r}"
    return None


def markdown_table() -> str:
    rows = ["| parameter | type | default | range / choices | description |", "|---|---|---|---|---|"]
    for s in PARAMETERS:
        allowed = ", ".join(s.choices) if s.choices else (f"[{s.low:g}, {s.high:g}]" if s.low is not None else "")
        note = " (read-only: set at start-up)" if s.read_only else ""
        rows.append(f"| `{s.name}` | {s.kind.__name__} | `{s.default!r}` | {allowed} | {s.description}{note} |")
    return "\n".join(rows)


#: the node's name in params files (``<node>: ros__parameters: ...``)
NODE_NAME = "gvdepth_node"


def read_params_file(path: str | Path) -> dict[str, Any]:
    """The ``ros__parameters`` of a node params file, each value validated as the node would (an unknown name or
    a bad value is a ValueError naming it). The node's own section is preferred; else the file's only one."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not YAML: {err}") from err
    sections = {name: node["ros__parameters"] for name, node in (data.items() if isinstance(data, dict) else [])
                if isinstance(node, dict) and isinstance(node.get("ros__parameters"), dict)}
    if NODE_NAME in sections:
        values = sections[NODE_NAME]
    elif len(sections) == 1:
        values = next(iter(sections.values()))
    else:
        raise ValueError(f"{path} has no {NODE_NAME}: ros__parameters: section" if not sections else
                         f"{path} has several ros__parameters sections ({', '.join(sections)}) and none is {NODE_NAME}")
    out = {}
    for name, value in values.items():
        reason = validate(name, value)
        if reason:
            raise ValueError(f"{path}: {reason}")
        out[name] = float(value) if SPECS[name].kind is float else value
    return out


#: What a bag's frames need beside the bag itself: its camera's h, θ and intrinsics source.
CAMERA_PARAMETERS = ("camera_height", "camera_pitch", "use_projection_matrix", "rectified_input", "ground_frame")
#: The node's parameters the offline tools (replay, evaluate, calibrate, train --bag) also apply, each settable
#: by a params file and overridden by a flag of the same name (``--camera-height`` for ``camera_height``).
TOOL_PARAMETERS = CAMERA_PARAMETERS + ("odometry_timeout", "odometry_rest_pitch", "odometry_rest_from_first",
                                       "odometry_max_pitch_change", "sync_slop", "depth_max_relative_uncertainty",
                                       "scan_min_height", "scan_max_height", "scan_angle_increment", "scan_range_min",
                                       "scan_range_max", "scan_frame_id")
#: the temporal filter's parameters, which replay applies as the node does
TEMPORAL_PARAMETERS = ("temporal", "ego_motion", "temporal_min_baseline", "temporal_reset_sigmas", "temporal_max_gap")
TOOL_PARAMETERS += TEMPORAL_PARAMETERS


def tool_settings(params_file: str | Path | None = None, **flags: Any):
    """The node's settings as an offline tool applies them: the defaults, then the params file's values, then each
    flag that was given (``None``: not given). Flags go by the node's parameter names and are validated as the
    node validates its parameters."""
    values = read_params_file(params_file) if params_file else {}
    for name, value in flags.items():
        if value is None:
            continue
        reason = validate(name, value)
        if reason:
            raise ValueError(f"--{name.replace('_', '-')}: {reason}")
        values[name] = float(value) if SPECS[name].kind is float else value
    return NodeSettings(**values)


def camera_values(settings) -> dict[str, Any]:
    """A bag's camera settings (:data:`CAMERA_PARAMETERS`) as plain values, for jobs that travel to workers."""
    return {name: getattr(settings, name) for name in CAMERA_PARAMETERS}


def params_file_text(values: dict[str, Any], comments: tuple[str, ...] = ()) -> str:
    """A node params file holding ``values`` (validated), with ``comments`` as its first lines."""
    for name, value in values.items():
        reason = validate(name, value)
        if reason:
            raise ValueError(reason)
    lines = [f"# {c}" for c in comments] + [f"{NODE_NAME}:", "  ros__parameters:"]
    lines += [f"    {name}: {value!r}" if isinstance(value, str) else f"    {name}: {value}" for name, value in values.items()]
    return "\n".join(lines) + "\n"


DOC_START, DOC_END = "<!-- parameters:", "<!-- /parameters -->"


def documented_table(doc: str) -> str:
    """The parameter table between the markers of a markdown document."""
    start, end = doc.find(DOC_START), doc.find(DOC_END)
    if start < 0 or end < 0:
        raise ValueError(f"no parameter table between {DOC_START!r} and {DOC_END!r}")
    return doc[doc.index("\n", start) + 1:end].strip()


def write_table(doc: str) -> str:
    """``doc`` with the table between its markers replaced by :func:`markdown_table`."""
    old = documented_table(doc)
    return doc.replace(old, markdown_table(), 1)


if __name__ == "__main__":
    import sys

    if len(sys.argv) == 3 and sys.argv[1] == "--write":
        path = Path(sys.argv[2])
        path.write_text(write_table(path.read_text()))
    else:
        print(markdown_table())

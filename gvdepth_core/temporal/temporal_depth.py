"""Temporal depth for one camera: the one implementation the node, replay and evaluate share.

Each frame's :class:`~gvdepth_core.inference.predictor.Prediction` goes in with the camera's pose where the robot
knows it (``/tf`` or odometry); the filtered prediction comes out, its fused depth and Σ replaced, its cues the
frame's own. Where no pose is given and ``ego_motion`` allows it, the camera's own images give the motion
(:mod:`~gvdepth_core.temporal.visual_motion`). Everything runs at the network's resolution."""
from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..inference.predictor import Prediction
from .depth_filter import DepthFilter, FilterConfig, FilterStep
from .visual_motion import VisualMotion, VisualStep

#: where the camera's motion comes from: ``auto`` takes the first of /tf, odometry and the camera that a frame has
EGO_MOTION_SOURCES = ("auto", "tf", "odom", "visual")


@dataclass
class TemporalFrame:
    prediction: Prediction
    step: FilterStep
    #: the motion's source this frame ("tf", "odom", "visual"; "none" where there was none)
    source: str
    visual: VisualStep | None = None
    #: time each stage took this frame (ms): "visual" (the camera's own motion), "filter" (with motion stereo)
    stage_ms: dict[str, float] | None = None

    def diagnostics(self) -> dict[str, float | int | str]:
        out = {"ego_motion": self.source, **self.step.diagnostics(),
               **{f"{stage}_ms": round(ms, 2) for stage, ms in (self.stage_ms or {}).items()}}
        if self.visual is not None:
            out.update(visual_status=self.visual.status, visual_ground_points=self.visual.ground_points,
                       visual_inlier_share=round(self.visual.inlier_share, 3))
        return out


class TemporalDepth:
    def __init__(self, config: FilterConfig | None = None, ego_motion: str = "auto"):
        if ego_motion not in EGO_MOTION_SOURCES:
            raise ValueError(f"ego_motion {ego_motion!r}: one of {', '.join(EGO_MOTION_SOURCES)}")
        self.ego_motion = ego_motion
        self.filter = DepthFilter(config)
        self.visual = VisualMotion()
        self._visual_pose: np.ndarray | None = None  # the camera's pose chained from its images, from the first
        #: frames per motion source ("tf", "odom", "visual", "none")
        self.sources: dict[str, int] = {}
        #: the latest frame's result (diagnostics for whoever feeds frames through a loop it does not own)
        self.last: TemporalFrame | None = None

    def reset(self) -> None:
        self.filter.reset()
        self.visual.reset()
        self._visual_pose = None

    def update(self, prediction: Prediction, stamp_ns: int, image_rgb8: np.ndarray | None = None,
               world_from_camera: np.ndarray | None = None, pose_source: str = "tf") -> TemporalFrame:
        """One frame: its prediction, stamp, RGB image (input size; for motion stereo and the visual motion) and
        the camera's pose from ``pose_source`` ("tf" or "odom"; None where the robot does not know it)."""
        camera = prediction.network_camera
        start = time.perf_counter()
        stage_ms = {"visual": 0.0}
        gray8 = gray = None
        if image_rgb8 is not None:  # at the network's size: the tracks (8-bit) and motion stereo (0-1) read it
            small = cv2.resize(image_rgb8, (camera.width, camera.height), interpolation=cv2.INTER_AREA) \
                if image_rgb8.shape[:2] != (camera.height, camera.width) else image_rgb8
            gray8 = cv2.cvtColor(np.ascontiguousarray(small), cv2.COLOR_RGB2GRAY)
            gray = gray8.astype(np.float32) / 255.0
        depth = prediction.network_map("depth")
        pose, source, visual = None, "none", None
        wants_given = self.ego_motion in ("auto", pose_source)
        if world_from_camera is not None and wants_given:
            pose, source = np.asarray(world_from_camera, np.float64), pose_source
        elif self.ego_motion in ("auto", "visual") and gray is not None:
            visual_start = time.perf_counter()
            visual = self.visual.update(gray8, camera, depth)
            stage_ms["visual"] = (time.perf_counter() - visual_start) * 1e3
            if visual.current_from_previous is not None:
                previous = self._visual_pose if self._visual_pose is not None else np.eye(4)
                self._visual_pose = previous @ np.linalg.inv(visual.current_from_previous)
                pose, source = self._visual_pose, "visual"
            elif visual.status == "first frame":
                self._visual_pose = np.eye(4)
                pose, source = self._visual_pose, "visual"
        filter_start = time.perf_counter()
        step = self.filter.update(depth, prediction.network_sigma(), camera, stamp_ns, pose, gray)
        stage_ms["filter"] = (time.perf_counter() - filter_start) * 1e3
        stage_ms["temporal"] = (time.perf_counter() - start) * 1e3
        self.sources[source] = self.sources.get(source, 0) + 1
        self.last = TemporalFrame(prediction.filtered(step.depth, step.sigma), step, source, visual, stage_ms)
        return self.last

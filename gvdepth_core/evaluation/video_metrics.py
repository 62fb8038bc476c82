"""Depth scored on video with known ego-motion, where LiDAR cannot say: the photometric error of view synthesis
(over the whole image and above the LiDAR's top row, which no return supervises) and the temporal consistency of
consecutive depth maps (TAE, as Video Depth Anything defines it: each map warped into its neighbour by the ego-motion,
A.Rel against the neighbour's own map, both ways, averaged).

A frame needs its neighbours (:class:`~gvdepth_core.data.base.VideoFrames`) for the photometric error, and the
previous frame's prediction for the TAE: :class:`SequenceScorer` keeps that one map between calls.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..data.base import Sample
from ..training.sky import scan_top_row
from ..training.losses import UNSEEN_ERROR, reprojection_errors
from ..training.warp import source_pixels

#: the keys a scored frame's ``video`` entry holds (None where the frame could not give one)
VIDEO_METRICS = ("photometric", "photometric_above_lidar", "tae")


def _image(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(rgb).transpose(2, 0, 1)[None].astype(np.float32) / 255.0)


def _depth(depth: np.ndarray, max_depth_m: float) -> torch.Tensor:
    """A published map (NaN where invalid) as the warp takes it: invalid pixels far away, where they move least."""
    d = np.where(np.isfinite(depth) & (depth > 0), depth, max_depth_m).astype(np.float32)
    return torch.from_numpy(d)[None, None]


def photometric_errors(sample: Sample, depth: np.ndarray, max_depth_m: float = 80.0) -> dict[str, float | None]:
    """The mean minimum reprojection error (``0.85 (1 - SSIM) / 2 + 0.15 L1`` over the frame's sources, no
    auto-masking) of ``depth``, over every pixel some source sees and over those above the LiDAR's top row (rows
    above the scan's highest returns; None without a scan)."""
    if not sample.sources:
        return {"photometric": None, "photometric_above_lidar": None}
    sources = [(_image(s.image), s.camera.tensor()[None], torch.from_numpy(s.source_from_target).float()[None])
               for s in sample.sources]
    with torch.no_grad():
        error = reprojection_errors(_depth(depth, max_depth_m), _image(sample.image), sample.camera.tensor()[None],
                                    sources)
    error = error[0, 0].numpy()
    seen = error < UNSEEN_ERROR
    out = {"photometric": float(error[seen].mean()) if seen.any() else None, "photometric_above_lidar": None}
    returned = np.isfinite(sample.depth) & (sample.depth > 0)
    if returned.any():
        above = seen & (np.arange(error.shape[0])[:, None] < scan_top_row(returned))
        out["photometric_above_lidar"] = float(error[above].mean()) if above.any() else None
    return out


def warped_abs_rel(depth_a: np.ndarray, camera_a, depth_b: np.ndarray, camera_b, b_from_a: np.ndarray,
                   max_depth_m: float = 80.0) -> float | None:
    """A.Rel of map ``a`` moved into view ``b`` (each valid pixel back-projected, moved by ``b_from_a``, projected)
    against ``b``'s own map at the nearest pixel it lands on; None where no pixel lands on a valid one."""
    valid_a = np.isfinite(depth_a) & (depth_a > 0) & (depth_a <= max_depth_m)
    u, v, z = (x[0, 0].numpy() for x in source_pixels(_depth(depth_a, max_depth_m), camera_a.tensor()[None],
                                                       torch.from_numpy(b_from_a).float()[None], camera_b.tensor()[None]))
    col, row = np.rint(u).astype(np.int64, copy=False), np.rint(v).astype(np.int64, copy=False)
    height, width = depth_b.shape
    inside = valid_a & (z > 0) & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    target = np.full(depth_a.shape, np.nan, np.float32)
    target[inside] = depth_b[row[inside], col[inside]]
    ok = inside & np.isfinite(target) & (target > 0) & (target <= max_depth_m)
    if not ok.any():
        return None
    return float(np.mean(np.abs(z[ok] - target[ok]) / target[ok]))


class SequenceScorer:
    """The video metrics of the frames of one stream, in order: the photometric errors of each frame with
    neighbours, and the TAE of each frame with the frame before it (the neighbour at offset -1, whose prediction
    this scorer kept). A frame whose previous one was not scored here (a shard's first) has no TAE."""

    def __init__(self, max_depth_m: float = 80.0):
        self.max_depth_m = max_depth_m
        self._previous: tuple[str, np.ndarray, Any] | None = None

    def score(self, sample: Sample, depth: np.ndarray) -> dict[str, float | None]:
        out: dict[str, float | None] = {**photometric_errors(sample, depth, self.max_depth_m), "tae": None}
        before = next((s for s in sample.sources or () if s.offset == -1), None)
        kept = self._previous
        if before is not None and kept is not None and kept[0] == before.name:
            _, previous_depth, previous_camera = kept
            forward = warped_abs_rel(previous_depth, previous_camera, depth, sample.camera,
                                     np.linalg.inv(before.source_from_target), self.max_depth_m)
            backward = warped_abs_rel(depth, sample.camera, previous_depth, previous_camera, before.source_from_target,
                                      self.max_depth_m)
            if forward is not None and backward is not None:
                out["tae"] = 0.5 * (forward + backward)
        self._previous = (sample.name, depth, sample.camera)
        return out


def video_summary(per_frame: list[dict[str, Any]]) -> dict[str, Any]:
    """The mean of each video metric over the frames that have it, and how many do (empty without any)."""
    out: dict[str, Any] = {}
    for key in VIDEO_METRICS:
        values = [f["video"][key] for f in per_frame if (f.get("video") or {}).get(key) is not None]
        if values:
            out[key] = float(np.mean(values))
            out[f"{key}_frames"] = len(values)
    return out

"""The layout prior: a depth map that knows nothing of the image, the baseline a network has to beat.

For every ray it predicts the median LiDAR depth (in camera heights) that the training frames saw at the ray's
angle below the horizon. On the ground that is about the ground depth; above the horizon it is the typical
distance of whatever stands there. Near obstacles are where a network that ignores the image does no better
than this, so every accuracy table reports it beside the network's cues.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..geometry.camera import Camera

#: angle below the horizon (degrees; negative above it), binned in 0.25° steps
ANGLE_RANGE_DEG = (-30.0, 60.0)
ANGLE_STEP_DEG = 0.25


def angle_below_horizon(v: np.ndarray, camera: Camera) -> np.ndarray:
    """Angle (degrees) of the ray through image row ``v`` below the horizon (:meth:`Camera.angle_below_horizon`,
    torch-free, so that a checkpoint's prior reads without torch)."""
    return np.degrees(camera.angle_below_horizon(v))


@dataclass
class LayoutPrior:
    """Median depth / camera height per angle bin (NaN-free: empty bins are interpolated from their neighbours)."""

    depth_over_height: np.ndarray
    frames: int
    points: int

    @staticmethod
    def edges() -> np.ndarray:
        lo, hi = ANGLE_RANGE_DEG
        return np.arange(lo, hi + ANGLE_STEP_DEG / 2, ANGLE_STEP_DEG)

    @classmethod
    def fit(cls, samples: Iterable[Any], min_points: int = 20) -> "LayoutPrior":
        """From samples with metric depth (NaN where none) and cameras with h and θ."""
        edges = cls.edges()
        bins = len(edges) - 1
        per_bin: list[list[np.ndarray]] = [[] for _ in range(bins)]
        frames = points = 0
        for sample in samples:
            valid = np.isfinite(sample.depth) & (sample.depth > 0)
            if not valid.any():
                continue
            v = np.nonzero(valid)[0]
            index = np.digitize(angle_below_horizon(v, sample.camera), edges) - 1
            ratio = sample.depth[valid] / sample.camera.height_m
            inside = (index >= 0) & (index < bins)
            order = np.argsort(index[inside], kind="stable")
            idx, vals = index[inside][order], ratio[inside][order]
            starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
            for start, stop in zip(starts, np.r_[starts[1:], len(idx)]):
                per_bin[idx[start]].append(vals[start:stop])
            frames += 1
            points += int(inside.sum())
        if not points:
            raise ValueError("layout prior: no sample with depth to fit it on")
        medians = np.full(bins, np.nan)
        for i, chunks in enumerate(per_bin):
            values = np.concatenate(chunks) if chunks else np.zeros(0)
            if len(values) >= min_points:
                medians[i] = np.median(values)
        filled = np.isfinite(medians)
        centres = (edges[:-1] + edges[1:]) / 2
        medians = np.interp(centres, centres[filled], medians[filled])  # ends: the nearest filled bin
        return cls(medians, frames, points)

    def depth(self, v: np.ndarray, camera: Camera) -> np.ndarray:
        """The prior's depth (m) at image rows ``v`` of ``camera`` (any shape)."""
        edges = self.edges()
        centres = (edges[:-1] + edges[1:]) / 2
        return np.interp(angle_below_horizon(v, camera), centres, self.depth_over_height) * camera.height_m

    def depth_map(self, camera: Camera) -> np.ndarray:
        rows = self.depth(np.arange(camera.height), camera).astype(np.float32)
        return np.repeat(rows[:, None], camera.width, axis=1)

    def to_dict(self) -> dict[str, Any]:
        lo, hi = ANGLE_RANGE_DEG
        return {"angle_range_deg": [lo, hi], "angle_step_deg": ANGLE_STEP_DEG, "frames": self.frames,
                "points": self.points, "depth_over_height": [float(x) for x in self.depth_over_height]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "LayoutPrior":
        if list(data.get("angle_range_deg", [])) != list(ANGLE_RANGE_DEG) or data.get("angle_step_deg") != ANGLE_STEP_DEG:
            raise ValueError(f"layout prior bins {data.get('angle_range_deg')} / {data.get('angle_step_deg')}° "
                             f"differ from this version's {list(ANGLE_RANGE_DEG)} / {ANGLE_STEP_DEG}°")
        values = np.asarray(data["depth_over_height"], np.float64)
        if len(values) != len(cls.edges()) - 1 or not np.isfinite(values).all():
            raise ValueError("layout prior: wrong number of bins or non-finite values")
        return cls(values, int(data["frames"]), int(data["points"]))

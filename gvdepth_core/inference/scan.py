"""An obstacle scan from a depth map (what Nav2's costmaps take as a LaserScan): per bearing, the nearest point whose
height above the h/θ ground plane lies in a band, in a ground-aligned frame under the camera.

The frame (REP-103): origin on the ground plane straight below the camera's optical centre, z up (the plane's
normal), x forward (the optical axis projected onto the plane), y left. Bearings count counter-clockwise from x,
as LaserScan's angles do; ranges are horizontal distances from the origin. Values follow REP-117: a range in
``[range_min, range_max]`` where an obstacle is; +inf where the bearing has valid depth but nothing in the band
within ``range_max``; -inf where the nearest obstacle is closer than ``range_min``; NaN where the bearing has no
valid depth at all.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.camera import Camera


@dataclass(frozen=True)
class ScanConfig:
    #: the height band above the ground plane (m) whose points are obstacles
    min_height_m: float = 0.2
    max_height_m: float = 2.0
    #: bearing bin width (rad); 0.25° by default, about 4 KITTI columns at 1242 px
    angle_increment_rad: float = math.radians(0.25)
    range_min_m: float = 0.3
    range_max_m: float = 40.0

    def __post_init__(self) -> None:
        if not 0 <= self.min_height_m < self.max_height_m:
            raise ValueError(f"scan heights need 0 <= min < max, got {self.min_height_m}, {self.max_height_m}")
        if not 0 < self.angle_increment_rad < math.pi / 4:
            raise ValueError(f"scan angle increment must be in (0, π/4) rad, got {self.angle_increment_rad}")
        if not 0 <= self.range_min_m < self.range_max_m:
            raise ValueError(f"scan ranges need 0 <= range_min < range_max, got {self.range_min_m}, {self.range_max_m}")


@dataclass
class Scan:
    """A LaserScan's content: ``ranges[i]`` at bearing ``angle_min + i · angle_increment``."""

    ranges: np.ndarray
    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))


def ground_from_optical(camera: Camera) -> np.ndarray:
    """4x4 transform from the camera's optical frame to the ground-aligned frame under it (module docstring)."""
    s, c = math.sin(camera.pitch_rad), math.cos(camera.pitch_rad)
    out = np.eye(4)
    out[:3, :3] = [[0.0, s, c],      # forward: the optical axis projected onto the ground plane
                   [-1.0, 0.0, 0.0],  # left
                   [0.0, -c, s]]      # up: the ground plane's normal
    out[2, 3] = camera.height_m
    return out


def bearing_limits(camera: Camera) -> tuple[float, float]:
    """The bearings (rad) of the image's right and left edges, on the horizon row (where a ray is level)."""
    c = math.cos(camera.pitch_rad)
    right = -math.atan((camera.width - 0.5 - camera.cx) * c / camera.fx)
    left = math.atan((camera.cx + 0.5) * c / camera.fx)
    return right, left


def obstacle_scan(depth: np.ndarray, camera: Camera, config: ScanConfig = ScanConfig(), stride: int = 1) -> Scan:
    """The scan of a depth map (metres, NaN or <= 0 where invalid; already gated as the published depth is) seen by
    ``camera`` (its h and θ place the ground plane). ``stride`` samples every stride-th row and column."""
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth map {depth.shape} does not match the camera's {camera.height}x{camera.width}")
    if stride < 1:
        raise ValueError(f"scan stride must be >= 1, got {stride}")
    right, left = bearing_limits(camera)
    step = config.angle_increment_rad
    bins = max(1, int(math.ceil((left - right) / step - 1e-9)))
    d = depth[::stride, ::stride]
    rows = np.arange(0, camera.height, stride, dtype=np.float32)[:, None]
    cols = np.arange(0, camera.width, stride, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    s, c = math.sin(camera.pitch_rad), math.cos(camera.pitch_rad)
    ray_y = (rows - np.float32(camera.cy)) / np.float32(camera.fy)  # optical y / z per row
    with np.errstate(invalid="ignore"):
        height = np.float32(camera.height_m) + d * (np.float32(s) - np.float32(c) * ray_y)
        band = valid & (height >= config.min_height_m) & (height <= config.max_height_m)
    # only the points in the band need a bearing and a range: a few percent of a frame
    vv, uu = np.nonzero(band)
    z = d[vv, uu]
    lateral = -(cols[uu] - np.float32(camera.cx)) / np.float32(camera.fx) * z
    forward = z * (np.float32(s) * ray_y[vv, 0] + np.float32(c))
    horizontal = np.hypot(forward, lateral)
    index = np.floor((np.arctan2(lateral, forward) - right) / step).astype(np.int64)
    keep = (index >= 0) & (index < bins) & (horizontal <= config.range_max_m)
    nearest = np.full(bins, np.inf, np.float32)
    np.minimum.at(nearest, index[keep], horizontal[keep].astype(np.float32))
    # a bearing is described when its column has any valid depth (its bearing on the horizon row, where rays are level)
    column_bearing = -np.arctan((cols - camera.cx) * c / camera.fx)
    column_index = np.clip(np.floor((column_bearing - right) / step).astype(np.int64), 0, bins - 1)
    seen = np.zeros(bins, bool)
    seen[column_index[valid.any(axis=0)]] = True
    seen[index[keep]] = True
    ranges = np.where(seen, nearest, np.nan).astype(np.float32)
    ranges[np.isfinite(ranges) & (ranges < config.range_min_m)] = -np.inf
    first = right + 0.5 * step  # each bearing at its bin's centre
    return Scan(ranges, first, first + step * (bins - 1), step, config.range_min_m, config.range_max_m)


@dataclass
class ScanScore:
    """A predicted scan against a reference one (the same scan built from LiDAR), on the bearings where the
    reference has an obstacle nearer than ``near_m``: range A.Rel, the share missed (reported more than ``1.5×``
    too far, or not at all) and phantom obstacles (any bearing with a reference range where the prediction is under
    half of it, or an obstacle where the reference saw only free space)."""

    bearings: int
    abs_rel: float
    missed: int
    phantoms: int
    compared: int
    #: near bearings the prediction leaves without any obstacle (NaN, +inf or -inf): A.Rel is over the others
    missed_not_found: int = 0

    @property
    def missed_share(self) -> float:
        return self.missed / self.bearings if self.bearings else math.nan

    @property
    def phantom_share(self) -> float:
        return self.phantoms / self.compared if self.compared else math.nan

    def as_dict(self) -> dict[str, float]:
        return {"near_bearings": self.bearings, "abs_rel": self.abs_rel, "missed": self.missed,
                "missed_share": self.missed_share, "phantoms": self.phantoms, "phantom_share": self.phantom_share,
                "compared_bearings": self.compared}


def score_scan(predicted: Scan, reference: Scan, near_m: float = 20.0, missed_factor: float = 1.5) -> ScanScore:
    """:class:`ScanScore` of two scans of the same bearings (the same camera and config)."""
    if len(predicted.ranges) != len(reference.ranges):
        raise ValueError(f"scans of {len(predicted.ranges)} and {len(reference.ranges)} bearings cannot be compared")
    p, r = predicted.ranges.astype(np.float64), reference.ranges.astype(np.float64)
    near = np.isfinite(r) & (r > 0) & (r < near_m)
    found = near & np.isfinite(p) & (p > 0)
    abs_rel = float(np.mean(np.abs(p[found] - r[found]) / r[found])) if found.any() else math.nan
    missed = int(np.sum(near & ~(np.isfinite(p) & (p <= missed_factor * r))))
    known = ~np.isnan(r) & ~np.isnan(p)  # bearings both scans describe (an obstacle or free space)
    phantom = known & np.isfinite(p) & (p > 0) & (np.isposinf(r) | (np.isfinite(r) & (p < 0.5 * r)))
    return ScanScore(int(near.sum()), abs_rel, missed, int(phantom.sum()), int(known.sum()), int((near & ~found).sum()))


class ScanTally:
    """Scan scores of many frames pooled by bearing (the bearings of every frame count alike), mergeable across a
    fleet's shards."""

    def __init__(self) -> None:
        self.frames = self.bearings = self.missed = self.phantoms = self.compared = 0
        self.abs_rel_sum, self.found = 0.0, 0

    def add(self, score: ScanScore) -> None:
        self.frames += 1
        self.bearings += score.bearings
        self.missed += score.missed
        self.phantoms += score.phantoms
        self.compared += score.compared
        if math.isfinite(score.abs_rel):
            found = score.bearings - score.missed_not_found
            self.abs_rel_sum += score.abs_rel * found
            self.found += found

    def merge(self, other: "ScanTally") -> None:
        for name in ("frames", "bearings", "missed", "phantoms", "compared", "abs_rel_sum", "found"):
            setattr(self, name, getattr(self, name) + getattr(other, name))

    def summary(self) -> dict[str, float]:
        """``scan`` in metrics.json (empty when no frame was scored with a scan)."""
        if not self.frames:
            return {}
        return {"frames": self.frames, "near_bearings": self.bearings,
                "abs_rel": self.abs_rel_sum / self.found if self.found else math.nan,
                "missed": self.missed, "missed_share": self.missed / self.bearings if self.bearings else math.nan,
                "phantoms": self.phantoms, "phantom_share": self.phantoms / self.compared if self.compared else math.nan}

"""A rectified stereo pair as a training signal: the right camera as a view to synthesise from (a
:class:`~gvdepth_core.data.base.SourceFrame` at the baseline), and dense semi-global matching depth with a left-right
consistency check as confidence-weighted pseudo-labels where the LiDAR does not reach (above its top row, far
ground, moving cars and cyclists). Torch-free; OpenCV's SGBM does the matching.

Conventions: the pair is rectified, rows aligned, both cameras with the left one's intrinsics; the right camera sits
``baseline_m`` to the left camera's right (+x), so a left-camera point ``p`` is ``p - (b, 0, 0)`` in the right camera
and a pixel at depth ``z`` appears ``f_x b / z`` pixels further left in the right image.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..geometry.camera import Camera
from ..evaluation.scoring import CUES

#: where SGM depth is kept as a label (m): nearer, the disparity range runs out; farther, a pixel of disparity is
#: more than 10% of the depth (KITTI: f b = 389 px m; at 40 m, 9.7 px of disparity)
STEREO_DEPTH_RANGE_M = (3.0, 40.0)


def right_from_left(baseline_m: float) -> np.ndarray:
    """4x4: left-camera points to right-camera points (a pure translation along x)."""
    out = np.eye(4)
    out[0, 3] = -float(baseline_m)
    return out


def _sgbm(max_disparity: int, block: int):
    import cv2

    return cv2.StereoSGBM_create(minDisparity=0, numDisparities=max_disparity, blockSize=block,
                                 P1=8 * 3 * block * block, P2=32 * 3 * block * block, uniquenessRatio=10,
                                 speckleWindowSize=100, speckleRange=2, disp12MaxDiff=-1,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def disparities(left: np.ndarray, right: np.ndarray, max_disparity: int = 128, block: int = 5):
    """(left disparity, right disparity) in pixels, float32, NaN where SGBM found none. The right one is SGBM of the
    mirrored pair (the right image as the reference), mirrored back."""
    if left.shape != right.shape:
        raise ValueError(f"the stereo pair differs in size: {left.shape} and {right.shape}")
    import cv2

    max_disparity = int(-(-max_disparity // 16) * 16)  # SGBM wants a multiple of 16
    matcher = _sgbm(max_disparity, block)
    # SGBM leaves the reference image's first max_disparity columns empty: pad them away (the padding is flat, so
    # nothing matches into it with confidence; what truly has no partner the left-right check drops)
    pad = max_disparity

    def padded(image):
        return cv2.copyMakeBorder(np.ascontiguousarray(image), 0, 0, pad, 0, cv2.BORDER_REPLICATE)

    d_left = matcher.compute(padded(left), padded(right))[:, pad:].astype(np.float32) / 16.0
    d_right = matcher.compute(padded(right[:, ::-1]), padded(left[:, ::-1]))[:, pad:]
    d_right = np.ascontiguousarray(d_right[:, ::-1]).astype(np.float32) / 16.0
    for d in (d_left, d_right):
        d[d <= 0] = np.nan
    return d_left, d_right


def left_right_consistent(d_left: np.ndarray, d_right: np.ndarray, max_difference_px: float = 1.0) -> np.ndarray:
    """Pixels whose left disparity lands on a right pixel that matches back within ``max_difference_px``: the rest
    are occluded in the right view or mismatched."""
    height, width = d_left.shape
    u = np.arange(width, dtype=np.float32)[None, :]
    target = np.rint(u - d_left)
    inside = np.isfinite(target) & (target >= 0) & (target < width)
    rows = np.broadcast_to(np.arange(height)[:, None], d_left.shape)
    back = np.full(d_left.shape, np.nan, np.float32)
    back[inside] = d_right[rows[inside], target[inside].astype(int)]
    with np.errstate(invalid="ignore"):
        return inside & (np.abs(back - d_left) <= max_difference_px)


@dataclass
class StereoDepth:
    """Metric depth from a rectified pair (NaN where not kept) and its confidence in [0, 1] (0 where not kept)."""

    depth: np.ndarray
    confidence: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth)


def stereo_depth(left_rgb: np.ndarray, right_rgb: np.ndarray, camera: Camera, baseline_m: float, *,
                 depth_range_m: tuple[float, float] = STEREO_DEPTH_RANGE_M, max_difference_px: float = 1.0,
                 block: int = 5) -> StereoDepth:
    """SGM depth of the left image, kept where the left-right check passes and within ``depth_range_m``. Confidence
    falls linearly with the left-right difference (1 at 0 px, 0 at ``max_difference_px``) and with the depth's share
    of the range (a far pixel's disparity error is a larger share of its depth)."""
    import cv2

    if baseline_m <= 0:
        raise ValueError(f"the stereo baseline must be positive, got {baseline_m} m")
    grey = [cv2.cvtColor(np.ascontiguousarray(x), cv2.COLOR_RGB2GRAY) if x.ndim == 3 else x for x in (left_rgb, right_rgb)]
    focal_baseline = camera.fx * baseline_m
    near, far = depth_range_m
    d_left, d_right = disparities(*grey, max_disparity=int(np.ceil(focal_baseline / near)) + 1, block=block)
    keep = left_right_consistent(d_left, d_right, max_difference_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(keep, focal_baseline / d_left, np.nan).astype(np.float32)
        keep &= (depth >= near) & (depth <= far)
        depth[~keep] = np.nan
        height, width = d_left.shape
        u = np.arange(width, dtype=np.float32)[None, :]
        target = np.clip(np.rint(u - np.nan_to_num(d_left)), 0, width - 1).astype(int)
        rows = np.broadcast_to(np.arange(height)[:, None], d_left.shape)
        difference = np.abs(d_right[rows, target] - d_left)
        confidence = np.clip(1.0 - difference / max_difference_px, 0.0, 1.0) * np.clip(1.0 - depth / (2 * far), 0, 1)
    return StereoDepth(depth, np.where(keep, confidence, 0.0).astype(np.float32))


#: gaps that :func:`filled_between` closes (pixels, down the columns and along the rows): KITTI's 64 beams leave
#: about 5 rows between scan lines, on a road that SGM rarely matches (little texture, sunlit)
SURFACE_GAP_PX = (8, 3)
#: ... between two depths whose inverses differ by at most this share, beside what the ground plane's own inverse
#: depth changes over the gap (the same surface, not an edge across the gap)
SURFACE_STEP = 0.1


def _fill_columns(depth: np.ndarray, max_gap: int, max_step: float, rate: float) -> np.ndarray:
    """Gaps of at most ``max_gap`` pixels down each column between two depths of one surface (inverse depths within
    ``max_step`` of each other plus ``rate`` per pixel of the gap), filled by linear interpolation of inverse depth
    (exact on any plane: 1/z is affine in the pixel coordinates)."""
    height = depth.shape[0]
    known = np.isfinite(depth) & (depth > 0)
    rows = np.broadcast_to(np.arange(height)[:, None], depth.shape)
    above = np.maximum.accumulate(np.where(known, rows, -1), axis=0)
    below = np.flip(np.minimum.accumulate(np.flip(np.where(known, rows, height), 0), axis=0), 0)
    gap = ~known & (above >= 0) & (below < height) & (below - above - 1 <= max_gap)
    cols = np.broadcast_to(np.arange(depth.shape[1])[None, :], depth.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        inverse_above = 1.0 / depth[np.clip(above, 0, height - 1), cols]
        inverse_below = 1.0 / depth[np.clip(below, 0, height - 1), cols]
        gap &= np.abs(inverse_above - inverse_below) <= max_step * np.minimum(inverse_above, inverse_below) + \
            rate * (below - above)
        t = (rows - above) / np.maximum(below - above, 1)
        filled = 1.0 / ((1 - t) * inverse_above + t * inverse_below)
    return np.where(gap, filled, depth).astype(np.float32)


def filled_between(depth: np.ndarray, camera: Camera, max_gap_px: tuple[int, int] = SURFACE_GAP_PX,
                   max_step: float = SURFACE_STEP) -> np.ndarray:
    """A sparse depth map (NaN where empty) with its short gaps closed, down the columns (up to ``max_gap_px[0]``)
    and then along the rows (``max_gap_px[1]``), wherever the two depths across a gap are of one surface: the
    surface between a LiDAR's scan lines. Down a column the ground's inverse depth changes by cos θ / (f_y h) a row,
    so that much more is let through there; an edge stays open."""
    ground_rate = np.cos(camera.pitch_rad) / (camera.fy * camera.height_m)
    down = _fill_columns(depth, max_gap_px[0], max_step, ground_rate)
    return np.ascontiguousarray(_fill_columns(down.T, max_gap_px[1], max_step, 0.0).T)


def sample_stereo_depth(sample) -> StereoDepth:
    """:func:`stereo_depth` of a sample with a rectified right camera (``Sample.right``, at the baseline its
    ``source_from_target`` gives)."""
    if sample.right is None:
        raise ValueError(f"{sample.name}: no right camera (stereo needs a reader that gives one: kitti-raw)")
    return stereo_depth(sample.image, sample.right.image, sample.camera, -float(sample.right.source_from_target[0, 3]))


class StereoCheck:
    """Each cue's depth against SGM stereo depth where no LiDAR return supervises: above the scan's top row (walls,
    trees, far cars; ``above_lidar``) and on every pixel without a return (``no_lidar``), A.Rel pooled over pixels.
    Stereo pixels below ``min_confidence`` and sky-blue ones (SGM matches haze at 3-40 m) are left out; frames without
    a right camera are counted, not scored. ``cache`` (name -> StereoDepth) shares the matching between models.
    Use as ``evaluate(on_frame=...)``."""

    REGIONS = ("above_lidar", "no_lidar")

    def __init__(self, min_confidence: float = 0.5, cache: dict[str, StereoDepth] | None = None):
        self.min_confidence = min_confidence
        self.cache = {} if cache is None else cache
        self.frames = self.without_right = 0
        self.sums = {(region, cue): 0.0 for region in self.REGIONS for cue in CUES}
        self.pixels = dict.fromkeys(self.REGIONS, 0)
        self.scored = {(region, cue): 0 for region in self.REGIONS for cue in CUES}

    def regions(self, sample) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per region, its pixels and their stereo depth."""
        from .sky import blue_pixels, scan_top_row

        if sample.name not in self.cache:
            self.cache[sample.name] = sample_stereo_depth(sample)
        stereo = self.cache[sample.name]
        measured = sample.measured_depth  # a frame with SGM labels: where the sensor itself returned
        returned = np.isfinite(measured) & (measured > 0)
        usable = stereo.valid & (stereo.confidence >= self.min_confidence) & ~blue_pixels(sample.image) & ~returned
        above = usable.copy()
        if returned.any():
            above[int(np.floor(scan_top_row(returned))):] = False
        return {"above_lidar": (above, stereo.depth), "no_lidar": (usable, stereo.depth)}

    def __call__(self, sample, pred, mask) -> None:
        if sample.right is None:
            self.without_right += 1
            return
        self.frames += 1
        for region, (pixels, reference) in self.regions(sample).items():
            self.pixels[region] += int(pixels.sum())
            for cue, attr in CUES.items():
                values = getattr(pred, attr)[pixels]
                finite = np.isfinite(values)  # beyond max_depth is NaN: not scored, counted by scored/pixels
                truth = reference[pixels][finite]
                self.sums[region, cue] += float(np.sum(np.abs(values[finite] - truth) / truth))
                self.scored[region, cue] += int(finite.sum())

    def summary(self) -> dict[str, Any]:
        """Per region: pixels, and per cue A.Rel and the share of the region's pixels it gave a depth."""
        out: dict[str, Any] = {"frames": self.frames, "frames_without_right_camera": self.without_right}
        for region in self.REGIONS:
            row: dict[str, Any] = {"pixels": self.pixels[region]}
            for cue in CUES:
                n = self.scored[region, cue]
                row[cue] = {"abs_rel": self.sums[region, cue] / n if n else float("nan"),
                            "answered": n / self.pixels[region] if self.pixels[region] else float("nan")}
            out[region] = row
        return out

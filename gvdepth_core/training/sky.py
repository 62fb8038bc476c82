"""The sky of real frames, which no LiDAR return marks: a training label and the check that scores it.

The synthetic world knows its sky exactly. A real LiDAR frame only says where no return came back, and a missing
return is not sky by itself: glass, black paint and everything above the scan's vertical field of view return
nothing too. Colour does not settle it either (on KITTI, pale walls above the scan are as blue as the sky). The
label is therefore the part of the image the scan swept without a return (:func:`no_return_sky`); the check
(:class:`RealSkyCheck`) scores the blue sky everywhere in the top of the image, where no label reached.
"""
from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from ..geometry.formulas import Camera
from ..inference.predictor import Prediction
from ..evaluation.scoring import CUES

#: blue: B exceeds R by this much (8-bit), B ≥ G, and B above a floor (a dark blue car is not sky)
BLUE_MARGIN = 15
BLUE_FLOOR = 80


def blue_pixels(image: np.ndarray) -> np.ndarray:
    """Sky-coloured pixels of an 8-bit RGB image (H x W x 3): clearly blue and not dark."""
    rgb = image.astype(np.int16)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (b > r + BLUE_MARGIN) & (b >= g) & (b > BLUE_FLOOR)


def no_return_sky(image: np.ndarray, depth: np.ndarray, camera: Camera, window: int = 8, margin_rows: int = 3,
                  min_brightness: int = 60) -> np.ndarray:
    """The sky label of a real LiDAR frame (bool H x W): pixels the scan swept without any return.

    A beam at a fixed elevation meets near and far surfaces on about one image row (up to the LiDAR-camera
    offset), so the scan's upper edge is one row: the highest returns of the frame. Between that row and the
    horizon every surface within range returns something; a pixel there with no return within ``window``
    pixels (more than a beam spacing) saw nothing within range. Above the scan's upper edge nothing is known
    (walls and trees rise there) and nothing is labelled. Dark pixels are left out (black paint and glass
    return nothing either)."""
    height, width = depth.shape
    returned = np.isfinite(depth) & (depth > 0)
    if not returned.any():
        return np.zeros_like(returned)
    scan_top = scan_top_row(returned)
    near_return = _near(returned, window)
    v = np.arange(height)[:, None]
    band = (v > scan_top + margin_rows) & (v < camera.horizon_row)
    bright = image.astype(np.int16).max(axis=2) > min_brightness
    return band & ~near_return & bright


def scan_top_row(returned: np.ndarray) -> float:
    """The scan's upper edge: the row of the frame's highest returns (a low percentile, not one stray return)."""
    return float(np.percentile(np.nonzero(returned)[0], 0.5))


def _near(returned: np.ndarray, radius: int) -> np.ndarray:
    """Pixels within ``radius`` (a square) of a return."""
    size = 2 * radius + 1
    return cv2.dilate(returned.astype(np.uint8), np.ones((size, size), np.uint8)).astype(bool)


def sky_candidates(image: np.ndarray, depth: np.ndarray, top_fraction: float = 0.3) -> np.ndarray:
    """What :class:`RealSkyCheck` scores: blue pixels in the top ``top_fraction`` of the image with no LiDAR
    return (bool H x W). Looser than :func:`no_return_sky`, so a label that learned to fit it is still checked
    where the label said nothing."""
    mask = blue_pixels(image) & ~(np.isfinite(depth) & (depth > 0))
    mask[int(round(top_fraction * image.shape[0])):] = False
    return mask


class RealSkyCheck:
    """Share of real sky pixels (:func:`sky_candidates`) that get a published depth (nearer than the predictor's
    max_depth: they become points), per cue, with the median depth given to them, and the fused share still
    published under each σ/D gate of ``gates`` (the node's points/depth_max_relative_uncertainty). Use as
    ``evaluate(on_frame=...)``."""

    def __init__(self, top_fraction: float = 0.3, gates: tuple[float, ...] = (0.2,)):
        self.top_fraction = top_fraction
        self.gates = tuple(gates)
        self.pixels = 0
        self.published = dict.fromkeys(CUES, 0)
        self.gated = dict.fromkeys(self.gates, 0)
        self.depths: list[np.ndarray] = []
        self.per_frame: list[dict[str, float]] = []

    def __call__(self, sample, pred: Prediction, mask: np.ndarray) -> None:
        sky = sky_candidates(sample.image, sample.depth, self.top_fraction)
        count = int(sky.sum())
        if not count:
            return
        self.pixels += count
        row = {"name": sample.name, "pixels": count}
        for cue, attr in CUES.items():
            values = getattr(pred, attr)[sky]
            published = int(np.isfinite(values).sum())
            self.published[cue] += published
            row[f"published_{cue}"] = published / count
        fused = pred.depth[sky]
        if self.gates:
            with np.errstate(invalid="ignore"):
                published = np.isfinite(fused)
                relative = pred.relative_uncertainty[sky]
                for gate in self.gates:
                    self.gated[gate] += int((published & (relative <= gate)).sum())
        self.depths.append(fused[np.isfinite(fused)])
        self.per_frame.append(row)

    def summary(self) -> dict[str, Any]:
        if not self.pixels:
            return {"sky_pixels": 0}
        depths = np.concatenate(self.depths) if self.depths else np.zeros(0)
        return {"sky_pixels": self.pixels, "top_fraction": self.top_fraction,
                **{f"published_{cue}": n / self.pixels for cue, n in self.published.items()},
                "published_fused_gated": {f"{gate:g}": n / self.pixels for gate, n in self.gated.items()},
                "median_published_depth_m": float(np.median(depths)) if depths.size else float("nan"),
                "per_frame": self.per_frame}


class SkyCheck:
    """Share of sky pixels (where the sample knows its sky) published with a depth, i.e. nearer than the
    predictor's max_depth, for the fused depth and each cue. Use as ``evaluate(on_frame=...)``."""

    def __init__(self):
        self.sky = 0
        self.published = dict.fromkeys(CUES, 0)

    def __call__(self, sample, pred: Prediction, mask: np.ndarray) -> None:
        if sample.sky is None or not sample.sky.any():
            return
        self.sky += int(sample.sky.sum())
        for cue, attr in CUES.items():
            self.published[cue] += int(np.isfinite(getattr(pred, attr)[sample.sky]).sum())

    def summary(self) -> dict[str, Any]:
        return {"sky_pixels": self.sky,
                **{f"published_{cue}": (n / self.sky if self.sky else math.nan) for cue, n in self.published.items()}}


def unobserved_top(depth: np.ndarray, camera: Camera, margin_px: int = 9) -> np.ndarray:
    """The part of a real LiDAR frame above both the scan's upper edge and the horizon, more than ``margin_px``
    from any return and connected to the image's top edge: where the image may show sky, walls or tree tops and
    no GT says which (bool H x W)."""
    returned = np.isfinite(depth) & (depth > 0)
    if not returned.any():
        return np.zeros_like(returned)
    limit = min(scan_top_row(returned), camera.horizon_row) - margin_px
    free = ~_near(returned, margin_px)
    free[max(0, int(np.floor(limit))):] = False
    count, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    touching = np.unique(labels[0][free[0]])
    return np.isin(labels, touching) & free


def replace_sky(sample, rng: np.random.Generator, probability: float = 0.5):
    """With ``probability``, paint a sky over a real LiDAR frame's :func:`unobserved_top` and label it sky (beside
    any sky label it has, e.g. :func:`no_return_sky`'s).

    Real frames cannot say where their sky is (KITTI's is mostly white, and its pale walls are as blue as a
    clear sky), so the network learns "blue means far" from the synthetic world only, and "pale and smooth means
    a wall a few metres away" from KITTI; a clear real sky (DDAD's) then came out at 2-70 m. Replacing the part
    of the image no LiDAR return describes with a sky, and saying so, makes the pair consistent: what the image
    shows there is sky. A vertical gradient of a random clear or overcast colour, with a little noise."""
    if sample.lidar is None or rng.random() >= probability:  # not a real LiDAR frame: the synthetic world knows its sky
        return sample
    from dataclasses import replace

    region = unobserved_top(sample.depth, sample.camera)
    if region.sum() < 0.01 * region.size:
        return sample
    height = sample.image.shape[0]
    clear = rng.random() < 0.7
    top = np.array([rng.uniform(0.35, 0.6), rng.uniform(0.55, 0.75), rng.uniform(0.85, 1.0)]) if clear else \
        np.full(3, rng.uniform(0.7, 1.0))
    horizon = np.clip(top + rng.uniform(0.1, 0.3), 0, 1)
    t = np.clip(np.arange(height) / max(sample.camera.horizon_row, 1.0), 0, 1)[:, None]
    gradient = (top[None] * (1 - t) + horizon[None] * t)[:, None, :]  # H x 1 x 3
    sky_rgb = np.clip(gradient + rng.normal(0, 0.01, (height, sample.image.shape[1], 3)), 0, 1)
    image = np.where(region[..., None], (sky_rgb * 255).astype(np.uint8), sample.image)
    return replace(sample, image=image, sky=region if sample.sky is None else sample.sky | region)

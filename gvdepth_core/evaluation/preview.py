"""Coloured previews of depth maps, for people to look at."""
from __future__ import annotations

import cv2
import numpy as np



def side_by_side(*images: np.ndarray) -> np.ndarray:
    """Stack BGR images vertically, resized to the first one's width."""
    width = images[0].shape[1]
    rows = [img if img.shape[1] == width else
            cv2.resize(img, (width, round(img.shape[0] * width / img.shape[1]))) for img in images]
    return np.concatenate(rows, axis=0)


def depth_range(*maps: np.ndarray, percentiles: tuple[float, float] = (2.0, 98.0),
                limits: tuple[float, float] = (1.0, 80.0)) -> tuple[float, float]:
    """A colour range for one image: the given percentiles of the first map's finite depths (the LiDAR, where
    there is one; the next map where it is empty), within ``limits``, so that a street 5-40 m deep spreads over
    the whole colour map instead of one end of a 1-80 m one."""
    for depth in maps:
        values = depth[np.isfinite(depth) & (depth > 0)]
        if values.size:
            lo, hi = np.percentile(values, percentiles)
            lo, hi = max(float(lo), limits[0]), min(float(hi), limits[1])
            return (lo, hi) if hi > lo * 1.05 else (lo, lo * 1.05)
    return limits


def _diverging() -> np.ndarray:
    """Blue through white to red, as a user colour map for cv2.applyColorMap (256 x 1 x 3, BGR)."""
    t = np.linspace(-1.0, 1.0, 256)
    fade = np.round(255 * (1 - np.abs(t))).astype(np.uint8)
    full = np.full(256, 255, np.uint8)
    blue, red = np.where(t < 0, full, fade), np.where(t > 0, full, fade)
    return np.stack([blue, fade, red], 1)[:, None, :]


#: for :func:`colorize_log` and :func:`colour_bar`: low values blue, the scale's middle white, high values red
DIVERGING = _diverging()


def colorize_log(values: np.ndarray, lo: float, hi: float, colormap: int | np.ndarray = cv2.COLORMAP_TURBO,
                 reverse: bool = True) -> np.ndarray:
    """Positive values -> BGR on a log scale over [lo, hi] (``reverse``: low values at the map's high end, i.e.
    near is red on TURBO); NaN and non-positive values are black. ``colormap``: an OpenCV colour map or a
    256 x 1 x 3 table such as :data:`DIVERGING`."""
    values = np.asarray(values, np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (np.log(np.clip(values, lo, hi)) - np.log(lo)) / (np.log(hi) - np.log(lo))
        valid = values > 0
    t = np.where(valid, 1.0 - t if reverse else t, 0.0)
    colour = cv2.applyColorMap(np.round(t * 255).astype(np.uint8), colormap)
    colour[~valid] = 0
    return colour


def colour_bar(width: int, lo: float, hi: float, colormap: int | np.ndarray = cv2.COLORMAP_TURBO, reverse: bool = True,
               height: int = 30) -> np.ndarray:
    """A horizontal colour bar for :func:`colorize_log`, with its ends and round values between them marked."""
    ramp = np.exp(np.linspace(np.log(lo), np.log(hi), width, dtype=np.float32))[None].repeat(12, 0)
    bar = np.zeros((height, width, 3), np.uint8)
    bar[:12] = colorize_log(ramp, lo, hi, colormap, reverse)
    span = np.log(hi) - np.log(lo)
    ticks = [t for t in (0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 3, 5, 7, 10, 15, 20, 30, 40, 50, 60, 80, 100)
             if np.log(lo) + 0.07 * span <= np.log(t) <= np.log(hi) - 0.07 * span]  # clear of the ends' labels
    for t in [lo, *ticks, hi]:
        x = int(round((np.log(t) - np.log(lo)) / span * (width - 1)))
        cv2.line(bar, (x, 10), (x, 15), (255, 255, 255), 1)
        text = f"{t:.2g}"
        cv2.putText(bar, text, (min(max(x - 8, 0), width - 26), 27), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
    return bar


def grow_points(values: np.ndarray, radius_px: float = 1.5) -> np.ndarray:
    """Sparse values (NaN or non-positive: none) spread to the pixels within ``radius_px`` of one, each pixel
    taking its nearest point's value unchanged (no max or mean of neighbours: an error map keeps its sign)."""
    has = np.isfinite(values) & (values > 0)
    if not has.any():
        return np.full(values.shape, np.nan, np.float32)
    distance, label = cv2.distanceTransformWithLabels((~has).astype(np.uint8), cv2.DIST_L2, 3,
                                                      labelType=cv2.DIST_LABEL_PIXEL)
    point_values = np.concatenate([[np.nan], values[has]]).astype(np.float32)  # labels count points in raster order from 1
    return np.where(distance <= radius_px, point_values[label], np.float32(np.nan))


def depth_panel(rgb: np.ndarray, gt: np.ndarray, depth: np.ndarray, relative_sigma: np.ndarray | None = None,
                width: int = 640, max_relative_sigma: float = 0.5, error_limit: float = 2.0) -> np.ndarray:
    """One frame for people to judge whether obstacles are where the LiDAR says: the image, the LiDAR points on
    the dimmed image, and the fused depth in one colour range (:func:`depth_range`, log scale, with a bar); the
    fused depth over the LiDAR's at its points (blue too near, white right, red too far; 1/``error_limit`` to
    ``error_limit``, log scale, with a bar): where the errors lie (an object's top edge taking the background's
    depth, a window the sky's); then σ/D with its own bar (0.01 to ``max_relative_sigma``). BGR uint8,
    ``width`` wide."""
    if error_limit <= 1.0:
        raise ValueError(f"depth_panel: error_limit must be above 1, got {error_limit}")
    lo, hi = depth_range(gt, depth)
    height = round(width * rgb.shape[0] / rgb.shape[1])
    size = (width, height)
    image = cv2.resize(np.ascontiguousarray(rgb[..., ::-1]), size, interpolation=cv2.INTER_AREA)
    # LiDAR points, grown to stay visible after the resize (1.5 px of the panel), over the dimmed image
    radius = 1.5 * max(1.0, rgb.shape[1] / width)
    points = cv2.resize(grow_points(gt, radius), size, interpolation=cv2.INTER_NEAREST)
    lidar = np.where(np.isfinite(points)[..., None], colorize_log(points, lo, hi), image // 3)
    fused = colorize_log(cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST), lo, hi)
    with np.errstate(invalid="ignore", divide="ignore"):
        # a LiDAR point where the model gives no depth (beyond its range) counts as too far
        ratio = np.where(np.isfinite(gt) & (gt > 0), np.where(np.isfinite(depth), depth / gt, error_limit), np.nan)
    ratio = cv2.resize(grow_points(ratio, radius), size, interpolation=cv2.INTER_NEAREST)
    error = np.where(np.isfinite(ratio)[..., None],
                     colorize_log(np.clip(ratio, 1 / error_limit, error_limit), 1 / error_limit, error_limit,
                                  DIVERGING, reverse=False), image // 3)
    rows = [image, lidar, fused, colour_bar(width, lo, hi), error,
            colour_bar(width, 1 / error_limit, error_limit, DIVERGING, reverse=False)]
    if relative_sigma is not None:
        rel = cv2.resize(relative_sigma, size, interpolation=cv2.INTER_NEAREST)
        rows += [colorize_log(rel, 0.01, max_relative_sigma, cv2.COLORMAP_INFERNO, reverse=False),
                 colour_bar(width, 0.01, max_relative_sigma, cv2.COLORMAP_INFERNO, reverse=False)]
    labels = ("image", "LiDAR (m, bar below)", "fused depth (m, bar below)", "",
              "fused / LiDAR: blue too near, red too far (bar below)", "", "sigma / depth (bar below)")
    for row, label in zip(rows, labels):
        cv2.putText(row, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
    return np.concatenate(rows, 0)

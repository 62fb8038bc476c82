"""A depth map moved into another camera pose: forward projection with a z-buffer."""
from __future__ import annotations

import numpy as np

from ..geometry.camera import Camera

#: a one-pixel crack between two warped pixels is filled where their depths agree this closely (relative): a surface
#: the motion magnifies (the road ahead as the camera drives on) leaves such cracks, a disocclusion does not
CRACK_AGREEMENT = 0.05


def forward_warp(depth: np.ndarray, camera: Camera, target_from_source: np.ndarray,
                 *values: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """``depth`` (H x W, m, NaN where unknown) seen from ``camera`` moved into the pose ``target_from_source``
    (4x4: source camera coordinates -> target camera coordinates, REP-103 optical), same intrinsics.

    Returns the target's depth (its z, NaN where nothing lands: outside the source's view, disocclusions) and each
    of ``values`` (H x W maps carried with the points, e.g. a variance or an age) where the depth came from. Where
    several points land on one pixel the nearest is kept (the z-buffer)."""
    depth = np.asarray(depth, np.float32)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth is {depth.shape[1]}x{depth.shape[0]}, the camera {camera.width}x{camera.height}")
    transform = np.asarray(target_from_source, np.float64)
    if transform.shape != (4, 4) or not np.all(np.isfinite(transform)):
        raise ValueError("target_from_source must be a finite 4x4 transform")
    for value in values:
        if value.shape != depth.shape:
            raise ValueError(f"a carried map is {value.shape}, the depth {depth.shape}")
    valid = np.isfinite(depth) & (depth > 0)
    rows, cols = np.nonzero(valid)
    z = depth[rows, cols].astype(np.float64)
    points = np.stack([(cols - camera.cx) / camera.fx * z, (rows - camera.cy) / camera.fy * z, z])
    moved = transform[:3, :3] @ points + transform[:3, 3:4]
    out_depth = np.full(depth.shape, np.nan, np.float32)
    out_values = [np.full(depth.shape, np.nan, np.float32) for _ in values]
    ahead = moved[2] > 1e-3
    if not ahead.any():
        return out_depth, out_values
    moved, source = moved[:, ahead], (rows[ahead], cols[ahead])
    u = np.rint(camera.fx * moved[0] / moved[2] + camera.cx).astype(np.int64)
    v = np.rint(camera.fy * moved[1] / moved[2] + camera.cy).astype(np.int64)
    inside = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    if not inside.any():
        return out_depth, out_values
    target, z_new = (v * camera.width + u)[inside], moved[2][inside]
    src_rows, src_cols = source[0][inside], source[1][inside]
    order = np.lexsort((z_new, target))  # by pixel, nearest first
    first = np.ones(order.size, bool)
    first[1:] = target[order][1:] != target[order][:-1]
    keep = order[first]
    out_depth.reshape(-1)[target[keep]] = z_new[keep]
    for out, value in zip(out_values, values):
        out.reshape(-1)[target[keep]] = value[src_rows[keep], src_cols[keep]]
    _fill_cracks(out_depth, out_values)
    return out_depth, out_values


def _fill_cracks(depth: np.ndarray, values: list[np.ndarray]) -> None:
    """Fill (in place) each empty pixel whose two neighbours across it, left-right or above-below, hold depths that
    agree within :data:`CRACK_AGREEMENT`, with the nearer neighbour's depth and values."""
    empty = np.isnan(depth)
    for axis in (1, 0):
        before, after = np.roll(depth, 1, axis), np.roll(depth, -1, axis)
        with np.errstate(invalid="ignore"):
            agree = empty & (np.abs(before - after) <= CRACK_AGREEMENT * np.minimum(before, after))
        edge = [slice(None)] * 2
        for index in (0, -1):  # np.roll wraps around: the image's border has no neighbour across
            edge[axis] = index
            agree[tuple(edge)] = False
        if not agree.any():
            continue
        take_before = agree & (before <= after)
        take_after = agree & ~take_before
        for shift, take in ((1, take_before), (-1, take_after)):
            for out in (depth, *values):
                out[take] = np.roll(out, shift, axis)[take]
        empty &= ~agree

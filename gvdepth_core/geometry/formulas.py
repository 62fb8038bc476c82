"""Camera geometry: the one home of every formula that ties pixels, depth and the ground plane.

Conventions (see ../shared/docs/method.md):
- Camera frame is REP-103 optical: x right, y down, z forward. Depth means z.
- Pixel (u, v): u column, v row counted from the top, pixel centres at integers.
- The ground plane in camera coordinates is ``n·p + h = 0`` with ``n = [0, -cos θ, sin θ]``;
  ``n·p + h`` is the height of point p above the ground. θ < 0 looks down.
- The horizon row is ``v_h = c_y + f_y tan θ``; the ground is visible only below it (v > v_h).

The canonical vertical map C_Y stores, per pixel, the image row ``v_G`` (counted from the top,
in the pixels of the image it belongs to) of the ground-plane projection of the pixel's 3D point.
The paper's ``y = H - v_G`` counts from the bottom; counting from the top makes C_Y independent
of how far the image extends downward, so padding and cropping the bottom change nothing.
Rows beyond the bottom edge (``v_G > H``) are the paper's *virtual extension*.

Batched functions take a camera tensor of shape [B, 6] = (fx, fy, cx, cy, height_m, pitch_rad),
built by :meth:`Camera.tensor` / :func:`stack_cameras`, and broadcast against maps [B, 1, H, W].
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import Tensor


from .camera import CAMERA_FIELDS, Camera, CameraError  # noqa: F401  (the camera, re-exported: one home each)
from .transforms import quaternion_from_matrix, rigid_transform, transform_points  # noqa: F401  (re-exported)


# Denominators below this are treated as "at the horizon".
_EPS = 1e-6


def stack_cameras(cameras: Sequence[Camera], dtype: torch.dtype = torch.float32,
                  device: torch.device | str | None = None) -> Tensor:
    """Batched camera tensor [B, 6]."""
    return torch.stack([c.tensor(dtype, device) for c in cameras])


# ---- helpers over camera tensors ------------------------------------------------------------------
def _unpack(cam: Tensor) -> tuple[Tensor, ...]:
    """Split [B, 6] into six [B, 1, 1, 1] tensors that broadcast over maps."""
    if cam.dim() != 2 or cam.shape[-1] != 6:
        raise CameraError(f"camera tensor must be [B, 6], got {tuple(cam.shape)}")
    return tuple(cam[:, i].reshape(-1, 1, 1, 1) for i in range(6))


def pixel_grid(height: int, width: int, stride: float = 1.0, *, like: Tensor) -> tuple[Tensor, Tensor]:
    """Full-resolution coordinates (u, v) of the pixel centres of a map at ``stride``.

    A map at stride s (H/s x W/s, from area-style downsampling) has its pixel (i, j) centred at
    ``(j + 0.5) * s - 0.5`` in full-resolution pixels. Returns [1, 1, h, w] tensors.
    """
    v = (torch.arange(height, dtype=like.dtype, device=like.device) + 0.5) * stride - 0.5
    u = (torch.arange(width, dtype=like.dtype, device=like.device) + 0.5) * stride - 0.5
    return u.reshape(1, 1, 1, -1).expand(1, 1, height, width), v.reshape(1, 1, -1, 1).expand(1, 1, height, width)


def horizon_row(cam: Tensor) -> Tensor:
    """Horizon row v_h = c_y + f_y tan θ, shape [B]."""
    _, fy, _, cy, _, pitch = (t.reshape(-1) for t in _unpack(cam))
    return cy + fy * torch.tan(pitch)


def inverse_ground_ratio(v: Tensor, cam: Tensor) -> Tensor:
    """h / d of the ground at row v: ``((v - c_y)/f_y) cos θ - sin θ``.

    Independent of the camera height, finite everywhere, positive exactly below the horizon.
    """
    _, fy, _, cy, _, pitch = _unpack(cam)
    return (v - cy) / fy * torch.cos(pitch) - torch.sin(pitch)


def ground_depth(v: Tensor, cam: Tensor) -> Tensor:
    """Depth of the ground plane seen at row v: ``f_y h / ((v - c_y) cos θ - f_y sin θ)``.

    +inf at and above the horizon, where the ray never meets the ground.
    """
    h = _unpack(cam)[4]
    g = inverse_ground_ratio(v, cam)
    return torch.where(g > _EPS, h / g.clamp_min(_EPS), torch.full_like(g, math.inf))


def bounded_ground_depth(v: Tensor, cam: Tensor, near_ratio: float, far_ratio: float) -> Tensor:
    """Ground depth clamped to [near_ratio, far_ratio] camera heights; far_ratio·h at and above the horizon.

    The finite ground prior GEDepth-style models blend with (the sky and the horizon get the far bound).
    """
    h = _unpack(cam)[4]
    ratio = 1.0 / inverse_ground_ratio(v, cam).clamp_min(1.0 / far_ratio)
    return h * ratio.clamp(near_ratio, far_ratio)


def ground_depth_map(cam: Tensor, height: int, width: int) -> Tensor:
    """Ground-plane depth for every pixel of an H x W image, [B, 1, H, W]; +inf above the horizon."""
    _, v = pixel_grid(height, width, like=cam)
    return ground_depth(v, cam).expand(-1, 1, height, width)


def row_for_ground_ratio(ratio: Tensor | float, cam: Tensor) -> Tensor:
    """Row whose ground depth is ``ratio * h`` (depth in camera heights), [B, 1, 1, 1].

    Inverse of :func:`ground_depth`. Because it depends on ratio = d/h only, bounds built from it
    do not change with the camera height.
    """
    _, fy, _, cy, _, pitch = _unpack(cam)
    return cy + fy * (1.0 / ratio + torch.sin(pitch)) / torch.cos(pitch)


def vct_bounds(cam: Tensor, far_ratio: float, near_ratio: float) -> tuple[Tensor, Tensor]:
    """(v_far, v_near): the C_Y regression range.

    v_far is the row of ground at ``far_ratio`` camera heights (the paper's y_max from d_max), strictly
    below the horizon; v_near is the ground row at ``near_ratio`` heights, usually far below the image's
    bottom edge (the virtual extension) so that near objects whose ground contact is out of view
    still have a C_Y.
    """
    if not (0 < near_ratio < far_ratio):
        raise ValueError(f"VCT bounds need 0 < near_ratio < far_ratio, got {near_ratio}, {far_ratio}")
    return row_for_ground_ratio(far_ratio, cam), row_for_ground_ratio(near_ratio, cam)


def row_below(own: Tensor, offset: Tensor, cam: Tensor, near_ratio: float) -> Tensor:
    """C_Y from a non-negative offset below each pixel's own row: the row whose ground ratio h/d is the
    pixel's own ``own`` (:func:`own_ground_ratio`, at least the far bound's) plus ``offset``, at most the near
    bound's.

    ``offset`` is in normalised rows along the ground (Δ(h/d) = Δv cos θ / f_y), so it means the same on every
    camera; offset 0 on a pixel below the far row gives exactly its ground depth through :func:`vct`.
    """
    return row_for_ground_ratio(1.0 / (own + offset).clamp_max(1.0 / near_ratio), cam)


def own_ground_ratio(v: Tensor, cam: Tensor, far_ratio: float, near_ratio: float) -> Tensor:
    """h/d of the ground seen at row v, within the C_Y bounds: the ratio a relative C_Y offset adds to."""
    return inverse_ground_ratio(v, cam).clamp(1.0 / far_ratio, 1.0 / near_ratio)


def angle_below_horizon(v: Tensor, cam: Tensor) -> Tensor:
    """Angle (rad) of the ray through row v below the horizon: atan2 of its downward component
    (:func:`inverse_ground_ratio`) and its forward one along the ground."""
    _, fy, _, cy, _, pitch = _unpack(cam)
    return torch.atan2(inverse_ground_ratio(v, cam), _pitch_factor((v - cy) / fy, pitch))


# ---- the two canonical transforms ----------------------------------------------------------------
def fct(canonical: Tensor, cam: Tensor, focal_canonical: float = 1000.0) -> Tensor:
    """Focal canonical transform C_F -> depth: ``D_F = f_y / f_c * C_F``."""
    fy = _unpack(cam)[1]
    return canonical * (fy / focal_canonical)


def fct_inverse(depth: Tensor, cam: Tensor, focal_canonical: float = 1000.0) -> Tensor:
    """Depth -> C_F = ``f_c / f_y * D``."""
    fy = _unpack(cam)[1]
    return depth * (focal_canonical / fy)


def _pitch_factor(y_norm: Tensor, pitch: Tensor) -> Tensor:
    # cos θ + y' sin θ: the ray's component along the ground's forward axis; positive for any pixel
    # less than 90° - |θ| from the optical axis, i.e. every pixel of a real camera.
    return (torch.cos(pitch) + y_norm * torch.sin(pitch)).clamp_min(_EPS)


def vct(row_ground: Tensor, v: Tensor, cam: Tensor) -> Tensor:
    """Vertical canonical transform: C_Y (row v_G of the ground projection) at pixel row v -> depth.

    The 3D point P on the ray of pixel row v whose vertical drop onto the ground projects to row v_G has
    depth ``z = h (cos θ + Y sin θ) / ((cos θ + y' sin θ)(Y cos θ - sin θ))`` with ``Y = (v_G - c_y)/f_y``,
    ``y' = (v - c_y)/f_y``. For a ground pixel (v_G = v) it is the ground depth; for θ = 0 it is the ground
    depth at row v_G. The column does not matter. v_G must lie below the horizon (use :func:`vct_bounds`).
    """
    _, fy, _, cy, h, pitch = _unpack(cam)
    big_y = (row_ground - cy) / fy
    denom = (big_y * torch.cos(pitch) - torch.sin(pitch)).clamp_min(_EPS)
    return h * _pitch_factor(big_y, pitch) / (_pitch_factor((v - cy) / fy, pitch) * denom)


def vct_inverse(depth: Tensor, v: Tensor, cam: Tensor) -> Tensor:
    """Depth at pixel row v -> C_Y: the row of the ground projection of that pixel's 3D point.

    With b = cos θ + y' sin θ the ground projection G of P = z·(x', y', 1) has
    ``G_y = z b sin θ + h cos θ`` and ``G_z = z b cos θ - h sin θ``; v_G = c_y + f_y G_y / G_z.
    """
    _, fy, _, cy, h, pitch = _unpack(cam)
    zb = depth * _pitch_factor((v - cy) / fy, pitch)
    g_y = zb * torch.sin(pitch) + h * torch.cos(pitch)
    g_z = (zb * torch.cos(pitch) - h * torch.sin(pitch)).clamp_min(_EPS)
    return cy + fy * g_y / g_z


# ---- 3D ------------------------------------------------------------------------------------------
def backproject(depth: Tensor, cam: Tensor) -> Tensor:
    """Depth [B, 1, H, W] -> camera-frame points [B, 3, H, W] (x, y, z in the optical frame)."""
    u, v = pixel_grid(depth.shape[-2], depth.shape[-1], like=depth)
    return backproject_pixels(u, v, depth, cam)


def backproject_pixels(u: Tensor, v: Tensor, depth: Tensor, cam: Tensor) -> Tensor:
    """Pixels (u, v) at ``depth`` -> camera-frame points [B, 3, ...], xyz on dim 1 (inputs [B, 1, H, W]-shaped)."""
    fx, fy, cx, cy, _, _ = _unpack(cam)
    return torch.cat([(u - cx) / fx * depth, (v - cy) / fy * depth, depth], dim=1)


def height_above_ground(points: Tensor, cam: Tensor) -> Tensor:
    """Height above the ground plane of camera-frame points [B, 3, ...]: ``n·p + h``."""
    _, _, _, _, h, pitch = _unpack(cam)
    shape = (-1,) + (1,) * (points.dim() - 2)
    h, pitch = h.reshape(shape), pitch.reshape(shape)
    return -torch.cos(pitch) * points[:, 1] + torch.sin(pitch) * points[:, 2] + h


def height_map(depth: Tensor, cam: Tensor) -> Tensor:
    """Height above the ground plane of every pixel's 3D point, [B, 1, H, W] from depth [B, 1, H, W] (NaN stays
    NaN): the split of GT pixels into ground and obstacles that scoring and the obstacle loss share."""
    return height_above_ground(backproject(depth, cam), cam).unsqueeze(1)


def project_to_ground(points: Tensor, cam: Tensor) -> Tensor:
    """Drop camera-frame points [B, 3, ...] vertically onto the ground plane."""
    _, _, _, _, _, pitch = _unpack(cam)
    shape = (-1,) + (1,) * (points.dim() - 2)
    pitch = pitch.reshape(shape)
    normal = torch.stack([torch.zeros_like(pitch), -torch.cos(pitch), torch.sin(pitch)], dim=1)
    return points - height_above_ground(points, cam).unsqueeze(1) * normal


def ground_embedding(cam: Tensor, height: int, width: int, stride: float) -> Tensor:
    """Per-pixel ground-plane geometry for the decoder, [B, 2, h, w] at ``stride``.

    Channel 0 is h / d_ground (the inverse ground depth in camera heights), channel 1 the horizontal ray
    slope (u - c_x)/f_x. Both are independent of the camera height, so the canonical maps are too, and
    D_Y scales exactly with h for a fixed image.
    """
    fx, _, cx, _, _, _ = _unpack(cam)
    u, v = pixel_grid(height, width, stride, like=cam)
    return torch.cat([inverse_ground_ratio(v, cam), (u - cx) / fx], dim=1)


def project_points(points: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame points [N, 3] -> (u, v, depth) as float64 arrays; depth <= 0 means behind the camera."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    z = pts[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.fx * pts[:, 0] / z + camera.cx
        v = camera.fy * pts[:, 1] / z + camera.cy
    return u, v, z


# ---- rigid transforms and sparse depth (numpy: LiDAR scans, TF, dataset extrinsics) -------------------------
def sparse_depth(points: np.ndarray, camera: Camera, min_depth_m: float = 1e-3) -> np.ndarray:
    """Camera-frame points [N, 3] -> H x W float32 depth image, the nearest return per pixel, NaN elsewhere.

    A point belongs to the pixel whose centre is nearest (pixel centres at integer coordinates).
    """
    u, v, z = project_points(points, camera)
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(u) & np.isfinite(v) & (z > min_depth_m)
    col, row, z = np.rint(u[keep]).astype(np.int64), np.rint(v[keep]).astype(np.int64), z[keep]
    inside = (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    col, row, z = col[inside], row[inside], z[inside]
    depth = np.full((camera.height, camera.width), np.nan, np.float32)
    order = np.argsort(-z, kind="stable")  # far first, so the nearest return is written last and wins
    depth[row[order], col[order]] = z[order]
    return depth

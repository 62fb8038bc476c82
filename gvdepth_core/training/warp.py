"""View synthesis with known ego-motion (Monodepth2's warp, metric): each target pixel, back-projected at its
predicted depth, moved by the target-to-source camera motion and projected into a source frame, says where in
that frame to sample its colour. With the motion in metres (odometry, OXTS, /tf) the photometric error is
minimised at the metric depth itself: no median scaling anywhere.

Pixel centres sit at integer coordinates (as everywhere in :mod:`gvdepth_core.geometry.formulas`); grids are for
``grid_sample(..., align_corners=False)``, where pixel u of a W-wide image is at ``(u + 0.5) / W * 2 - 1``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ..geometry.formulas import _unpack, backproject

#: points closer than this to the source camera's plane (m) project nowhere
MIN_SOURCE_DEPTH_M = 1e-3


def source_pixels(depth: Tensor, target_camera: Tensor, target_to_source: Tensor, source_camera: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Where each target pixel lands in the source frame: ``(u_s, v_s, z_s)``, each [B, 1, H, W].

    ``depth`` [B, 1, H, W] is the target's depth (m), ``target_to_source`` [B, 4, 4] maps target-camera points to
    source-camera points (REP-103 optical frames), the cameras are [B, 6] tensors. ``z_s`` is the point's depth in
    the source camera (<= 0: behind it)."""
    if target_to_source.dim() != 3 or target_to_source.shape[-2:] != (4, 4):
        raise ValueError(f"target_to_source must be [B, 4, 4], got {tuple(target_to_source.shape)}")
    points = backproject(depth, target_camera)  # [B, 3, H, W]
    B, _, H, W = points.shape
    rotation, translation = target_to_source[:, :3, :3].to(points), target_to_source[:, :3, 3].to(points)
    moved = torch.einsum("bij,bjn->bin", rotation, points.reshape(B, 3, -1)) + translation[:, :, None]
    moved = moved.reshape(B, 3, H, W)
    fx, fy, cx, cy, _, _ = _unpack(source_camera)
    z = moved[:, 2:3]
    safe = torch.where(z > MIN_SOURCE_DEPTH_M, z, torch.full_like(z, MIN_SOURCE_DEPTH_M))
    return fx * moved[:, 0:1] / safe + cx, fy * moved[:, 1:2] / safe + cy, z


def sampling_grid(u: Tensor, v: Tensor, width: int, height: int) -> Tensor:
    """Pixel coordinates [B, 1, H, W] of a ``width`` x ``height`` image -> a grid_sample grid [B, H, W, 2]."""
    return torch.cat([(u + 0.5) / width * 2 - 1, (v + 0.5) / height * 2 - 1], dim=1).permute(0, 2, 3, 1)


def synthesize(source_image: Tensor, depth: Tensor, target_camera: Tensor, target_to_source: Tensor,
               source_camera: Tensor) -> tuple[Tensor, Tensor]:
    """The target view as the source frame sees it: ``source_image`` [B, C, Hs, Ws] sampled (bilinear) at every
    target pixel's projection. Returns (warped [B, C, H, W], valid [B, 1, H, W]): valid where the point is in
    front of the source camera and lands inside its image (pixel centres span [-0.5, W - 0.5])."""
    u, v, z = source_pixels(depth, target_camera, target_to_source, source_camera)
    height, width = source_image.shape[-2:]
    grid = sampling_grid(u, v, width, height)
    warped = F.grid_sample(source_image, grid, mode="bilinear", padding_mode="border", align_corners=False)
    valid = (z > MIN_SOURCE_DEPTH_M) & (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)
    return warped, valid & torch.isfinite(depth)


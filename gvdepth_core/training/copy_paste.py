"""Geometry-aware copy-paste: more obstacles to learn from than the few real frames hold.

A labelled object is cut from a real frame (its 2D box, the LiDAR returns on it, the depth of its ground contact)
and pasted into another frame standing on that frame's ground plane at another depth. Everything follows from
the target camera's h and θ and the pinhole model:

- the contact depth d₁ fixes the contact row: the ground row of d₁ (``row_for_ground_ratio(d₁ / h)``);
- the image scale is ``s = (f_y,target / f_y,source) · d₀ / d₁``: the object keeps its metric size;
- each LiDAR return on it moves with it: depth ``d + (d₁ - d₀)``, pixel scaled by s about the contact point;
  a point h_p above the source's ground then stands exactly h_p above the target's (for points at d₀).

The object is placed in front of whatever the target shows there (a paste that would stand behind a nearer
LiDAR return is refused), its pixels lose any sky label, and pixels of the object without a return stay
without GT.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import torch

from ..data.base import ObjectBox, Sample
from ..geometry.formulas import height_map, row_for_ground_ratio


@dataclass
class ObjectCrop:
    """An object cut from a frame: RGB patch, object mask, and its LiDAR returns (patch pixel coordinates, pixel
    centres at integers, and depths), with the contact point (bottom centre of the 2D box, patch coordinates),
    its depth d₀ and the source f_y."""

    image: np.ndarray
    mask: np.ndarray
    points_uv: np.ndarray  # N x 2 (u, v)
    points_depth: np.ndarray  # N
    contact_uv: tuple[float, float]
    contact_depth_m: float
    fy: float
    kind: str


def cut_objects(sample: Sample, min_height_px: int = 25, max_truncated: float = 0.2, max_occluded: int = 1,
                min_points: int = 30) -> list[ObjectCrop]:
    """The sample's labelled objects as crops: visible enough, tall enough, with enough LiDAR returns on them.

    The object mask is the 2D box's pixels whose nearest LiDAR return is on the object (within 3 m of its contact
    depth, and either 0.2 m above the ground or no nearer than its contact), not on the road or the background."""
    if not sample.boxes:
        return []
    heights = height_map(torch.from_numpy(np.nan_to_num(sample.depth, nan=0.0))[None, None].float(),
                         sample.camera.tensor()[None])[0, 0].numpy()
    crops = []
    for obj in sample.boxes:
        crop = _cut(sample, obj, heights, min_height_px, max_truncated, max_occluded, min_points)
        if crop is not None:
            crops.append(crop)
    return crops


def _cut(sample: Sample, obj: ObjectBox, heights: np.ndarray, min_height_px: int, max_truncated: float,
         max_occluded: int, min_points: int) -> ObjectCrop | None:
    H, W = sample.depth.shape
    x0, y0, x1, y1 = obj.box
    left, top = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
    right, bottom = min(int(np.ceil(x1)), W - 1), min(int(np.ceil(y1)), H - 1)
    if obj.truncated > max_truncated or obj.occluded > max_occluded or y1 - y0 < min_height_px or right <= left:
        return None
    depth = sample.depth[top:bottom + 1, left:right + 1]
    height = heights[top:bottom + 1, left:right + 1]
    returned = np.isfinite(depth) & (depth > 0)
    d0 = float(obj.depth_m)
    # the object's returns: within 3 m of its contact depth, and above the ground unless as far as the contact
    # itself (the object's base; the road in front of it is nearer)
    on_object = returned & (np.abs(depth - d0) <= 3.0) & ((height >= 0.2) | (depth >= d0 - 0.5))
    if on_object.sum() < min_points:
        return None
    elsewhere = returned & ~on_object
    # each pixel goes with its nearest return: the object's, or the ground's / background's
    to_object = cv2.distanceTransform((~on_object).astype(np.uint8), cv2.DIST_L2, 3)
    to_elsewhere = cv2.distanceTransform((~elsewhere).astype(np.uint8), cv2.DIST_L2, 3) if elsewhere.any() else np.inf
    mask = to_object <= to_elsewhere
    mask[:max(0, int(round(y0)) - top)] = False  # the box's own extent, not the rounding margin
    v, u = np.nonzero(on_object)
    return ObjectCrop(sample.image[top:bottom + 1, left:right + 1].copy(), mask,
                      np.stack([u, v], 1).astype(np.float64), depth[on_object].astype(np.float64),
                      contact_uv=((x0 + x1) / 2 - left, y1 - top), contact_depth_m=d0, fy=sample.camera.fy,
                      kind=obj.kind)


@dataclass
class Placement:
    """Where a crop lands in a target frame: contact depth d₁, contact pixel (u, v) and the image scale s."""

    depth_m: float
    contact_u: float
    contact_v: float
    scale: float

    def transform(self, crop: ObjectCrop) -> np.ndarray:
        """The 2 x 3 similarity that takes crop pixels to target pixels: scale s about the contact point."""
        cu, cv = crop.contact_uv
        s = self.scale
        return np.array([[s, 0.0, self.contact_u - s * cu], [0.0, s, self.contact_v - s * cv]])


def place(crop: ObjectCrop, target: Sample, depth_m: float, contact_u: float) -> Placement:
    """The contact row and scale of ``crop`` standing ``depth_m`` ahead in ``target``'s camera: the ground row of
    depth_m, and ``s = (f_y,target / f_y,source) · d₀ / d₁``."""
    camera = target.camera
    row = float(row_for_ground_ratio(torch.tensor(depth_m / camera.height_m, dtype=torch.float64),
                                     camera.tensor(torch.float64)[None]).reshape(()))
    return Placement(depth_m, contact_u, row, camera.fy / crop.fy * crop.contact_depth_m / depth_m)


def pasted_points(crop: ObjectCrop, placement: Placement) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target (u, v) and depth of the crop's LiDAR returns: moved with the object, ``d + (d₁ - d₀)``."""
    uv = crop.points_uv @ placement.transform(crop)[:, :2].T + placement.transform(crop)[:, 2]
    return uv[:, 0], uv[:, 1], crop.points_depth + (placement.depth_m - crop.contact_depth_m)


def paste(target: Sample, crop: ObjectCrop, placement: Placement, max_blocked: float = 0.05,
          max_truncated: float = 0.0) -> Sample | None:
    """``target`` with the object pasted (a new Sample), or None where it does not fit: more than
    ``max_truncated`` of its box off the image, under 8 pixels tall in view, or behind nearer returns on more than
    ``max_blocked`` of its pixels. A truncated paste is what a near car looks like: its contact row may lie below
    the image, its depth and scale still follow from h/θ."""
    H, W = target.depth.shape
    matrix = placement.transform(crop)
    ph, pw = crop.mask.shape
    corners = np.array([[-0.5, -0.5], [pw - 0.5, ph - 0.5]]) @ matrix[:, :2].T + matrix[:, 2]
    (u0, v0), (u1, v1) = corners
    seen_w = max(0.0, min(u1, W - 0.5) - max(u0, -0.5))
    seen_h = max(0.0, min(v1, H - 0.5) - max(v0, -0.5))
    if seen_h < 8 or seen_w * seen_h < (1.0 - max_truncated) * (u1 - u0) * (v1 - v0):
        return None
    mask = cv2.warpAffine(crop.mask.astype(np.uint8), matrix, (W, H), flags=cv2.INTER_NEAREST).astype(bool)
    u, v, d = pasted_points(crop, placement)
    nearest_new = float(d.min())
    blocked = mask & np.isfinite(target.depth) & (target.depth < nearest_new)
    if blocked.sum() > max_blocked * max(int(mask.sum()), 1):
        return None
    patch = cv2.warpAffine(crop.image, matrix, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    image = np.where(mask[..., None], patch, target.image)
    depth = np.where(mask, np.float32(np.nan), target.depth)  # the object hides what was behind it
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    inside = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    order = np.argsort(-d[inside])  # nearest written last: the nearest return per pixel wins
    depth[vi[inside][order], ui[inside][order]] = d[inside][order]
    sky = None if target.sky is None else target.sky & ~mask
    return replace(target, image=image, depth=depth.astype(np.float32), sky=sky, lidar=None, lidar_to_camera=None,
                   boxes=None)


@dataclass
class CopyPasteConfig:
    """How often and how far: per training sample with ``probability``, up to ``max_objects`` objects, each at a
    contact depth drawn from ``depth_range_m`` within ``max_scale`` of its own size, with at most
    ``max_truncated`` of its box off the image (0: whole objects only)."""

    probability: float = 0.5
    max_objects: int = 3
    depth_range_m: tuple[float, float] = (4.0, 40.0)
    max_scale: float = 2.0
    max_truncated: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"copy_paste probability must be in [0, 1], got {self.probability}")
        lo, hi = (float(x) for x in self.depth_range_m)
        if not 0 < lo < hi:
            raise ValueError(f"copy_paste depth_range_m must be increasing and positive, got {self.depth_range_m}")
        self.depth_range_m = (lo, hi)
        if self.max_objects < 1 or self.max_scale <= 1.0:
            raise ValueError("copy_paste needs max_objects >= 1 and max_scale > 1")
        if not 0.0 <= self.max_truncated < 1.0:
            raise ValueError(f"copy_paste max_truncated must be in [0, 1), got {self.max_truncated}")


def paste_random(target: Sample, bank: list[ObjectCrop], cfg: CopyPasteConfig, rng: np.random.Generator,
                 tries: int = 6) -> Sample:
    """``target`` with up to ``cfg.max_objects`` crops of ``bank`` pasted on its ground (with ``cfg.probability``)."""
    if not bank or rng.random() >= cfg.probability:
        return target
    wanted = int(rng.integers(1, cfg.max_objects + 1))
    pasted = 0
    for _ in range(wanted * tries):
        if pasted == wanted:
            break
        crop = bank[int(rng.integers(len(bank)))]
        scale_to_depth = target.camera.fy / crop.fy * crop.contact_depth_m  # d₁ = this / scale
        lo = max(cfg.depth_range_m[0], scale_to_depth / cfg.max_scale)
        hi = min(cfg.depth_range_m[1], scale_to_depth * cfg.max_scale)
        if lo >= hi:
            continue
        placement = place(crop, target, float(np.exp(rng.uniform(np.log(lo), np.log(hi)))),
                          float(rng.uniform(0, target.camera.width)))
        result = paste(target, crop, placement, max_truncated=cfg.max_truncated)
        if result is not None:
            target, pasted = result, pasted + 1
    return target

"""Random crop and resize with exact intrinsics: one camera setup looks like many (method.md, Training)."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from .data.base import Sample
from .geometry import Camera


@dataclass
class View:
    """A crop of ``[top:top+crop_h, left:left+crop_w]`` resized to the view's size."""

    image: np.ndarray  # float32 RGB in [0, 1], H x W x 3
    depth: np.ndarray  # float32, NaN where there is no GT
    camera: Camera
    left: int
    top: int
    scale_x: float
    scale_y: float

    def to_view(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Original pixel coordinates -> this view's (the cv2 pixel-edge convention Camera.resize uses)."""
        return (u - self.left + 0.5) * self.scale_x - 0.5, (v - self.top + 0.5) * self.scale_y - 0.5

    def to_original(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (u + 0.5) / self.scale_x - 0.5 + self.left, (v + 0.5) / self.scale_y - 0.5 + self.top


def random_view(sample: Sample, size: tuple[int, int], crop_range: tuple[float, float],
                rng: np.random.Generator) -> View:
    """A random crop (a fraction of the image in ``crop_range``, the output's aspect ratio) resized to ``size``
    (height, width). Depth is resized with nearest neighbours, so sparse GT stays sparse and exact."""
    out_h, out_w = size
    H, W = sample.image.shape[:2]
    fraction = rng.uniform(*crop_range)
    crop_h = max(2, min(H, round(H * fraction)))
    crop_w = max(2, min(W, round(crop_h * out_w / out_h)))
    top, left = int(rng.integers(0, H - crop_h + 1)), int(rng.integers(0, W - crop_w + 1))
    image = sample.image[top:top + crop_h, left:left + crop_w]
    depth = sample.depth[top:top + crop_h, left:left + crop_w]
    camera = sample.camera.crop(left, top, crop_w, crop_h).resize(out_w, out_h)
    rgb = cv2.resize(image, (out_w, out_h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    gt = cv2.resize(depth, (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    return View(rgb, gt, camera, left, top, out_w / crop_w, out_h / crop_h)


def consistency_grid(view_1: View, view_2: View) -> tuple[torch.Tensor, torch.Tensor]:
    """For each pixel of view 2, its position in view 1 as a grid_sample grid [1, H2, W2, 2], and the overlap
    mask [1, 1, H2, W2] (pixels of view 2 that view 1 also sees)."""
    h2, w2 = view_2.image.shape[:2]
    h1, w1 = view_1.image.shape[:2]
    v, u = np.mgrid[0:h2, 0:w2].astype(np.float64)
    u1, v1 = view_1.to_view(*view_2.to_original(u, v))
    x = (u1 + 0.5) / w1 * 2 - 1
    y = (v1 + 0.5) / h1 * 2 - 1
    grid = torch.from_numpy(np.stack([x, y], -1)[None].astype(np.float32))
    inside = torch.from_numpy(((np.abs(x) <= 1) & (np.abs(y) <= 1))[None, None])
    return grid, inside

"""Coloured previews of depth maps, for people to look at."""
from __future__ import annotations

import cv2
import numpy as np


def colorize_depth(depth: np.ndarray, min_depth: float = 1.0, max_depth: float = 80.0) -> np.ndarray:
    """Depth in metres (NaN invalid) -> BGR uint8 image, TURBO colours on inverse depth (near = red).

    Inverse depth spreads the colours over the near range, where most of a driving image's pixels
    are. Invalid pixels are black.
    """
    depth = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    inv = np.zeros_like(depth)
    inv[valid] = 1.0 / np.clip(depth[valid], min_depth, max_depth)
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    scaled = np.clip((inv - lo) / (hi - lo), 0.0, 1.0)
    colour = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    colour[~valid] = 0
    return colour


def side_by_side(*images: np.ndarray) -> np.ndarray:
    """Stack BGR images vertically, resized to the first one's width."""
    width = images[0].shape[1]
    rows = [img if img.shape[1] == width else
            cv2.resize(img, (width, round(img.shape[0] * width / img.shape[1]))) for img in images]
    return np.concatenate(rows, axis=0)

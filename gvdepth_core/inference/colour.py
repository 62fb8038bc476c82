"""The colour image of a depth map the node publishes (``depth/color``), and every preview's colour map."""
from __future__ import annotations

import cv2
import numpy as np


def colorize_depth(depth: np.ndarray, min_depth: float = 1.0, max_depth: float = 80.0) -> np.ndarray:
    """Depth in metres (NaN invalid) -> BGR uint8 image, TURBO colours on inverse depth (near = red).

    Inverse depth spreads the colours over the near range, where most of a driving image's pixels
    are. Invalid pixels are black.
    """
    depth = np.asarray(depth, dtype=np.float32)
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    with np.errstate(invalid="ignore", divide="ignore"):
        # whole-array arithmetic and cv2 masks, no boolean indexing: ~3x faster on a 375 x 1242 frame
        scaled = (np.reciprocal(np.clip(depth, min_depth, max_depth)) - np.float32(lo)) * np.float32(255.0 / (hi - lo))
        valid = depth > 0  # NaN compares false
    colour = cv2.applyColorMap(cv2.convertScaleAbs(np.where(valid, scaled, np.float32(0))), cv2.COLORMAP_TURBO)
    return cv2.bitwise_and(colour, colour, mask=valid.view(np.uint8))

"""What a :class:`~gvdepth_core.inference.predictor.Predictor` runs, and exports for onnxruntime."""
from __future__ import annotations

import math

import numpy as np
import torch

from .network import GVDepthModel

#: Maps resampled back to the input resolution, in this order (the predictor's PREDICTION_MAPS).
PREDICTION_MAPS = ("depth", "depth_focal", "depth_vertical", "sigma_focal", "sigma_vertical")
DEPTH_MAPS = ("depth", "depth_focal", "depth_vertical")


class PredictionGraph(torch.nn.Module):
    """What a Predictor runs: the model's :data:`PREDICTION_MAPS` as one [B, 5, H, W] output, NaN where a
    value is not in (0, upper]: ``max_depth_m`` for depths, the float32 maximum for Σ (non-finite fails
    both comparisons).

    Masking in the graph (onnxruntime or torch) leaves predict() one array and no per-map numpy work. In the
    node every numpy call retakes the GIL, which the publisher thread holds through each ~1 ms DDS write:
    with a thread holding the GIL in 0.7 ms slices, predict() took 37% longer with masking in numpy per
    map, 25% with one stacked array. The canonical maps are not outputs, so onnxruntime skips their
    upsampling.
    """

    def __init__(self, model: GVDepthModel, max_depth_m: float):
        super().__init__()
        self.model = model
        upper = [max_depth_m if name in DEPTH_MAPS else float(np.finfo(np.float32).max) for name in PREDICTION_MAPS]
        self.register_buffer("upper", torch.tensor(upper, dtype=torch.float32).view(1, -1, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor, camera: torch.Tensor) -> torch.Tensor:
        out = self.model(image, camera)
        maps = torch.cat([out[name] for name in PREDICTION_MAPS], dim=1)
        # invalid at the network's resolution stays invalid (NaN) through the bilinear upsampling to the input
        return maps.masked_fill(~((maps > 0) & (maps <= self.upper)), math.nan)

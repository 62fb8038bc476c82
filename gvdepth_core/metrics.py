"""Standard monocular depth metrics (Eigen et al.), metric: no median scaling."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "silog", "a1", "a2", "a3")
MIN_DEPTH_M = 1e-3
MAX_DEPTH_M = 80.0


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """The Garg/Eigen crop used on KITTI: rows 40.8%–99.2%, columns 3.6%–96.4%."""
    mask = np.zeros((height, width), dtype=bool)
    top, bottom = int(0.40810811 * height), int(0.99189189 * height)
    left, right = int(0.03594771 * width), int(0.96405229 * width)
    mask[top:bottom, left:right] = True
    return mask


def valid_mask(gt: np.ndarray, min_depth: float = MIN_DEPTH_M, max_depth: float = MAX_DEPTH_M,
               garg_crop: bool = False) -> np.ndarray:
    """Pixels whose ground truth is finite and inside [min_depth, max_depth]."""
    with np.errstate(invalid="ignore"):
        mask = np.isfinite(gt) & (gt >= min_depth) & (gt <= max_depth)
    if garg_crop:
        mask &= garg_crop_mask(*gt.shape[-2:])
    return mask


@dataclass
class DepthMetrics:
    abs_rel: float
    sq_rel: float
    rmse: float
    rmse_log: float
    silog: float
    a1: float
    a2: float
    a3: float
    count: int

    def as_dict(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in METRIC_NAMES + ("count",)}


def compute_metrics(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None, *,
                    min_depth: float = MIN_DEPTH_M, max_depth: float = MAX_DEPTH_M,
                    garg_crop: bool = False) -> DepthMetrics:
    """Metrics over pixels with valid GT (and ``mask`` if given).

    Predictions are clipped to [min_depth, max_depth] as in the standard protocol; a pixel whose
    prediction is NaN counts at ``max_depth`` rather than being skipped, so a model cannot improve its
    score by declining to answer. SIlog follows the KITTI benchmark: ``100 * sqrt(mean(e²) - mean(e)²)``
    with ``e = log d - log d*``. With no valid pixel every metric is NaN.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    keep = valid_mask(gt, min_depth, max_depth, garg_crop)
    if mask is not None:
        keep &= mask
    n = int(keep.sum())
    if n == 0:
        return DepthMetrics(*([float("nan")] * len(METRIC_NAMES)), count=0)
    g = gt[keep]
    p = np.clip(np.nan_to_num(pred[keep], nan=max_depth), min_depth, max_depth)
    ratio = np.maximum(g / p, p / g)
    err_log = np.log(p) - np.log(g)
    return DepthMetrics(
        abs_rel=float(np.mean(np.abs(p - g) / g)),
        sq_rel=float(np.mean((p - g) ** 2 / g)),
        rmse=float(np.sqrt(np.mean((p - g) ** 2))),
        rmse_log=float(np.sqrt(np.mean(err_log ** 2))),
        silog=float(np.sqrt(max(np.mean(err_log ** 2) - np.mean(err_log) ** 2, 0.0)) * 100.0),
        a1=float(np.mean(ratio < 1.25)),
        a2=float(np.mean(ratio < 1.25 ** 2)),
        a3=float(np.mean(ratio < 1.25 ** 3)),
        count=n,
    )

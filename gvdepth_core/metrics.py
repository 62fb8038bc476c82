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


#: Fractions of pixels removed along a sparsification curve (0 to 0.99, as in Poggi et al.).
SPARSIFICATION_FRACTIONS = np.round(np.arange(0.0, 1.0, 0.01), 2)
SPARSIFICATION_METRICS = ("abs_rel", "rmse")


def _remaining_error(order: np.ndarray, per_pixel: np.ndarray, metric: str, fractions: np.ndarray) -> np.ndarray:
    """The metric over the pixels left after removing each fraction, worst first along ``order`` (most
    uncertain first): the pixels ``order[k:]`` remain."""
    n = len(per_pixel)
    tail = np.cumsum(per_pixel[order][::-1])[::-1]  # tail[k] = sum over order[k:]
    k = np.minimum((fractions * n).astype(np.int64), n - 1)
    mean = tail[k] / (n - k)
    return np.sqrt(mean) if metric == "rmse" else mean


def sparsification(pred: np.ndarray, gt: np.ndarray, uncertainty: np.ndarray, metric: str = "abs_rel",
                   fractions: np.ndarray = SPARSIFICATION_FRACTIONS) -> dict[str, object]:
    """Sparsification curve of ``uncertainty`` for ``metric`` (Poggi et al., CVPR 2020).

    Pixels are removed most uncertain first; ``curve[i]`` is the metric over what remains after removing
    ``fractions[i]``. The oracle removes by the true error instead. AUSE is the area between the curve and the
    oracle (0 = the uncertainty orders pixels as well as the error itself); AURG the area between the
    random-removal line (the metric over all pixels, flat in expectation) and the curve (> 0 = better than
    chance). Areas are trapezoids over ``fractions``, normalised to a unit-wide axis. Pixels with a
    non-finite value in any input are left out.
    """
    if metric not in SPARSIFICATION_METRICS:
        raise ValueError(f"metric must be one of {SPARSIFICATION_METRICS}, got {metric!r}")
    pred, gt, uncertainty = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (pred, gt, uncertainty))
    if not pred.shape == gt.shape == uncertainty.shape:
        raise ValueError(f"pred {pred.shape}, gt {gt.shape} and uncertainty {uncertainty.shape} differ in size")
    ok = np.isfinite(pred) & np.isfinite(gt) & np.isfinite(uncertainty) & (gt > 0)
    pred, gt, uncertainty = pred[ok], gt[ok], uncertainty[ok]
    if len(gt) < 2:
        nan = float("nan")
        return {"metric": metric, "pixels": int(len(gt)), "ause": nan, "aurg": nan,
                "fractions": fractions.tolist(), "curve": [], "oracle": [], "random": nan}
    per_pixel = np.abs(pred - gt) / gt if metric == "abs_rel" else (pred - gt) ** 2
    curve = _remaining_error(np.argsort(-uncertainty, kind="stable"), per_pixel, metric, fractions)
    oracle = _remaining_error(np.argsort(-per_pixel, kind="stable"), per_pixel, metric, fractions)
    random = float(np.sqrt(per_pixel.mean()) if metric == "rmse" else per_pixel.mean())
    width = float(fractions[-1] - fractions[0]) or 1.0
    area = (lambda y: float(np.trapezoid(y, fractions)) / width)
    return {"metric": metric, "pixels": int(len(gt)), "ause": area(curve - oracle), "aurg": random - area(curve),
            "fractions": fractions.tolist(), "curve": curve.tolist(), "oracle": oracle.tolist(), "random": random}


def gate_table(pred: np.ndarray, gt: np.ndarray, relative_uncertainty: np.ndarray,
               thresholds: tuple[float, ...] = (0.05, 0.1, 0.15, 0.2, 0.3, 0.5)) -> list[dict[str, float]]:
    """What gating by relative uncertainty σ/D keeps and removes: per threshold, the share of pixels kept and
    A.Rel over the kept and the removed pixels (against A.Rel over all)."""
    pred, gt, rel = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (pred, gt, relative_uncertainty))
    ok = np.isfinite(pred) & np.isfinite(gt) & np.isfinite(rel) & (gt > 0)
    err = np.abs(pred[ok] - gt[ok]) / gt[ok]
    rel = rel[ok]
    rows = []
    for t in thresholds:
        keep = rel <= t
        rows.append({"max_relative_uncertainty": float(t), "kept": float(keep.mean()) if len(err) else float("nan"),
                     "abs_rel_kept": float(err[keep].mean()) if keep.any() else float("nan"),
                     "abs_rel_removed": float(err[~keep].mean()) if (~keep).any() else float("nan"),
                     "abs_rel_all": float(err.mean()) if len(err) else float("nan")})
    return rows

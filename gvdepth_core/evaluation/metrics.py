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


# ---- pooled pixels in constant memory ---------------------------------------------------------------------
#: fixed-point scale of pooled sums: integer sums are exact and associative, so a fleet's shards pooled in any
#: grouping give the same numbers as one pass over every frame (float sums would differ in the last bits)
FIXED_POINT_SCALE = 2 ** 20
#: per-pixel values are capped here before the fixed-point conversion (far beyond any real depth error)
FIXED_POINT_CAP = 1e7
_HALF = 2 ** 26


def fixed_point_sums(index: np.ndarray, values: np.ndarray, bins: int) -> np.ndarray:
    """Per-bin sums of ``values`` (>= 0) as int64 fixed point, exactly (bincount of two 26-bit halves)."""
    fixed = np.rint(np.minimum(np.asarray(values, np.float64), FIXED_POINT_CAP) * FIXED_POINT_SCALE)
    if not len(fixed) or fixed.max() * len(fixed) < 2 ** 53:  # float64 sums of these integers are exact
        return np.rint(np.bincount(index, fixed, bins)).astype(np.int64)
    high, low = np.divmod(fixed.astype(np.int64), _HALF)
    return (np.rint(np.bincount(index, high, bins)).astype(np.int64) * _HALF
            + np.rint(np.bincount(index, low, bins)).astype(np.int64))


class PixelHistogram:
    """Pixels pooled by a positive key (Σ, or an error itself) into log-spaced bins, ``per_decade`` per decade
    over 10^lo..10^hi (plus an under- and an overflow bin), with a count and exact sums of named per-pixel
    values. Constant size however many pixels; :meth:`add` another histogram to pool it."""

    def __init__(self, lo: int, hi: int, per_decade: int, sums: tuple[str, ...]):
        self.lo, self.hi, self.per_decade = lo, hi, per_decade
        self.bins = (hi - lo) * per_decade + 2
        self.counts = np.zeros(self.bins, np.int64)
        self.sums = {name: np.zeros(self.bins, np.int64) for name in sums}

    def index(self, key: np.ndarray) -> np.ndarray:
        """Bin of each finite key >= 0 (0 and anything below 10^lo: the underflow bin 0)."""
        scaled = np.floor((np.log10(np.maximum(np.asarray(key, np.float64), 1e-300)) - self.lo) * self.per_decade)
        return (np.clip(scaled, -1, self.bins - 2) + 1).astype(np.int64)

    def centres(self) -> np.ndarray:
        """Each bin's geometric centre (the under- and overflow bins: their edge)."""
        exponents = self.lo + (np.arange(self.bins) - 0.5) / self.per_decade
        return 10.0 ** np.clip(exponents, self.lo, self.hi)

    def accumulate(self, key: np.ndarray, **values: np.ndarray) -> None:
        """Pool pixels with finite ``key`` >= 0 and their ``values`` (>= 0, one array per sum)."""
        index = self.index(key)
        self.counts += np.bincount(index, minlength=self.bins).astype(np.int64)
        for name, value in values.items():
            self.sums[name] += fixed_point_sums(index, value, self.bins)

    def add(self, other: "PixelHistogram") -> None:
        self.counts += other.counts
        for name in self.sums:
            self.sums[name] += other.sums[name]

    @property
    def pixels(self) -> int:
        return int(self.counts.sum())

    def total(self, name: str) -> float:
        return float(self.sums[name].sum()) / FIXED_POINT_SCALE

    def remaining_mean(self, name: str, fractions: np.ndarray) -> np.ndarray:
        """Mean of ``name`` over the pixels left after removing each fraction, largest key first (within the
        bin where the cut falls, its pixels share the bin's mean): :func:`sparsification`'s curve, binned."""
        counts = self.counts[::-1].astype(np.float64)
        sums = self.sums[name][::-1].astype(np.float64) / FIXED_POINT_SCALE
        n = counts.sum()
        k = np.minimum(np.floor(fractions * n), n - 1)
        through = np.cumsum(counts)
        before = through - counts
        j = np.searchsorted(through, k, side="left")
        share = np.where(counts[j] > 0, (k - before[j]) / np.maximum(counts[j], 1), 0.0)
        removed = (np.cumsum(sums) - sums)[j] + share * sums[j]
        return (sums.sum() - removed) / (n - k)

    def groups(self, count: int) -> list[np.ndarray]:
        """Bin indices in ``count`` groups of about equal pixel count (by cumulative count), lowest key first."""
        through = np.cumsum(self.counts)
        if not through[-1]:
            return []
        group = np.minimum((through - self.counts / 2) * count // through[-1], count - 1)
        return [np.flatnonzero((group == g) & (self.counts > 0)) for g in range(count)]


def binned_sparsification(by_uncertainty: PixelHistogram, oracle: PixelHistogram, metric: str = "abs_rel",
                          fractions: np.ndarray = SPARSIFICATION_FRACTIONS) -> dict[str, object]:
    """:func:`sparsification` from pooled histograms: ``by_uncertainty`` keyed by Σ with the sums ``abs_rel``
    and ``sq_err``, ``oracle`` keyed by the metric's per-pixel error (``abs_rel`` or ``sq_err``) with its sum.
    Exact up to the order of pixels within one bin (Σ within 1.8% of each other at 128 bins per decade)."""
    if metric not in SPARSIFICATION_METRICS:
        raise ValueError(f"metric must be one of {SPARSIFICATION_METRICS}, got {metric!r}")
    name = "abs_rel" if metric == "abs_rel" else "sq_err"
    n = by_uncertainty.pixels
    if n < 2:
        nan = float("nan")
        return {"metric": metric, "pixels": n, "ause": nan, "aurg": nan, "fractions": fractions.tolist(),
                "curve": [], "oracle": [], "random": nan}
    root = np.sqrt if metric == "rmse" else (lambda v: v)
    curve = root(by_uncertainty.remaining_mean(name, fractions))
    best = root(oracle.remaining_mean(name, fractions))
    random = float(root(by_uncertainty.total(name) / n))
    width = float(fractions[-1] - fractions[0]) or 1.0
    area = (lambda y: float(np.trapezoid(y, fractions)) / width)
    return {"metric": metric, "pixels": n, "ause": area(curve - best), "aurg": random - area(curve),
            "fractions": fractions.tolist(), "curve": curve.tolist(), "oracle": best.tolist(), "random": random}

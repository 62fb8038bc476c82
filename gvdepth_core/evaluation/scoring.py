"""Scoring predictions against ground truth, frame by frame, and the aggregate report.

Replay (bags against LiDAR) and evaluation (datasets) both use :class:`ScoreBoard`, so their JSON, markdown
and plots have one shape: ``metrics`` with ``fused``, ``focal`` and ``vertical`` (the mean over frames of each
frame's metrics), ``depth_bins`` and ``uncertainty`` (every scored pixel pooled, in constant memory),
``frames_total`` and ``frames_scored``.
"""
from __future__ import annotations

import math
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import (FIXED_POINT_SCALE, METRIC_NAMES, PixelHistogram, binned_sparsification, compute_metrics, fixed_point_sums)
from ..inference.predictor import Prediction
from ..inference.scan import ScanTally

CUES = {"fused": "depth", "focal": "depth_focal", "vertical": "depth_vertical"}
DEPTH_BINS_M = (0.0, 10.0, 20.0, 40.0, 80.0)
#: the error-vs-depth plot's bins; the report's DEPTH_BINS_M are sums of them
FINE_DEPTH_BIN_M = 5.0
#: σ/D thresholds of the gate table
GATE_THRESHOLDS = (0.05, 0.1, 0.15, 0.2, 0.3, 0.5)
#: log-spaced histograms (10^lo..10^hi, bins per decade) of Σ in metres and of per-pixel errors
SIGMA_BINS = (-4, 5, 128)
ERROR_BINS = (-9, 6, 128)


class CuePool:
    """One cue's scored pixels pooled in constant memory: per 5 m of GT depth (count, A.Rel and squared-error
    sums), per Σ (for the sparsification curve and the Σ-vs-error plot), per error (the oracle) and per σ/D
    threshold (the gate table). Integer sums: pools added in any grouping are identical."""

    def __init__(self, max_depth_m: float):
        self.depth_edges = np.arange(0.0, max(DEPTH_BINS_M[-1], max_depth_m) + FINE_DEPTH_BIN_M, FINE_DEPTH_BIN_M)
        bins = len(self.depth_edges) - 1
        self.depth = {name: np.zeros(bins, np.int64) for name in ("count", "abs_rel", "sq_err")}
        self.by_sigma = PixelHistogram(*SIGMA_BINS, sums=("abs_rel", "sq_err", "abs_err"))
        self.oracle = {"abs_rel": PixelHistogram(*ERROR_BINS, sums=("abs_rel",)),
                       "rmse": PixelHistogram(*ERROR_BINS, sums=("sq_err",))}
        self.gate = {name: np.zeros(len(GATE_THRESHOLDS), np.int64) for name in ("kept", "abs_rel_kept")}

    def score(self, g: np.ndarray, depth: np.ndarray, sigma: np.ndarray, min_depth_m: float, max_depth_m: float,
              gate: bool) -> None:
        """``g``: GT (float64) of the scored pixels, ``depth`` and ``sigma`` this cue's values there."""
        p = np.clip(np.nan_to_num(depth, nan=max_depth_m), min_depth_m, max_depth_m)  # NaN counts at the far bound
        index = np.minimum((g // FINE_DEPTH_BIN_M).astype(np.int64), len(self.depth["count"]) - 1)
        bins = len(self.depth["count"])
        self.depth["count"] += np.bincount(index, minlength=bins).astype(np.int64)
        self.depth["abs_rel"] += fixed_point_sums(index, np.abs(p - g) / g, bins)
        self.depth["sq_err"] += fixed_point_sums(index, (p - g) ** 2, bins)
        ok = np.isfinite(depth) & np.isfinite(sigma)
        if not ok.any():
            return
        g, d, s = g[ok], depth[ok].astype(np.float64), sigma[ok].astype(np.float32).astype(np.float64)
        abs_rel, sq_err = np.abs(d - g) / g, (d - g) ** 2
        self.by_sigma.accumulate(s, abs_rel=abs_rel, sq_err=sq_err, abs_err=np.abs(d - g))
        self.oracle["abs_rel"].accumulate(abs_rel, abs_rel=abs_rel)
        self.oracle["rmse"].accumulate(sq_err, sq_err=sq_err)
        if gate:
            # a pixel is kept by every threshold from the first one >= its σ/D on
            first = np.searchsorted(np.asarray(GATE_THRESHOLDS), s / d, side="left")
            bins = len(GATE_THRESHOLDS) + 1
            self.gate["kept"] += np.cumsum(np.bincount(first, minlength=bins))[:-1]
            self.gate["abs_rel_kept"] += np.cumsum(fixed_point_sums(first, abs_rel, bins))[:-1]

    def add(self, other: "CuePool") -> None:
        for table, theirs in ((self.depth, other.depth), (self.gate, other.gate)):
            for name in table:
                table[name] += theirs[name]
        self.by_sigma.add(other.by_sigma)
        for metric in self.oracle:
            self.oracle[metric].add(other.oracle[metric])

    def depth_bins(self, edges: tuple[float, ...] = DEPTH_BINS_M) -> list[dict[str, Any]]:
        out = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (self.depth_edges[:-1] >= lo) & (self.depth_edges[1:] <= hi)
            n = int(self.depth["count"][sel].sum())
            mean = (lambda name: float(self.depth[name][sel].sum()) / FIXED_POINT_SCALE / n if n else math.nan)
            rmse = mean("sq_err")
            out.append({"bin_m": [lo, hi], "count": n, "abs_rel": mean("abs_rel"),
                        "rmse": math.sqrt(rmse) if n else math.nan})
        return out

    def uncertainty(self, gate: bool) -> dict[str, Any]:
        curves = {m: binned_sparsification(self.by_sigma, self.oracle[m], m) for m in ("abs_rel", "rmse")}
        n, total = self.by_sigma.pixels, self.by_sigma.total("abs_rel")
        rows = []
        for i, t in enumerate(GATE_THRESHOLDS if gate and n else ()):
            kept, kept_sum = int(self.gate["kept"][i]), float(self.gate["abs_rel_kept"][i]) / FIXED_POINT_SCALE
            rows.append({"max_relative_uncertainty": t, "kept": kept / n,
                         "abs_rel_kept": kept_sum / kept if kept else math.nan,
                         "abs_rel_removed": (total - kept_sum) / (n - kept) if n > kept else math.nan,
                         "abs_rel_all": total / n})
        return {"pixels": n, "ause_abs_rel": curves["abs_rel"]["ause"], "aurg_abs_rel": curves["abs_rel"]["aurg"],
                "ause_rmse": curves["rmse"]["ause"], "aurg_rmse": curves["rmse"]["aurg"], "curves": curves, "gate": rows}


REGIONS = ("ground", "obstacles", "near_obstacles")
#: what the region table scores: the network's cues, the oracle (per pixel the better of the two cues: what a fusion
#: whose σ knew the errors would reach), the analytic ground depth from h/θ, the layout prior
REGION_CUES = (*CUES, "oracle", "analytic", "prior")


def oracle_cue(focal: np.ndarray, vertical: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per pixel the cue nearer the ground truth ``gt`` (a NaN cue never wins over a finite one)."""
    error_f = np.nan_to_num(np.abs(focal - gt), nan=np.inf)
    error_v = np.nan_to_num(np.abs(vertical - gt), nan=np.inf)
    return np.where(error_f <= error_v, focal, vertical)


@dataclass(frozen=True)
class RegionSplit:
    """Which GT pixels are ground and which are obstacles, from each frame's own h and θ: ground within
    ``ground_band_m`` of the plane; obstacles at least ``obstacle_height_m`` above it and nearer than
    ``obstacle_max_depth_m``; near obstacles nearer than ``near_depth_m``."""

    ground_band_m: float = 0.15
    obstacle_height_m: float = 0.3
    obstacle_max_depth_m: float = 40.0
    near_depth_m: float = 20.0

    def __post_init__(self) -> None:
        if not 0 < self.ground_band_m < self.obstacle_height_m:
            raise ValueError(f"need 0 < ground_band_m < obstacle_height_m, got {self.ground_band_m}, {self.obstacle_height_m}")
        if not 0 < self.near_depth_m <= self.obstacle_max_depth_m:
            raise ValueError(f"need 0 < near_depth_m <= obstacle_max_depth_m, got {self.near_depth_m}, {self.obstacle_max_depth_m}")

    def split(self, heights: np.ndarray, gt: np.ndarray) -> dict[str, np.ndarray]:
        """Region masks over pixels with heights above the plane ``heights`` (m) and GT depth ``gt`` (m)."""
        obstacles = (heights >= self.obstacle_height_m) & (gt < self.obstacle_max_depth_m)
        return {"ground": np.abs(heights) <= self.ground_band_m, "obstacles": obstacles,
                "near_obstacles": obstacles & (gt < self.near_depth_m)}


#: how far (px) :func:`hidden_returns` looks for the nearer return that hides one
HIDDEN_WINDOW_PX = 4


def hidden_returns(depth: np.ndarray, window_px: int = HIDDEN_WINDOW_PX, nearer: float = 0.85,
                   rows_above_px: int | None = None) -> np.ndarray:
    """The returns of a projected LiDAR depth map ``depth`` [H, W] (NaN or 0: no return) that the camera cannot
    see: a return at most ``nearer`` times as far lies within ``window_px`` columns either side, at the pixel's row
    or up to ``rows_above_px`` rows above it (default: ``window_px``). The LiDAR sits above and behind the camera, so
    it sees the road over a car's roof where the camera sees the car (raw KITTI projections carry these; its
    annotated depth removes them, Uhrig et al., 3DV 2017). Only rows above count: on a flat road the returns above a
    pixel are farther, so a nearer one there stands in front of it."""
    if depth.ndim != 2:
        raise ValueError(f"hidden_returns: need a depth map [H, W], got shape {depth.shape}")
    rows_above_px = window_px if rows_above_px is None else rows_above_px
    if window_px < 1 or rows_above_px < 0 or not 0 < nearer < 1:
        raise ValueError(f"hidden_returns: need window_px >= 1, rows_above_px >= 0 and 0 < nearer < 1, got "
                         f"{window_px}, {rows_above_px}, {nearer}")
    returned = np.isfinite(depth) & (depth > 0)
    far = np.where(returned, depth, np.inf)
    padded = np.pad(far, ((rows_above_px, 0), (window_px, window_px)), constant_values=np.inf)
    nearest = np.lib.stride_tricks.sliding_window_view(padded, (rows_above_px + 1, 2 * window_px + 1)).min(axis=(-1, -2))
    return returned & (nearest <= nearer * far)


def pixel_heights(index: np.ndarray, gt: np.ndarray, camera) -> np.ndarray:
    """Height above the ground plane (m) of the GT points at flat pixel indices ``index`` of an image of
    ``camera``'s size (``gt``: their depths)."""
    import torch

    from ..geometry.formulas import backproject_pixels, height_above_ground

    v, u = (torch.from_numpy(a.astype(np.float64)).reshape(1, 1, 1, -1) for a in np.divmod(index, camera.width))
    cam = camera.tensor(torch.float64)[None]
    points = backproject_pixels(u, v, torch.from_numpy(np.asarray(gt, np.float64)).reshape(1, 1, 1, -1), cam)
    return height_above_ground(points, cam).numpy().reshape(-1)


class RegionPool:
    """Per region and per :data:`REGION_CUES` entry: pixel count, A.Rel and squared-error sums and the δ1 count,
    pooled over every scored pixel (integer sums, so any grouping of frames gives identical numbers); per region
    how many pixels each σ/D gate of :data:`GATE_THRESHOLDS` keeps (does a gate cost obstacles?); and on how many
    the vertical cue claims the smaller σ (which cue the fusion believes where: the ground's is the vertical
    cue's, by the method's premise)."""

    def __init__(self, split: RegionSplit):
        self.split = split
        self.sums = {(r, c): np.zeros(4, np.int64) for r in REGIONS for c in REGION_CUES}
        self.kept = {r: np.zeros(len(GATE_THRESHOLDS), np.int64) for r in REGIONS}
        self.vertical_preferred = {r: np.zeros(2, np.int64) for r in REGIONS}  # (σ_Y <= σ_F, both σ known)

    def score(self, g: np.ndarray, values: dict[str, np.ndarray], heights: np.ndarray,
              min_depth_m: float, max_depth_m: float, relative: np.ndarray | None = None,
              sigmas: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """``relative``: the fused σ/D of the same pixels, for the gate counts; ``sigmas``: their (σ_F, σ_Y),
        for the share on which the fusion prefers the vertical cue."""
        for region, sel in self.split.split(heights, g).items():
            if not sel.any():
                continue
            gr = g[sel]
            region_values = dict(values)
            if "focal" in values and "vertical" in values:
                region_values["oracle"] = oracle_cue(values["focal"][sel], values["vertical"][sel], gr)
            if sigmas is not None:
                sf, sy = sigmas[0][sel], sigmas[1][sel]
                known = np.isfinite(sf) & np.isfinite(sy)
                self.vertical_preferred[region] += [int((sy[known] <= sf[known]).sum()), int(known.sum())]
            if relative is not None:
                r = np.nan_to_num(relative[sel], nan=np.inf)
                self.kept[region] += [int((r <= t).sum()) for t in GATE_THRESHOLDS]
            for cue, depth in region_values.items():
                p = np.clip(np.nan_to_num(depth if cue == "oracle" else depth[sel], nan=max_depth_m), min_depth_m,
                            max_depth_m)
                index = np.zeros(len(gr), np.int64)
                self.sums[(region, cue)] += np.array([
                    len(gr), fixed_point_sums(index, np.abs(p - gr) / gr, 1)[0],
                    fixed_point_sums(index, (p - gr) ** 2, 1)[0],
                    int((np.maximum(gr / p, p / gr) < 1.25).sum())], np.int64)

    def add(self, other: "RegionPool") -> None:
        for key, value in other.sums.items():
            self.sums[key] += value
        for key, value in other.kept.items():
            self.kept[key] += value
        for key, value in other.vertical_preferred.items():
            self.vertical_preferred[key] += value

    def summary(self) -> dict[str, Any]:
        table: dict[str, Any] = {}
        for region in REGIONS:
            row = {}
            for cue in REGION_CUES:
                n, abs_rel, sq_err, a1 = (int(x) for x in self.sums[(region, cue)])
                if n:
                    row[cue] = {"pixels": n, "abs_rel": abs_rel / FIXED_POINT_SCALE / n,
                                "rmse": math.sqrt(sq_err / FIXED_POINT_SCALE / n), "a1": a1 / n}
            table[region] = row
        kept = {}
        for region in REGIONS:
            n = int(self.sums[(region, "fused")][0])
            if n and self.kept[region].any():
                kept[region] = [{"max_relative_uncertainty": t, "kept": int(k) / n}
                                for t, k in zip(GATE_THRESHOLDS, self.kept[region])]
        preferred = {region: int(self.vertical_preferred[region][0]) / int(self.vertical_preferred[region][1])
                     for region in REGIONS if self.vertical_preferred[region][1]}
        return {"split": asdict(self.split), "pooled": "pixels", **table, "gate_kept": kept,
                "vertical_preferred": preferred}


class ScoreBoard:
    """Per-frame metrics, and every scored pixel pooled per cue in constant memory (:class:`CuePool`) for the
    depth bins, sparsification and gate tables; a few preview frames. Thread-safe. Boards of a fleet's shards
    pool into one with :meth:`add_state`, identical to one board that scored every frame."""

    def __init__(self, min_depth_m: float = 1e-3, max_depth_m: float = 80.0, preview_frames: int = 3,
                 split: RegionSplit | None = None):
        self.min_depth_m, self.max_depth_m, self.preview_frames = min_depth_m, max_depth_m, preview_frames
        self.pools: dict[str, CuePool] = {}
        #: ground / obstacle pixels pooled per cue, for frames scored with their camera
        self.regions = RegionPool(split or RegionSplit())
        self.previews: list[tuple[np.ndarray, ...]] = []  # (RGB, fused depth, GT, σ/D)
        #: the obstacle scan of the published depth against the LiDAR's (replay), pooled by bearing
        self.scans = ScanTally()
        self._lock = threading.Lock()

    def score(self, pred: Prediction, gt: np.ndarray, mask: np.ndarray, rgb: np.ndarray | None = None,
              camera=None, prior=None) -> dict[str, dict]:
        """Metrics per cue over ``mask`` (the same pixels for every cue); cues the model lacks are left out.
        With the frame's ``camera`` (h and θ) the pixels are also pooled by region (:class:`RegionSplit`), with
        the analytic ground depth and the :class:`~gvdepth_core.inference.layout_prior.LayoutPrior` ``prior`` beside the
        cues.

        The masked pixels are gathered once and everything after works on them alone: LiDAR ground truth
        covers a few percent of an image, and full-image float64 passes per cue cost more than the network.
        """
        index = np.flatnonzero(mask)
        g = gt.reshape(-1)[index].astype(np.float64)
        metrics, pools = {}, {}
        for cue, attr in CUES.items():
            full = getattr(pred, attr)
            if not np.isfinite(full).any():
                continue
            depth = full.reshape(-1)[index]
            metrics[cue] = compute_metrics(depth, g, min_depth=self.min_depth_m, max_depth=self.max_depth_m).as_dict()
            sigma = (pred.sigma if cue == "fused" else getattr(pred, f"sigma_{cue}")).reshape(-1)[index]
            pools[cue] = CuePool(self.max_depth_m)
            pools[cue].score(g, depth, sigma, self.min_depth_m, self.max_depth_m, gate=cue == "fused")
        regions = None
        if camera is not None and len(index):
            regions = RegionPool(self.regions.split)
            relative = None
            if np.isfinite(pred.depth).any():
                relative = pred.relative_uncertainty.reshape(-1)[index]
            # NaN where a single-cue model has no σ: the pool counts only pixels with both
            sigmas = (pred.sigma_focal.reshape(-1)[index], pred.sigma_vertical.reshape(-1)[index])
            regions.score(g, self._region_values(pred, index, camera, prior), pixel_heights(index, g, camera),
                          self.min_depth_m, self.max_depth_m, relative, sigmas)
        with self._lock:  # pooled under the lock only: the per-pixel work above runs in parallel
            for cue, pool in pools.items():
                self._pool(cue).add(pool)
            if regions is not None:
                self.regions.add(regions)
            if rgb is not None and len(self.previews) < self.preview_frames:
                self.previews.append((np.ascontiguousarray(rgb), pred.depth, gt, pred.relative_uncertainty))
        return metrics

    @staticmethod
    def _region_values(pred: Prediction, index: np.ndarray, camera, prior) -> dict[str, np.ndarray]:
        import torch

        from ..geometry.formulas import ground_depth

        values = {cue: getattr(pred, attr).reshape(-1)[index] for cue, attr in CUES.items()
                  if np.isfinite(getattr(pred, attr)).any()}
        v = (index // camera.width).astype(np.float64)
        analytic = ground_depth(torch.from_numpy(v), camera.tensor(torch.float64)[None]).numpy().reshape(-1)
        values["analytic"] = np.where(np.isfinite(analytic), analytic, np.nan)
        if prior is not None:
            values["prior"] = prior.depth(v, camera)
        return values

    def region_table(self) -> dict[str, Any]:
        """Ground / obstacles / near obstacles per cue (empty until frames were scored with a camera)."""
        return self.regions.summary()

    def _pool(self, cue: str) -> CuePool:
        if cue not in self.pools:
            self.pools[cue] = CuePool(self.max_depth_m)
        return self.pools[cue]

    def state(self) -> dict[str, Any]:
        """The pools and previews (picklable, a few hundred kB however many frames): what a shard sends back."""
        with self._lock:
            return {"pools": dict(self.pools), "previews": list(self.previews), "regions": self.regions,
                    "scans": self.scans}

    def add_state(self, state: dict[str, Any]) -> None:
        """Pool another board's :meth:`state` (previews: the first ``preview_frames``)."""
        with self._lock:
            for cue, pool in state["pools"].items():
                self._pool(cue).add(pool)
            if "regions" in state:
                self.regions.add(state["regions"])
            if "scans" in state:
                self.scans.merge(state["scans"])
            self.previews += state["previews"][: max(0, self.preview_frames - len(self.previews))]

    @staticmethod
    def mean_metrics(per_frame: list[dict[str, dict]]) -> dict[str, dict[str, float]]:
        out = {}
        for cue in CUES:
            rows = [m[cue] for m in per_frame if cue in m]
            out[cue] = {n: float(np.mean([r[n] for r in rows])) if rows else math.nan for n in METRIC_NAMES}
        return out

    def uncertainty(self) -> dict[str, dict[str, Any]]:
        """Per cue (fused Σ and each cue's own), over all scored pixels pooled: the A.Rel and RMS sparsification
        curves with AUSE/AURG (:func:`~gvdepth_core.evaluation.metrics.binned_sparsification`), and for the fused depth
        the σ/D gate table (what each threshold keeps, and A.Rel kept, removed and over all)."""
        return {cue: pool.uncertainty(gate=cue == "fused") for cue, pool in self._ordered() if pool.by_sigma.pixels}

    def depth_bins(self) -> dict[str, list[dict[str, Any]]]:
        return {cue: pool.depth_bins() for cue, pool in self._ordered()}

    def _ordered(self) -> list[tuple[str, CuePool]]:
        return [(cue, self.pools[cue]) for cue in CUES if cue in self.pools]

    def write_plots(self, out: Path) -> dict[str, Path]:
        from .plots import plot_error_vs_depth, plot_sigma_vs_error, plot_sparsification, preview_strip

        written = {}
        by_depth = {}
        for cue, pool in self._ordered():
            edges, counts = pool.depth_edges, pool.depth["count"]
            enough = counts > 20
            by_depth[cue] = (((edges[:-1] + edges[1:]) / 2)[enough],
                             pool.depth["abs_rel"][enough] / FIXED_POINT_SCALE / counts[enough])
        if by_depth:
            written["error_vs_depth"] = plot_error_vs_depth(by_depth, out / "error_vs_depth.png", self.max_depth_m)
        deciles = {}  # mean Σ and mean |error| per decile of Σ
        for cue, pool in self._ordered():
            hist = pool.by_sigma
            if cue == "fused" or hist.pixels <= 50:
                continue
            groups = [g for g in hist.groups(10) if len(g)]
            centres = hist.centres()  # Σ within 1.8% of its bin's centre
            deciles[cue] = np.array([[(centres[g] * hist.counts[g]).sum() / hist.counts[g].sum(),
                                      hist.sums["abs_err"][g].sum() / hist.counts[g].sum() / FIXED_POINT_SCALE]
                                     for g in groups])
        if deciles:
            written["sigma_vs_error"] = plot_sigma_vs_error(deciles, out / "sigma_vs_error.png")
        if self.previews:
            written["preview"] = preview_strip(self.previews, out / "preview.png")
        uncertainty = self.uncertainty()
        if uncertainty:
            written["sparsification"] = plot_sparsification(uncertainty, out / "sparsification.png")
        return written


def format_report(summary: dict[str, Any], title: str = "GVDepth report") -> str:
    lines = [f"# {title}", "",
             f"Frames: {summary['frames_total']} total, {summary['frames_scored']} scored, "
             f"{summary['frames_total'] - summary['frames_scored']} skipped.", "",
             "| cue | A.Rel | Sq.Rel | RMS | RMSlog | SIlog | δ1 | δ2 | δ3 |", "|---|---|---|---|---|---|---|---|---|"]
    for cue, m in summary["metrics"].items():
        lines.append(f"| {cue} | " + " | ".join(f"{m[n]:.3f}" for n in METRIC_NAMES) + " |")
    for cue, bins in summary.get("depth_bins", {}).items():
        lines += ["", f"Depth bins, {cue}:", "", "| bin (m) | pixels | A.Rel | RMS |", "|---|---|---|---|"]
        lines += [f"| {b['bin_m'][0]:g}-{b['bin_m'][1]:g} | {b['count']} | {b['abs_rel']:.3f} | {b['rmse']:.2f} |" for b in bins]
    if summary.get("uncertainty"):
        lines += ["", "Uncertainty (sparsification over all scored pixels; AURG > 0: better than chance):", "",
                  "| cue | AUSE A.Rel | AURG A.Rel | AUSE RMS | AURG RMS |", "|---|---|---|---|---|"]
        lines += [f"| {cue} | {u['ause_abs_rel']:.4f} | {u['aurg_abs_rel']:.4f} | {u['ause_rmse']:.3f} | {u['aurg_rmse']:.3f} |"
                  for cue, u in summary["uncertainty"].items()]
        gate = summary["uncertainty"].get("fused", {}).get("gate")
        if gate:
            lines += ["", "Gating fused depth by σ/D:", "", "| max σ/D | kept | A.Rel kept | A.Rel removed | A.Rel all |",
                      "|---|---|---|---|---|"]
            lines += [f"| {r['max_relative_uncertainty']:g} | {r['kept']:.1%} | {r['abs_rel_kept']:.3f} | "
                      f"{r['abs_rel_removed']:.3f} | {r['abs_rel_all']:.3f} |" for r in gate]
    regions = summary.get("regions") or {}
    if any(regions.get(r) for r in REGIONS):
        split = regions["split"]
        lines += ["", f"By region (pixels pooled; ground: within {split['ground_band_m']:g} m of the h/θ plane; obstacles: "
                  f"≥ {split['obstacle_height_m']:g} m above it, nearer than {split['obstacle_max_depth_m']:g} m; near: "
                  f"nearer than {split['near_depth_m']:g} m; oracle: per pixel the better cue, what a fusion whose σ knew the errors "
                  f"would reach; analytic: the h/θ ground depth; prior: the layout prior):", "",
                  "| region | pixels | " + " | ".join(f"{c} A.Rel / RMS / δ1" for c in REGION_CUES) + " |",
                  "|---|---|" + "---|" * len(REGION_CUES)]
        for region in REGIONS:
            row = regions.get(region) or {}
            if not row:
                continue
            pixels = next(iter(row.values()))["pixels"]
            cells = [f"{row[c]['abs_rel']:.3f} / {row[c]['rmse']:.2f} / {row[c]['a1']:.3f}" if c in row else "-"
                     for c in REGION_CUES]
            lines.append(f"| {region} | {pixels} | " + " | ".join(cells) + " |")
        kept = regions.get("gate_kept") or {}
        if kept:
            thresholds = [r["max_relative_uncertainty"] for r in next(iter(kept.values()))]
            lines += ["", "What each σ/D gate keeps per region (share of the region's pixels):", "",
                      "| region | " + " | ".join(f"≤ {t:g}" for t in thresholds) + " |", "|---|" + "---|" * len(thresholds)]
            lines += [f"| {region} | " + " | ".join(f"{r['kept']:.1%}" for r in rows) + " |" for region, rows in kept.items()]
        preferred = regions.get("vertical_preferred") or {}
        if preferred:
            lines += ["", "Where the fusion believes the vertical cue more (σ_Y ≤ σ_F; by the method's premise, on the "
                      "ground): " + ", ".join(f"{region} {share:.0%}" for region, share in preferred.items()) + "."]
    scan = summary.get("scan") or {}
    if scan:
        lines += ["", f"Obstacle scan (the published depth's against the LiDAR's, {scan['frames']} frames; bearings with a "
                  "LiDAR obstacle nearer than 20 m; missed: more than 1.5x too far or none; phantom: under half the "
                  "LiDAR's range, or an obstacle where it saw free space):", "",
                  "| near bearings | range A.Rel | missed | phantoms |", "|---|---|---|---|",
                  f"| {scan['near_bearings']} | {scan['abs_rel']:.3f} | {scan['missed_share']:.1%} | "
                  f"{scan['phantom_share']:.1%} |"]
    video = summary.get("video") or {}
    if video:
        def cell(key, digits=4):
            return f"{video[key]:.{digits}f} ({video[key + '_frames']} frames)" if key in video else "-"
        lines += ["", "On video with ego-motion (fused depth; photometric: the minimum reprojection error of the "
                  "neighbouring frames, 0.85 (1 - SSIM) / 2 + 0.15 L1; TAE: each map warped into the next by the "
                  "ego-motion, A.Rel, both ways):", "",
                  "| photometric, whole image | photometric, above the LiDAR's top row | TAE |", "|---|---|---|",
                  f"| {cell('photometric')} | {cell('photometric_above_lidar')} | {cell('tae')} |"]
    if summary.get("single_frame"):
        lines += temporal_comparison(summary)
    if summary.get("video_unavailable"):
        lines += ["", f"Video metrics: not scored, the ego-motion does not reach the camera ({summary['video_unavailable']})."]
    if summary.get("sources"):
        calibrated = any("height_m" in b for b in summary["sources"])
        lines += ["", f"Per source ({len(summary['sources'])}; the tables above pool every frame of all of them):", "",
                  "| source | frames | scored | skipped | fused A.Rel | focal A.Rel | vertical A.Rel |"
                  + (" h (m) | θ (°) |" if calibrated else ""),
                  "|---|---|---|---|---|---|---|" + ("---|---|" if calibrated else "")]
        for b in summary["sources"]:
            skipped = "; ".join(f"{n} × {r}" for r, n in b["skipped_reasons"].items()) or "0"
            row = (f"| {b['source']} | {b['frames_total']} | {b['frames_scored']} | {skipped if not b['error'] else 'failed: ' + b['error']} | "
                   + " | ".join(f"{b['abs_rel'].get(c, math.nan):.3f}" for c in CUES) + " |")
            if calibrated:
                row += f" {b.get('height_m', math.nan):.3f} | {math.degrees(b.get('pitch_rad', math.nan)):.2f} |"
            lines.append(row)
    if summary.get("skipped_reasons"):
        lines += ["", "Skipped frames:", ""] + [f"- {n} × {reason}" for reason, n in summary["skipped_reasons"].items()]
    if summary.get("read_errors"):
        lines += ["", "Read errors:", ""] + [f"- {e}" for e in summary["read_errors"][:20]]
    return "\n".join(lines) + "\n"


def temporal_comparison(summary: dict[str, Any]) -> list[str]:
    """Report lines: the temporal filter's depth (the report's) beside the single frames' on the same pixels."""
    def row(name: str, part: dict[str, Any]) -> str:
        regions, scan, video = part.get("regions") or {}, part.get("scan") or {}, part.get("video") or {}
        cells = [part.get("metrics", {}).get("fused", {}).get("abs_rel")]
        cells += [(regions.get(r) or {}).get("fused", {}).get("abs_rel") for r in REGIONS]
        cells += [scan.get("missed_share"), scan.get("phantom_share"), video.get("tae")]
        text = ["-" if c is None or c != c else (f"{c:.1%}" if i in (4, 5) else f"{c:.3f}") for i, c in enumerate(cells)]
        return f"| {name} | " + " | ".join(text) + " |"

    sources: dict[str, int] = {}
    resets: dict[str, int] = {}
    for f in summary.get("per_frame", []):
        t = f.get("temporal") or {}
        if t:
            sources[t.get("ego_motion", "none")] = sources.get(t.get("ego_motion", "none"), 0) + 1
            if t.get("reset"):
                resets[t["reset"]] = resets.get(t["reset"], 0) + 1
    return ["", "Temporal (the depth above) against single frames, the same pixels (fused A.Rel; scan: missed / "
            "phantom bearings; TAE on video):", "",
            "| depth | all | ground | obstacles | near obstacles | scan missed | scan phantoms | TAE |",
            "|---|---|---|---|---|---|---|---|", row("temporal", summary), row("single frame", summary["single_frame"]),
            "", "Motion per frame: " + (", ".join(f"{k} {v}" for k, v in sources.items()) or "none")
            + "; restarts: " + (", ".join(f"{k} {v}" for k, v in resets.items()) or "none") + "."]


def skipped_reasons(per_frame: list[dict[str, Any]]) -> dict[str, int]:
    """How many ``per_frame`` entries were not scored, by reason (in order of first appearance)."""
    out: dict[str, int] = {}
    for f in per_frame:
        if f["status"] != "scored":
            out[f["reason"]] = out.get(f["reason"], 0) + 1
    return out


def source_table(per_frame: list[dict[str, Any]], sources: list[str], errors: dict[str, str]) -> list[dict[str, Any]]:
    """Per source of a fleet: frames, scored, skipped by reason, and each cue's A.Rel (the mean over its scored
    frames, as the pooled metrics are a mean over all scored frames); ``errors`` names sources that failed."""
    out = []
    for source in sources:
        frames = [f for f in per_frame if f.get("bag") == source]
        scored = [f for f in frames if f["status"] == "scored"]
        out.append({"source": source, "frames_total": len(frames), "frames_scored": len(scored),
                    "skipped_reasons": skipped_reasons(frames), "error": errors.get(source, ""),
                    "abs_rel": {c: float(np.mean([f[c]["abs_rel"] for f in scored if f.get(c)]))
                                for c in CUES if any(f.get(c) for f in scored)}})
    return out

"""Scoring predictions against ground truth, frame by frame, and the aggregate report.

Replay (bags against LiDAR) and evaluation (datasets) both use :class:`ScoreBoard`, so their JSON, markdown
and plots have one shape: ``metrics`` with ``fused``, ``focal`` and ``vertical`` (the mean over frames of each
frame's metrics), ``depth_bins`` (pooled pixels), ``frames_total`` and ``frames_scored``.
"""
from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import METRIC_NAMES, compute_metrics, gate_table, sparsification
from .predictor import Prediction

CUES = {"fused": "depth", "focal": "depth_focal", "vertical": "depth_vertical"}
DEPTH_BINS_M = (0.0, 10.0, 20.0, 40.0, 80.0)


class ScoreBoard:
    """Collects per-frame metrics, depth-binned errors, Σ/error pairs and a few preview frames. Thread-safe."""

    def __init__(self, min_depth_m: float = 1e-3, max_depth_m: float = 80.0, preview_frames: int = 3):
        self.min_depth_m, self.max_depth_m, self.preview_frames = min_depth_m, max_depth_m, preview_frames
        self._bins: dict[str, list[np.ndarray]] = {cue: [] for cue in CUES}
        # (GT, prediction, Σ) per scored pixel and cue (fused Σ for the fused depth): the Σ-vs-error plot,
        # sparsification curves and the σ/D gate all read it
        self._uncertainty: dict[str, list[np.ndarray]] = {cue: [] for cue in CUES}
        self.previews: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._lock = threading.Lock()

    def score(self, pred: Prediction, gt: np.ndarray, mask: np.ndarray, rgb: np.ndarray | None = None) -> dict[str, dict]:
        """Metrics per cue over ``mask`` (the same pixels for every cue); cues the model lacks are left out.

        The masked pixels are gathered once and everything after works on them alone: LiDAR ground truth
        covers a few percent of an image, and full-image float64 passes per cue cost more than the network.
        """
        index = np.flatnonzero(mask)
        g = gt.reshape(-1)[index].astype(np.float64)
        metrics, bins, triples = {}, {}, {}
        for cue, attr in CUES.items():
            full = getattr(pred, attr)
            if not np.isfinite(full).any():
                continue
            depth = full.reshape(-1)[index]
            metrics[cue] = compute_metrics(depth, g, min_depth=self.min_depth_m, max_depth=self.max_depth_m).as_dict()
            p = np.clip(np.nan_to_num(depth, nan=self.max_depth_m), self.min_depth_m, self.max_depth_m)
            bins[cue] = np.stack([g, p], 1)
            sigma = (pred.sigma if cue == "fused" else getattr(pred, f"sigma_{cue}")).reshape(-1)[index]
            ok = np.isfinite(depth) & np.isfinite(sigma)
            if ok.any():
                triples[cue] = np.stack([g[ok], depth[ok], sigma[ok]], 1).astype(np.float32)
        with self._lock:
            for cue, data in triples.items():
                self._uncertainty[cue].append(data)
            for cue, data in bins.items():
                self._bins[cue].append(data)
            if rgb is not None and len(self.previews) < self.preview_frames:
                self.previews.append((np.ascontiguousarray(rgb), pred.depth, gt))
        return metrics

    def state(self) -> dict[str, Any]:
        """The pooled pixels and previews as one array per cue (picklable): what a shard sends back."""
        with self._lock:
            return {"bins": {c: np.concatenate(v) for c, v in self._bins.items() if v},
                    "uncertainty": {c: np.concatenate(v) for c, v in self._uncertainty.items() if v},
                    "previews": list(self.previews)}

    def add_state(self, state: dict[str, Any]) -> None:
        """Pool another board's :meth:`state` after this one's pixels: boards added in frame order pool exactly
        as one board that scored every frame (previews: the first ``preview_frames``)."""
        with self._lock:
            for cue, data in state["bins"].items():
                self._bins[cue].append(data)
            for cue, data in state["uncertainty"].items():
                self._uncertainty[cue].append(data)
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
        curves with AUSE/AURG, and the σ/D gate table (:func:`~gvdepth_core.metrics.gate_table`)."""
        out = {}
        for cue, chunks in self._uncertainty.items():
            if not chunks:
                continue
            g, p, s = np.concatenate(chunks).astype(np.float64).T
            curves = {m: sparsification(p, g, s, m) for m in ("abs_rel", "rmse")}
            out[cue] = {"ause_abs_rel": curves["abs_rel"]["ause"], "aurg_abs_rel": curves["abs_rel"]["aurg"],
                        "ause_rmse": curves["rmse"]["ause"], "aurg_rmse": curves["rmse"]["aurg"],
                        "curves": curves, "gate": gate_table(p, g, s / p) if cue == "fused" else []}
        return out

    def depth_bins(self) -> dict[str, list[dict[str, Any]]]:
        out = {}
        for cue, chunks in self._bins.items():
            if not chunks:
                continue
            data = np.concatenate(chunks)
            out[cue] = []
            for lo, hi in zip(DEPTH_BINS_M[:-1], DEPTH_BINS_M[1:]):
                sel = (data[:, 0] >= lo) & (data[:, 0] < hi)
                g, p = data[sel, 0], data[sel, 1]
                out[cue].append({"bin_m": [lo, hi], "count": int(sel.sum()),
                                 "abs_rel": float(np.mean(np.abs(p - g) / g)) if sel.any() else math.nan,
                                 "rmse": float(np.sqrt(np.mean((p - g) ** 2))) if sel.any() else math.nan})
        return out

    def write_plots(self, out: Path) -> dict[str, Path]:
        from .plots import plot_error_vs_depth, plot_sigma_vs_error, preview_strip

        written = {}
        bins = {cue: np.concatenate(chunks) for cue, chunks in self._bins.items() if chunks}
        if bins:
            written["error_vs_depth"] = plot_error_vs_depth(bins, out / "error_vs_depth.png", self.max_depth_m)
        sigmas = {}  # (Σ, |error|) per cue, for the calibration plot
        for cue in ("focal", "vertical"):
            if self._uncertainty[cue]:
                g, p, s = np.concatenate(self._uncertainty[cue]).astype(np.float64).T
                sigmas[cue] = np.stack([s, np.abs(p - g)], 1)
        if sigmas:
            written["sigma_vs_error"] = plot_sigma_vs_error(sigmas, out / "sigma_vs_error.png")
        if self.previews:
            written["preview"] = preview_strip(self.previews, out / "preview.png")
        uncertainty = self.uncertainty()
        if uncertainty:
            from .plots import plot_sparsification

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


def source_table(per_frame: list[dict[str, Any]], sources: list[str], errors: dict[str, str]) -> list[dict[str, Any]]:
    """Per source of a fleet: frames, scored, skipped by reason, and each cue's A.Rel (the mean over its scored
    frames, as the pooled metrics are a mean over all scored frames); ``errors`` names sources that failed."""
    out = []
    for source in sources:
        frames = [f for f in per_frame if f.get("bag") == source]
        scored = [f for f in frames if f["status"] == "scored"]
        skipped: dict[str, int] = {}
        for f in frames:
            if f["status"] != "scored":
                skipped[f["reason"]] = skipped.get(f["reason"], 0) + 1
        out.append({"source": source, "frames_total": len(frames), "frames_scored": len(scored),
                    "skipped_reasons": skipped, "error": errors.get(source, ""),
                    "abs_rel": {c: float(np.mean([f[c]["abs_rel"] for f in scored if f.get(c)]))
                                for c in CUES if any(f.get(c) for f in scored)}})
    return out


def ground_pixels(depth: np.ndarray, camera, band_m: float = 0.15) -> np.ndarray:
    """GT pixels whose 3D point lies within ``band_m`` of the camera's ground plane (its h and θ): the pixels
    where the vertical cue should equal the analytic ground depth."""
    import torch

    from .geometry import backproject, height_above_ground

    gt = torch.from_numpy(np.nan_to_num(depth, nan=0.0).astype(np.float32))[None, None]
    cam = camera.tensor()[None]
    height = height_above_ground(backproject(gt, cam), cam)[0].numpy()
    return np.isfinite(depth) & (depth > 0) & (np.abs(height) <= band_m)


class GroundCheck:
    """Per frame, on real ground pixels (:func:`ground_pixels`): A.Rel of the vertical cue, of the fused depth, and
    of the analytic ground-plane depth from h and θ alone (no network). Use as ``evaluate(on_frame=...)``."""

    def __init__(self, band_m: float = 0.15, min_pixels: int = 50, max_depth_m: float = 80.0):
        self.band_m, self.min_pixels, self.max_depth_m = band_m, min_pixels, max_depth_m
        self.frames: list[dict[str, float]] = []

    def __call__(self, sample, pred: Prediction, mask: np.ndarray) -> None:
        import torch

        from .geometry import ground_depth

        ground = ground_pixels(sample.depth, sample.camera, self.band_m) & mask
        if ground.sum() < self.min_pixels:
            return
        v = np.nonzero(ground)[0].astype(np.float32)
        analytic = ground_depth(torch.from_numpy(v).reshape(1, 1, 1, -1), sample.camera.tensor()[None]).reshape(-1).numpy()
        below = np.isfinite(analytic)  # a point on the plane is below the horizon, but a band 15 cm wide is not
        ground[ground] = below
        analytic, gt = analytic[below], sample.depth[ground]
        row = {"name": sample.name, "pixels": int(ground.sum()),
               "analytic": float(np.mean(np.abs(analytic - gt) / gt))}
        for cue, attr in (("vertical", "depth_vertical"), ("fused", "depth")):
            p = getattr(pred, attr)[ground]
            # NaN (no answer) counts at the max depth, as compute_metrics counts it
            row[cue] = float(np.mean(np.abs(np.nan_to_num(p, nan=self.max_depth_m) - gt) / gt))
        self.frames.append(row)

    def summary(self) -> dict[str, Any]:
        if not self.frames:
            return {"frames": 0}
        mean = {k: float(np.mean([f[k] for f in self.frames])) for k in ("analytic", "vertical", "fused")}
        return {"frames": len(self.frames), "band_m": self.band_m, **mean,
                "vertical_over_analytic": mean["vertical"] / mean["analytic"],
                "analytic_range": [min(f["analytic"] for f in self.frames), max(f["analytic"] for f in self.frames)],
                "per_frame": self.frames}


class SkyCheck:
    """Share of sky pixels (where the sample knows its sky) published with a depth, i.e. nearer than the
    predictor's max_depth, for the fused depth and each cue. Use as ``evaluate(on_frame=...)``."""

    def __init__(self):
        self.sky = 0
        self.published = dict.fromkeys(CUES, 0)

    def __call__(self, sample, pred: Prediction, mask: np.ndarray) -> None:
        if sample.sky is None or not sample.sky.any():
            return
        self.sky += int(sample.sky.sum())
        for cue, attr in CUES.items():
            self.published[cue] += int(np.isfinite(getattr(pred, attr)[sample.sky]).sum())

    def summary(self) -> dict[str, Any]:
        return {"sky_pixels": self.sky,
                **{f"published_{cue}": (n / self.sky if self.sky else math.nan) for cue, n in self.published.items()}}

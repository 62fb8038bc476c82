"""Plots shared by replay and evaluation: error vs depth, uncertainty vs error, and a preview strip."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .preview import depth_panel


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, *plt.subplots(figsize=(6, 3.5))


def _save(plt, fig, ax, path: Path, **labels: str) -> Path:
    ax.set(**labels)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_error_vs_depth(by_depth: dict[str, tuple[np.ndarray, np.ndarray]], path: str | Path,
                        max_depth: float = 80.0) -> Path:
    """A.Rel per 5 m of GT depth per cue; ``by_depth[cue]`` is (bin centres, A.Rel) for bins with enough pixels."""
    plt, fig, ax = _figure()
    for cue, (centres, values) in by_depth.items():
        ax.plot(centres, values, marker="o", label=cue)
    ax.set_xlim(0, max_depth)
    return _save(plt, fig, ax, Path(path), xlabel="ground-truth depth (m)", ylabel="A.Rel", title="error vs depth")


def plot_sigma_vs_error(deciles: dict[str, np.ndarray], path: str | Path) -> Path:
    """Calibration of the uncertainties: mean |error| against mean predicted Σ per decile of Σ; ``deciles[cue]``
    is [10, 2] of (mean Σ, mean |error|)."""
    plt, fig, ax = _figure()
    for cue, data in deciles.items():
        ax.plot(data[:, 0], data[:, 1], marker="o", label=cue)
    lim = ax.get_xlim()
    ax.plot(lim, lim, "k--", lw=1, label="calibrated")
    return _save(plt, fig, ax, Path(path), xlabel="predicted Σ (m)", ylabel="actual |error| (m)",
                 title="uncertainty vs error")


def plot_sparsification(uncertainty: dict[str, dict], path: str | Path) -> Path:
    """A.Rel sparsification curves per cue (solid) against their oracles (dotted); ``uncertainty`` as
    :meth:`ScoreBoard.uncertainty` gives it."""
    plt, fig, ax = _figure()
    for cue, u in uncertainty.items():
        c = u["curves"]["abs_rel"]
        if not c["curve"]:
            continue
        line, = ax.plot(c["fractions"], c["curve"], label=f"{cue} (AUSE {u['ause_abs_rel']:.3f}, AURG {u['aurg_abs_rel']:.3f})")
        ax.plot(c["fractions"], c["oracle"], ":", color=line.get_color())
    return _save(plt, fig, ax, Path(path), xlabel="fraction of pixels removed (most uncertain first)",
                 ylabel="A.Rel of the rest", title="sparsification (dotted: oracle)")


def preview_strip(rows: list[tuple], path: str | Path, tile_width: int = 640) -> Path:
    """Frames side by side, each a :func:`~gvdepth_core.evaluation.preview.depth_panel` (image, LiDAR points and fused depth in
    one colour range, fused over LiDAR at its points, σ/D); ``rows`` of (RGB, depth, GT) or (RGB, depth, GT, σ/D)."""
    panels = [depth_panel(row[0], row[2], row[1], row[3] if len(row) > 3 else None, width=tile_width) for row in rows]
    height = max(p.shape[0] for p in panels)
    panels = [np.pad(p, ((0, height - p.shape[0]), (0, 4), (0, 0))) for p in panels]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate(panels, 1))
    return path

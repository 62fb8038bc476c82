"""`gvdepth evaluate`: a checkpoint on a dataset, scored per cue with the same report shape as replay."""
from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .data.base import DepthDataset, Sample
from .metrics import valid_mask
from .predictor import Prediction, Predictor
from .scoring import CUES, ScoreBoard, format_report


def evaluate(predictor: Predictor, dataset: DepthDataset, *, garg_crop: bool = False, min_depth_m: float = 1e-3,
             max_depth_m: float = 80.0, progress: Callable[[int], None] | None = None,
             on_frame: Callable[[Sample, Prediction, np.ndarray], None] | None = None) -> tuple[dict[str, Any], ScoreBoard]:
    """Score ``predictor`` on every frame of ``dataset``. ``on_frame(sample, prediction, mask)`` sees each frame
    with its scored-pixel mask, for analyses beyond the standard report (ground pixels, sky)."""
    board = ScoreBoard(min_depth_m, max_depth_m)
    per_frame = []
    for i, sample in enumerate(dataset):
        pred = predictor.predict(sample.image, sample.camera, "rgb8")
        mask = valid_mask(sample.depth, min_depth_m, max_depth_m, garg_crop)
        if on_frame is not None:
            on_frame(sample, pred, mask)
        metrics = board.score(pred, sample.depth, mask, sample.image) if mask.any() else {}
        per_frame.append({"name": sample.name, "status": "scored" if metrics else "skipped",
                          "reason": "" if metrics else "no valid ground truth", "gt_points": int(mask.sum()),
                          **{cue: metrics.get(cue) for cue in CUES}})
        if progress:
            progress(i + 1)
    scored = [f for f in per_frame if f["status"] == "scored"]
    summary = {"frames_total": len(per_frame), "frames_scored": len(scored),
               "metrics": board.mean_metrics([{c: f[c] for c in CUES if f[c]} for f in scored]),
               "depth_bins": board.depth_bins(), "uncertainty": board.uncertainty(), "per_frame": per_frame}
    return summary, board


def write_evaluation(summary: dict[str, Any], board: ScoreBoard, out_dir: str | Path, title: str) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"metrics": out / "metrics.json", "report": out / "report.md"}
    paths["metrics"].write_text(json.dumps(summary, indent=2, default=float))
    paths["report"].write_text(format_report(summary, title))
    paths.update(board.write_plots(out))
    return paths

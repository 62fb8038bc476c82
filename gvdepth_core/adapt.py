"""LiDAR-free adaptation (`gvdepth adapt`): the bundled model fine-tuned on a camera's own video by view synthesis,
with the ego-motion (odometry or /tf) and the camera height as the metric scale. Split by time: it adapts on the
first part of the frames and reports the photometric error and TAE of the rest, before and after, in the card."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .data.base import DepthDataset
from .quantize import DEFAULT_CALIBRATION_FRAMES, calibrate, spread_frames

#: the share of the frames (the first, in time) adapted on; the rest is reported on
ADAPT_SHARE = 0.8


class AdaptError(ValueError):
    """A video that cannot be adapted on: no ego-motion, too few frames; the message says what is missing."""


@dataclass
class AdaptResult:
    checkpoint: Path
    card: Path
    report: dict[str, Any]


def split_frames(count: int, share: float = ADAPT_SHARE) -> tuple[tuple[int, int], tuple[int, int]]:
    """(first, last) of the adaptation frames and of the report frames: the first ``share`` in time, then the rest
    (each at least 2 frames, so that every frame has a neighbour)."""
    if not 0 < share < 1:
        raise AdaptError(f"the adaptation share must be in (0, 1), got {share}")
    if count < 4:
        raise AdaptError(f"adapt needs at least 4 frames (2 to adapt on, 2 to report on), the video has {count}")
    cut = min(max(2, int(round(count * share))), count - 2)
    return (0, cut - 1), (cut, count - 1)


def video_metrics(checkpoint: str | Path, dataset: DepthDataset, threads: int = 2) -> dict[str, Any]:
    """The photometric error and TAE of ``checkpoint``'s fused depth on ``dataset`` (frames with neighbours)."""
    from .evaluate import evaluate
    from .predictor import Predictor

    summary, _ = evaluate(Predictor(checkpoint, threads=threads, warn=lambda _: None), dataset)
    return summary["video"]


def adapt(video: dict[str, Any], count: int, out_dir: str | Path, steps: int = 200, share: float = ADAPT_SHARE,
          progress: bool = True) -> AdaptResult:
    """Adapt on the first ``share`` of the ``count`` frames of the data entry ``video`` (a camera-only source with
    ego-motion, e.g. ``{format: bag, paths: [...], lidar: false}``); write ``out_dir/last.pt``, its card
    (``MODEL_CARD.md``) and ``adapt.json``."""
    from .checkpoint import bundled_checkpoint
    from .training import adapt_config, bundled_recipe, build_dataset, train

    bundled = bundled_checkpoint()
    if bundled is None:
        raise AdaptError("adapt starts from the bundled model, and none is installed")
    (a0, a1), (r0, r1) = split_frames(count, share)
    entry = {**video, "video": [-1, 1]}
    report_set = build_dataset({**entry, "frames": [r0, r1]})
    started = time.monotonic()
    before = video_metrics(bundled, report_set)
    cfg = adapt_config(bundled_recipe(), {**entry, "frames": [a0, a1]}, steps, str(out_dir))
    result = train(cfg, progress=progress)
    after = video_metrics(result.checkpoint, report_set)
    # the node's default backend (INT8) runs the adapted model only with a calibration of its own: its frames'
    frames, described = spread_frames([build_dataset({**video, "frames": [a0, a1]})], DEFAULT_CALIBRATION_FRAMES,
                                      ["adapted frames"])
    calibration = calibrate(result.checkpoint, frames, described=described)
    report = {"int8_calibration": str(calibration), "source": {k: v for k, v in video.items() if k != "weight"}, "frames": count,
              "adapted_frames": [a0, a1], "report_frames": [r0, r1], "steps": result.step, "init": str(bundled),
              "ego_motion": report_set.ego_motion().source, "before": before, "after": after,
              "seconds": time.monotonic() - started, "last_losses": result.last_losses}
    out = Path(out_dir)
    (out / "adapt.json").write_text(json.dumps(report, indent=1, default=float))
    card = out / "MODEL_CARD.md"
    card.write_text(adapt_card(report))
    return AdaptResult(result.checkpoint, card, report)


def adapt_card(report: dict[str, Any]) -> str:
    def row(key: str, name: str) -> str:
        b, a = report["before"].get(key), report["after"].get(key)
        cell = (lambda v: f"{v:.4f}" if v is not None else "-")
        return f"| {name} | {cell(b)} | {cell(a)} |"
    (a0, a1), (r0, r1) = report["adapted_frames"], report["report_frames"]
    return "\n".join([
        "# Adapted model (`gvdepth adapt`)", "",
        f"The bundled model (`{report['init']}`) fine-tuned without LiDAR on frames {a0}-{a1} of "
        f"`{report['source'].get('paths') or report['source']}` by view synthesis (the neighbouring frames warped by "
        f"the ego-motion from {report['ego_motion']}, metric through it and the params file's camera height): "
        f"{report['steps']} steps, {report['seconds'] / 60:.1f} min, beside the bundled recipe's synthetic frames. "
        "It inherits the bundled model's data, licence and σ/D gate (its card).", "",
        f"Measured on frames {r0}-{r1}, later than every frame it adapted on (fused depth; photometric: the minimum "
        "reprojection error of the neighbouring frames, 0.85 (1 - SSIM) / 2 + 0.15 L1; TAE: consecutive depth maps "
        "warped into each other by the ego-motion, A.Rel):", "",
        "| on the report frames | bundled | adapted |", "|---|---|---|",
        row("photometric", "photometric error, whole image"),
        row("photometric_above_lidar", "photometric error, above the LiDAR's top row (where the bag has LiDAR)"),
        row("tae", "TAE"), "",
        f"With a LiDAR in the same recording, score it on the report frames: `gvdepth evaluate --checkpoint last.pt "
        f"--data BAG --frames {r0}:{r1}`.", "",
        f"INT8 calibration (the node's default backend, onnxruntime-int8): `{Path(report['int8_calibration']).name}` "
        f"beside it, measured on {DEFAULT_CALIBRATION_FRAMES} of the adapted frames.", ""])

"""LiDAR-free adaptation (`gvdepth adapt`): the bundled model fine-tuned on a camera's own video by view synthesis,
with the ego-motion (odometry or /tf) and the camera height as the metric scale. Split by time: it adapts on the
first part of the frames and chooses on the rest, which it never trains on: scored as training goes, the best step
that beats the input model there is kept, and where none does the input model is (a tool that adapts a robot's model
must never hand back a worse one and call it better)."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .data.base import DepthDataset
from .inference.quantize import DEFAULT_CALIBRATION_FRAMES, calibrate, spread_frames

#: the share of the frames (the first, in time) adapted on; the rest is reported on
ADAPT_SHARE = 0.8


class AdaptError(ValueError):
    """A video that cannot be adapted on: no ego-motion, too few frames; the message says what is missing."""


@dataclass
class AdaptResult:
    checkpoint: Path | None  # the chosen model; None where the input model was kept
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


#: a candidate replaces the input model only where, on the held-out frames, its photometric error is at least this
#: much lower (relative) ...
MIN_PHOTOMETRIC_GAIN = 0.005
#: ... its TAE at most this much higher (relative) ...
MAX_TAE_RISE = 0.02
#: ... and its fused depth on the input model's confident ground at most this much further (A.Rel) from h/θ's ground
MAX_GROUND_RISE = 0.005
#: with a right camera, also its A.Rel against SGM stereo depth at least this much lower (relative), on top of every
#: other check: on drive 0005 the SGM check alone (with the ground let move 0.02) took a step 12% nearer the
#: held-out frames' SGM depth that was 12% worse on their LiDAR (docs/results/adapt.md). A model fit to SGM labels
#: agrees with SGM on frames it did not see too, errors and all.
MIN_STEREO_GAIN = 0.01


def adapt_steps(frames: int) -> int:
    """Steps for ``frames`` frames to adapt on: six a frame, 60 to 400 (a longer bag, a longer adaptation)."""
    return int(min(400, max(60, 6 * frames)))


class SelectionSet:
    """The held-out frames a candidate is chosen on, without a LiDAR: the photometric error and TAE of its fused
    depth, and how far its fused depth lies from the analytic ground (h and θ) on the pixels the *input* model's
    vertical cue calls ground and its fusion trusts there (σ_Y ≤ σ_F): a fixed set of pixels, so that a model that
    keeps the photometric error but bends the road away from the plane that makes it metric is seen. With
    ``stereo`` (the frames carry a right camera) also the fused depth against SGM stereo depth
    (:class:`~gvdepth_core.training.stereo.StereoCheck`, every textured pixel): a metric check without a LiDAR."""

    def __init__(self, dataset: DepthDataset, stereo: bool = False):
        from .data.base import with_neighbours

        self.dataset = dataset
        self.samples = list(with_neighbours(dataset))
        self.ground: list = []  # per frame: (rows, cols, analytic depth) of the input model's confident ground
        self.stereo_cache: dict | None = {} if stereo else None  # SGM once per frame, for every candidate
        if stereo and not any(s.right is not None for s in self.samples):
            raise AdaptError("stereo: the held-out frames have no right image (is the right camera's topic right?)")

    def score(self, model, threads: int = 2) -> dict[str, Any]:
        """``model`` (a GVDepthModel or checkpoint path) on the frames: photometric, TAE, ground (A.Rel), stereo
        (A.Rel, None without a right camera), frames."""
        import numpy as np

        from .inference.predictor import Predictor
        from .training.stereo import StereoCheck
        from .evaluation.video_metrics import SequenceScorer, video_summary

        predictor = Predictor(model, threads=threads, warn=lambda _: None)
        sequence, per_frame, errors = SequenceScorer(), [], []
        stereo = StereoCheck(cache=self.stereo_cache) if self.stereo_cache is not None else None
        first = not self.ground
        for i, sample in enumerate(self.samples):
            pred = predictor.predict(sample.image, sample.camera, "rgb8")
            if stereo is not None:
                stereo(sample, pred, None)
            if sample.sources:
                per_frame.append({"video": sequence.score(sample, pred.depth)})
            if first:
                self.ground.append(_confident_ground(pred, sample.camera))
            rows, cols, analytic = self.ground[i]
            if len(rows):
                depth = pred.depth[rows, cols]
                errors.append(np.where(np.isfinite(depth), np.abs(depth - analytic) / analytic, 1.0))
        video = video_summary(per_frame)
        ground = float(np.concatenate(errors).mean()) if errors else float("nan")
        return {"photometric": video.get("photometric"), "tae": video.get("tae"), "ground": ground,
                "ground_pixels": int(sum(len(g[0]) for g in self.ground)), "frames": len(self.samples),
                "stereo": stereo.summary()["no_lidar"]["fused"]["abs_rel"] if stereo is not None else None}


def _confident_ground(pred, camera):
    """(rows, cols, analytic depth) of the pixels whose vertical cue is the analytic ground depth (the model calls
    them ground: within 0.5% of it) and whose fusion trusts the vertical cue (σ_Y ≤ σ_F)."""
    import numpy as np

    analytic = camera.ground_depth(np.arange(camera.height))[:, None] * np.ones((1, camera.width))
    with np.errstate(invalid="ignore"):
        ground = (np.abs(pred.depth_vertical - analytic) <= 0.005 * analytic) & (pred.sigma_vertical <= pred.sigma_focal)
    rows, cols = np.nonzero(ground & np.isfinite(analytic))
    return rows, cols, analytic[rows, cols]


def beats(candidate: dict[str, Any], reference: dict[str, Any]) -> tuple[bool, str]:
    """Whether ``candidate``'s held-out scores beat ``reference``'s (the input model's), and why or why not."""
    import math

    def finite(x):
        return x is not None and math.isfinite(x)

    if not (finite(candidate.get("photometric")) and finite(reference.get("photometric"))):
        return False, "no photometric error on the held-out frames"
    gain = 1.0 - candidate["photometric"] / reference["photometric"]
    if gain < MIN_PHOTOMETRIC_GAIN:
        return False, f"photometric {candidate['photometric']:.4f} vs {reference['photometric']:.4f} ({gain:+.1%}: " \
                      f"under {MIN_PHOTOMETRIC_GAIN:.1%} better)"
    stereo = finite(candidate.get("stereo")) and finite(reference.get("stereo"))  # a right camera
    if stereo:
        stereo_gain = 1.0 - candidate["stereo"] / reference["stereo"]
        if stereo_gain < MIN_STEREO_GAIN:
            return False, f"stereo A.Rel {candidate['stereo']:.4f} vs {reference['stereo']:.4f} ({stereo_gain:+.1%}: " \
                          f"under {MIN_STEREO_GAIN:.0%} better)"
    if finite(reference.get("tae")) and finite(candidate.get("tae")) and \
            candidate["tae"] > reference["tae"] * (1 + MAX_TAE_RISE):
        return False, f"TAE {candidate['tae']:.4f} vs {reference['tae']:.4f} (more than {MAX_TAE_RISE:.0%} worse)"
    if finite(reference.get("ground")) and finite(candidate.get("ground")) and \
            candidate["ground"] > reference["ground"] + MAX_GROUND_RISE:
        return False, f"ground {candidate['ground']:.4f} vs {reference['ground']:.4f} (further from h/θ's ground)"
    if stereo:
        return True, f"photometric {gain:+.1%} and stereo A.Rel {stereo_gain:+.1%} better, TAE and ground kept"
    return True, f"photometric {gain:+.1%} better, TAE and ground kept"


def selection_key(scores: dict[str, Any]) -> float:
    """What the best of the candidates that beat the input is chosen by: A.Rel against stereo where there is a
    right camera, else the photometric error."""
    return scores["stereo"] if scores.get("stereo") is not None else scores["photometric"]


def adapt(video: dict[str, Any], count: int, out_dir: str | Path, steps: int | None = None,
          share: float = ADAPT_SHARE, progress: bool = True, evaluate_every: int | None = None, patience: int = 3,
          lidar: dict[str, Any] | None = None, stereo: bool = False) -> AdaptResult:
    """Adapt on the first ``share`` of the ``count`` frames of the data entry ``video`` (a camera-only source with
    ego-motion, e.g. ``{format: bag, paths: [...], lidar: false}``), choosing on the rest: every ``evaluate_every``
    steps the model is scored on the held-out frames (:class:`SelectionSet`), the best that :func:`beats` the input
    model is kept, and the run stops after ``patience`` evaluations without a better one. ``steps`` defaults to
    :func:`adapt_steps` of the frames adapted on. Writes ``out_dir/model.pt`` (the chosen model, with its INT8
    calibration) only where one beat the input; ``adapt.json`` and ``MODEL_CARD.md`` either way (``kept_input``).
    ``lidar``: the same frames with their LiDAR (a data entry), scored before and after on both parts. ``stereo``:
    ``video`` names a right camera (a rectified stereo partner): it adapts with the right image as a view and SGM
    depth as labels (:class:`~gvdepth_core.training.data.StereoSignals`) and chooses by the held-out frames' A.Rel
    against SGM depth."""
    from .inference.checkpoint import bundled_checkpoint, save_checkpoint
    from .training import adapt_config, bundled_recipe, build_dataset, train

    bundled = bundled_checkpoint()
    if bundled is None:
        raise AdaptError("adapt starts from the bundled model, and none is installed")
    (a0, a1), (r0, r1) = split_frames(count, share)
    steps = steps or adapt_steps(a1 - a0 + 1)
    evaluate_every = evaluate_every or max(5, steps // 8)
    entry = {**video, "video": [-1, 1]}
    selection = SelectionSet(build_dataset({**entry, "frames": [r0, r1]}), stereo=stereo)
    started = time.monotonic()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    before = selection.score(bundled)
    history: list[dict[str, Any]] = []
    best: dict[str, Any] = {}

    def choose(step: int, model) -> bool:
        scores = selection.score(model)
        better, why = beats(scores, before)
        if better and (not best or selection_key(scores) < selection_key(best)):
            save_checkpoint(out / "best.pt", model, extra={"step": step, "adapted_from": str(bundled)})
            best.update(scores, step=step)
        history.append({"step": step, **scores, "beats_input": better, "why": why})
        since_best = sum(1 for h in history if h["step"] > best.get("step", 0))
        return since_best < patience

    signals = {"stereo": {"views": True, "labels": True}} if stereo else {}
    cfg = adapt_config(bundled_recipe(), {**entry, **signals, "frames": [a0, a1]}, steps, str(out))
    result = train(cfg, progress=progress, on_evaluation=choose, evaluate_every=evaluate_every)
    chosen = None
    if best:
        chosen = out / "model.pt"
        (out / "best.pt").replace(chosen)
        # the node's default backend (INT8) runs the adapted model only with a calibration of its own: its frames'
        frames, described = spread_frames([build_dataset({**video, "frames": [a0, a1]})], DEFAULT_CALIBRATION_FRAMES,
                                          ["adapted frames"])
        calibration = calibrate(chosen, frames, described=described)
    report = {"source": {k: v for k, v in video.items() if k != "weight"}, "frames": count,
              "adapted_frames": [a0, a1], "report_frames": [r0, r1], "steps": result.step, "steps_planned": steps,
              "evaluate_every": evaluate_every, "init": str(bundled), "ego_motion": selection.dataset.ego_motion().source,
              "before": before, "after": {k: best[k] for k in before} if best else before,
              "kept_input": not best, "chosen_step": best.get("step"), "history": history, "stereo": stereo,
              "model": str(chosen) if chosen else None,
              "int8_calibration": str(calibration) if chosen else None,
              "seconds": time.monotonic() - started, "last_losses": result.last_losses}
    if lidar is not None:
        report["lidar"] = lidar_scores(lidar, (a0, a1), (r0, r1), bundled, chosen)
    (out / "adapt.json").write_text(json.dumps(report, indent=1, default=float))
    card = out / "MODEL_CARD.md"
    card.write_text(adapt_card(report))
    return AdaptResult(chosen, card, report)


def lidar_scores(lidar: dict[str, Any], adapted: tuple[int, int], held_out: tuple[int, int], bundled, chosen):
    """Fused A.Rel (all pixels, near obstacles) of the input and the chosen model on the LiDAR of both parts."""
    from .evaluation.evaluate import evaluate
    from .inference.predictor import Predictor
    from .training import build_dataset

    out: dict[str, Any] = {}
    for part, (first, last) in (("adapted", adapted), ("held_out", held_out)):
        dataset = build_dataset({**lidar, "frames": [first, last]})
        for name, model in (("before", bundled), ("after", chosen or bundled)):
            summary, _ = evaluate(Predictor(model, threads=2, warn=lambda _: None), dataset)
            near = (summary["regions"].get("near_obstacles") or {}).get("fused", {}) if summary.get("regions") else {}
            out.setdefault(part, {})[name] = {"abs_rel": summary["metrics"]["fused"]["abs_rel"],
                                               "near_obstacles": near.get("abs_rel"), "frames": summary["frames_scored"]}
    return out


def adapt_card(report: dict[str, Any]) -> str:
    def cell(v):
        return f"{v:.4f}" if isinstance(v, (int, float)) and v == v else "-"

    def row(key: str, name: str) -> str:
        return f"| {name} | {cell(report['before'].get(key))} | {cell(report['after'].get(key))} |"
    (a0, a1), (r0, r1) = report["adapted_frames"], report["report_frames"]
    kept = report["kept_input"]
    lines = [
        "# Adapted model (`gvdepth adapt`)" if not kept else "# `gvdepth adapt`: the input model kept", "",
        f"The bundled model (`{report['init']}`) fine-tuned without LiDAR on frames {a0}-{a1} of "
        f"`{report['source'].get('paths') or report['source']}` by view synthesis (the neighbouring frames warped by "
        f"the ego-motion from {report['ego_motion']}, metric through it and the params file's camera height), "
        f"{report['steps']} of {report['steps_planned']} steps, {report['seconds'] / 60:.1f} min, beside the bundled "
        "recipe's synthetic frames, scored every "
        f"{report['evaluate_every']} steps on frames {r0}-{r1}, later than every frame it adapted on. "
        + ("**No step beat the input model there: it is kept, and no model.pt was written.**" if kept else
           f"Step {report['chosen_step']} beat the input model there and is `model.pt`. It inherits the bundled "
           "model's data, licence and σ/D gate (its card)."), "",
        f"A step replaces the input only where, on frames {r0}-{r1}, its photometric error is {MIN_PHOTOMETRIC_GAIN:.1%} "
        f"lower or more, its TAE at most {MAX_TAE_RISE:.0%} higher, and its fused depth on the input model's confident "
        f"ground (the pixels its vertical cue calls ground and its fusion trusts there) at most {MAX_GROUND_RISE} "
        "A.Rel further from the h/θ ground: the photometric error alone can fall while the depth gets noisier.", "",
        "| on the held-out frames | input | " + ("input (kept)" if kept else "chosen") + " |", "|---|---|---|",
        row("photometric", "photometric error (0.85 (1 - SSIM) / 2 + 0.15 L1, the minimum over the neighbours)"),
        row("tae", "TAE (consecutive depth maps warped by the ego-motion, A.Rel)"),
        row("ground", "fused depth against h/θ on confident ground (A.Rel)")]
    if report.get("stereo"):
        lines += [row("stereo", "fused depth against SGM stereo depth of the right camera (A.Rel)"), "",
                  f"With the right camera a step must also bring its A.Rel against SGM stereo depth "
                  f"{MIN_STEREO_GAIN:.0%} lower or more, beside every check above (SGM alone is no proof: a model fit "
                  "to SGM labels agrees with SGM on frames it did not see too, errors and all); it adapted with the right image as a view and SGM depth "
                  "as labels."]
    lines += ["", "| step | photometric | TAE | ground | stereo | beats the input |", "|---|---|---|---|---|---|"]
    lines += [f"| {h['step']} | {cell(h['photometric'])} | {cell(h['tae'])} | {cell(h['ground'])} | "
              f"{cell(h.get('stereo'))} | {'yes' if h['beats_input'] else 'no: ' + h['why']} |" for h in report["history"]]
    if report.get("lidar"):
        lines += ["", "With the recording's LiDAR (fused A.Rel, all / near obstacles):", "",
                  "| frames | input | " + ("input (kept)" if kept else "chosen") + " |", "|---|---|---|"]
        for part, name in (("adapted", f"{a0}-{a1} (adapted on)"), ("held_out", f"{r0}-{r1} (held out)")):
            b, a = report["lidar"][part]["before"], report["lidar"][part]["after"]
            lines.append(f"| {name} | {cell(b['abs_rel'])} / {cell(b['near_obstacles'])} | "
                         f"{cell(a['abs_rel'])} / {cell(a['near_obstacles'])} |")
    if not kept:
        lines += ["", f"INT8 calibration (the node's default backend, onnxruntime-int8): "
                      f"`{Path(report['int8_calibration']).name}` beside it, measured on {DEFAULT_CALIBRATION_FRAMES} "
                      "of the adapted frames."]
    return "\n".join(lines) + "\n"

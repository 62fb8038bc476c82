#!/usr/bin/env python3
"""Accuracy on real frames no model here was trained on, at every inference height; writes
docs/results/real_accuracy.{md,json}.

    python bench/real_accuracy.py                                   # the bundled model against the old demo model
    python bench/real_accuracy.py --checkpoint out/train/last.pt --baseline none --quick

Per validation set and inference height: fused / focal / vertical A.Rel, RMS, δ1 and AUSE/AURG (A.Rel
sparsification, pooled pixels); per region (ground: GT within 0.15 m of the frame's h/θ plane; obstacles: 0.3 m
or more above it and nearer than 40 m; near obstacles: nearer than 20 m) each cue beside the analytic ground
depth and the layout prior of the model's own real training frames; the real sky (blue, no LiDAR return, top
30%) published nearer than max_depth; on the synthetic presets the share of sky pixels published; the
training-set fit (the same metrics on the model's own training frames); the σ/D gate table; the speed of the
default setting against the baseline's; and the issue's targets, met or by how much not.

Validation sets (none of their frames is in either model's training data), then the training-fit sets (frames
both models trained on, marked train:):
- kitti_raw_later: frames 60-76 of the shared 77-frame drive (training used frames 0-54: 0.5 s gap, later in time)
- kitti_city_later: frames 90-109 of the city drive 0005 (a model trained on it used frames 0-89; v2 never saw it)
- kitti_depth_gt: 3 frames of other KITTI drives, semi-dense annotated depth
- ddad_scene_01: 3 frames of a DDAD-format scene (another camera, zero-shot), with its own h / θ
- synthetic:<preset>: frames of the five synthetic setups rendered with a seed no training config uses
- train:kitti_raw_0-54, train:kitti_object, train:kitti_city_0-89: the training frames (the fit, not accuracy)

On sets with ego-motion (the city drive's OXTS) also the photometric error of view synthesis (whole image and
above the LiDAR's top row) and the TAE; on sets with a right camera (the city drive) each cue against SGM stereo
depth where the LiDAR is empty (above its top row, and every pixel without a return); on every real set the obstacle scan of the published (gated) depth against
the LiDAR's (range A.Rel, missed and phantom bearings).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from provenance import REPO, head_commit

from gvdepth_core.inference.checkpoint import BUNDLED_CHECKPOINT, load_checkpoint, read_checkpoint
from gvdepth_core.data.base import DepthDataset, FrameRange
from gvdepth_core.evaluation.evaluate import evaluate
from gvdepth_core.inference.layout_prior import LayoutPrior
from gvdepth_core.training.data import fit_layout_prior
from gvdepth_core.inference.predictor import Predictor
from gvdepth_core.training.sky import RealSkyCheck, SkyCheck
from gvdepth_core.training.stereo import StereoCheck

SHARED = REPO.parent / "shared" / "data"
DRIVE = SHARED / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_sfnd_sync"
CITY = SHARED / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0005_sync"
#: the model this one replaces (`make baseline-model` restores it from git history; else no baseline)
BASELINE_MODEL = REPO / "out" / "baseline" / "gvdepth_lite0_kitti_v1.pt"
HEIGHTS = ("128", "192", "256", "native")


@dataclass
class ValidationSet:
    name: str
    describe: str
    real: bool
    build: Callable[[], DepthDataset]
    path: Path | None = None
    #: frames the models trained on: scored for the training fit, never counted as accuracy
    training: bool = False
    #: the frames have a rectified right camera: scored against SGM depth where the LiDAR is empty
    stereo: bool = False


def validation_sets(synthetic_frames: int) -> list[ValidationSet]:
    from gvdepth_core.data.ddad import DDADScene
    from gvdepth_core.data.folder import KittiDepth
    from gvdepth_core.data.kitti import KittiObject, KittiRaw
    from gvdepth_core.data.kitti360 import Kitti360
    from gvdepth_core.data.synthetic import PRESETS, SyntheticWorld

    sets = [
        ValidationSet("kitti_raw_later", "KITTI raw drive, frames 60-76 (later than every training frame)", True,
                      lambda: FrameRange(KittiRaw(DRIVE), 60, 76), DRIVE),
        ValidationSet("kitti_city_later", "KITTI raw city drive 0005, frames 90-109 (later than every training frame)",
                      True, lambda: FrameRange(KittiRaw(CITY, right=True), 90, 109), CITY, stereo=True),
        ValidationSet("kitti_depth_gt", "KITTI depth GT, 3 frames of other drives", True,
                      lambda: KittiDepth(SHARED / "kitti_depth_gt"), SHARED / "kitti_depth_gt"),
        ValidationSet("ddad_scene_01", "DDAD-format scene_01, 3 frames, h 1.459 m / θ -0.519° (zero-shot)", True,
                      lambda: DDADScene(SHARED / "ddad_format" / "test_scene" / "scene_01"),
                      SHARED / "ddad_format" / "test_scene" / "scene_01"),
        ValidationSet("kitti360_14-19", "KITTI-360 drive 0000, its last 6 frames (another car and camera: 1408×376, "
                      "~1.56 m, ~6° down; h/θ per frame from its LiDAR)", True,
                      lambda: FrameRange(Kitti360(SHARED / "kitti360"), 14, 19), SHARED / "kitti360"),
    ]
    for preset in PRESETS:
        sets.append(ValidationSet(f"synthetic:{preset}", f"synthetic {preset}-like, {synthetic_frames} frames (seed 4242)",
                                  False, lambda p=preset: SyntheticWorld(p, synthetic_frames, width=640, seed=4242)))
    sets += [ValidationSet("train:kitti_raw_0-54", "training frames: the KITTI raw drive, frames 0-54", True,
                           lambda: FrameRange(KittiRaw(DRIVE), 0, 54), DRIVE, training=True),
             ValidationSet("train:kitti_object", "training frames: the 12 kitti_object frames", True,
                           lambda: KittiObject(SHARED / "kitti_object"), SHARED / "kitti_object", training=True),
             ValidationSet("train:kitti_city_0-89", "training frames of a model trained on the city drive: frames "
                           "0-89 (v2 never saw them)", True, lambda: FrameRange(KittiRaw(CITY, right=True), 0, 89), CITY,
                           training=True, stereo=True),
             ValidationSet("train:kitti360_0-13", "training frames of a model trained on KITTI-360: its first 14 "
                           "frames", True, lambda: FrameRange(Kitti360(SHARED / "kitti360"), 0, 13), SHARED / "kitti360",
                           training=True)]
    return [s for s in sets if s.path is None or s.path.exists()]


def cue_row(summary: dict[str, Any]) -> dict[str, Any]:
    row = {}
    for cue in ("fused", "focal", "vertical"):
        m = summary["metrics"][cue]
        u = summary.get("uncertainty", {}).get(cue, {})
        row[cue] = {"abs_rel": m["abs_rel"], "rmse": m["rmse"], "a1": m["a1"],
                    "ause": u.get("ause_abs_rel", math.nan), "aurg": u.get("aurg_abs_rel", math.nan)}
    return row


_PRIORS: dict[Path, LayoutPrior] = {}
#: per set, the SGM depth of its frames (the same for every model and height)
_STEREO: dict[str, dict] = {}


def layout_prior(checkpoint: Path) -> LayoutPrior:
    """The checkpoint's layout prior, or (for a checkpoint older than the field) one fitted on the real frames its
    training config names."""
    if checkpoint not in _PRIORS:
        model = load_checkpoint(checkpoint)
        _PRIORS[checkpoint] = model.layout_prior or fit_layout_prior(
            read_checkpoint(checkpoint)["extra"]["train_config"])
    return _PRIORS[checkpoint]


def score(checkpoint: Path, vset: ValidationSet, height: str, threads: int, dataset: DepthDataset,
          backend: str = "torch", also: Callable | None = None) -> dict[str, Any]:
    """One model on one set at one height; ``also(sample, prediction, mask)`` sees every frame too."""
    predictor = Predictor(checkpoint, backend=backend, threads=threads, inference_height=height,
                          warn=lambda message: None)
    predictor.layout_prior = layout_prior(checkpoint)
    sky = RealSkyCheck() if vset.real else SkyCheck()
    scans = ScanCheck(predictor.recommended_gate)
    stereo = StereoCheck(cache=_STEREO.setdefault(vset.name, {})) if vset.stereo else None

    def on_frame(sample, pred, mask):
        sky(sample, pred, mask)
        if vset.real:
            scans(sample, pred, mask)
        if stereo is not None:
            stereo(sample, pred, mask)
        if also is not None:
            also(sample, pred, mask)
    start = time.perf_counter()
    summary, _ = evaluate(predictor, dataset, on_frame=on_frame)
    fused = summary["uncertainty"].get("fused", {})
    regions = summary["regions"]
    return {"set": vset.name, "height": height, "frames": summary["frames_scored"], "real": vset.real,
            "training": vset.training,
            **cue_row(summary), "regions": regions,
            "sky": {k: v for k, v in sky.summary().items() if k != "per_frame"}, "gate": fused.get("gate", []),
            "video": summary.get("video", {}), "scan": scans.tally.summary(),
            "stereo": stereo.summary() if stereo is not None else None,
            "out_of_band": predictor.out_of_band, "seconds": time.perf_counter() - start}


class ScanCheck:
    """The obstacle scan the node publishes by default (the model's σ/D gate) against the scan of the LiDAR's
    returns, per frame, pooled by bearing."""

    def __init__(self, gate: float | None):
        from gvdepth_core.inference.scan import ScanTally

        self.gate, self.tally = gate, ScanTally()

    def __call__(self, sample, pred, mask) -> None:
        from gvdepth_core.inference.scan import obstacle_scan, score_scan

        published = pred.network_gated_depth(self.gate or 0.0)  # what the node reads
        reference = np.where(mask, sample.depth, np.nan)
        self.tally.add(score_scan(obstacle_scan(published, pred.network_camera), obstacle_scan(reference, sample.camera)))


def region(row: dict[str, Any], name: str, cue: str, metric: str = "abs_rel") -> float:
    """A region table's value (NaN where the region has no pixel)."""
    return row["regions"].get(name, {}).get(cue, {}).get(metric, math.nan)


def speed(checkpoint: Path, baseline: Path | None, repeats: int = 15) -> dict[str, Any]:
    """Median predict() time (onnxruntime, 1 thread, a 375x1242 frame): the model and the baseline, each at its own
    default height, alternating."""
    from gvdepth_core.geometry.formulas import Camera

    camera = Camera(721.5, 721.5, 609.6, 172.9, 1242, 375, 1.65, 0.0)
    image = np.random.default_rng(0).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    new = Predictor(checkpoint, backend="onnxruntime", threads=1, warn=lambda m: None)
    ref = Predictor(baseline or checkpoint, backend="onnxruntime", threads=1, warn=lambda m: None)
    times: dict[str, list[float]] = {"default": [], "baseline": []}
    for _ in range(3):
        new.predict(image, camera), ref.predict(image, camera)
    for _ in range(repeats):
        for key, predictor in (("default", new), ("baseline", ref)):
            start = time.perf_counter()
            predictor.predict(image, camera)
            times[key].append((time.perf_counter() - start) * 1000)
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {"default_height": new.inference_height.rows(new.band, 375), "baseline_height": ref.inference_height.rows(ref.band, 375),
            "default_ms": med["default"], "baseline_ms": med["baseline"], "ratio": med["default"] / med["baseline"]}


#: the rule for replacing the default model, on every held-out real set at the default height: no worse than the
#: default on all, obstacles and near obstacles; the real sky published at the default σ/D gate at most
#: SKY_RULE[0] of its pixels, or no more than the default's; scan phantoms at most PHANTOM_MARGIN above the
#: default's share; and its fused ground within GROUND_RULE[0]x the analytic h/θ ground's A.Rel, or GROUND_RULE[1]
#: above it (whichever is larger). A model better everywhere that paints the sky near is refused: a costmap fed by
#: it marks obstacles that are not there.
GROUND_RULE = (1.3, 0.02)
SKY_RULE = (0.05, "0.2")  # (share, the σ/D gate both the default and the candidates recommend)
PHANTOM_MARGIN = 0.02


def published_sky(row: dict[str, Any]) -> float | None:
    """The share of a set's real sky published at the default gate (None where the set has no real sky)."""
    sky = row.get("sky") or {}
    if not sky.get("sky_pixels"):
        return None
    return sky.get("published_fused_gated", {}).get(SKY_RULE[1], sky.get("published_fused"))


def default_rule(report: dict[str, Any]) -> dict[str, Any] | None:
    """The rule for replacing the default model (:data:`GROUND_RULE`'s comment), per held-out real set at the default
    height, for a report whose baseline is the bundled default (None otherwise): whether the model may replace it."""
    baseline = report["models"].get(f"baseline {BUNDLED_CHECKPOINT.name}")
    model = next((rows for name, rows in report["models"].items() if name.startswith("model ")), None)
    if baseline is None or model is None:
        return None
    height = str(report["default_height"])
    base = {r["set"]: r for r in baseline if r["height"] == height}
    sets = {}
    for r in model:
        if r["height"] != height or not r["real"] or r["training"] or r["set"] not in base:
            continue
        b = base[r["set"]]
        pairs = {"all": (r["fused"]["abs_rel"], b["fused"]["abs_rel"]),
                 **{which: (region(r, which, "fused"), region(b, which, "fused"))
                    for which in ("obstacles", "near_obstacles")}}
        ground, analytic = region(r, "ground", "fused"), region(r, "ground", "analytic")
        limit = max(GROUND_RULE[0] * analytic, analytic + GROUND_RULE[1])
        entry = {**{k: list(v) for k, v in pairs.items()}, "ground": [ground, analytic, limit]}
        met = all(m <= b_ for m, b_ in pairs.values()) and ground <= limit
        sky, base_sky = published_sky(r), published_sky(b)
        if sky is not None:
            entry["sky"] = [sky, base_sky if base_sky is not None else math.nan]
            met &= sky <= max(SKY_RULE[0], base_sky if base_sky is not None else 0.0)
        if (r.get("scan") or {}).get("phantom_share") is not None and (b.get("scan") or {}).get("phantom_share") is not None:
            entry["phantoms"] = [r["scan"]["phantom_share"], b["scan"]["phantom_share"]]
            met &= r["scan"]["phantom_share"] <= b["scan"]["phantom_share"] + PHANTOM_MARGIN
        sets[r["set"]] = {**entry, "met": bool(met)}
    return {"sets": sets, "met": bool(sets) and all(s["met"] for s in sets.values())}


def default_rule_lines(report: dict[str, Any]) -> list[str]:
    """The markdown section of :func:`default_rule` (none without the bundled default as the baseline)."""
    rule = default_rule(report)
    if not rule:
        return []
    factor, margin = GROUND_RULE
    lines = ["", "## Can it be the default?", "",
             f"On every held-out real set at {report['default_height']} rows: no worse than the bundled default "
             f"(`{BUNDLED_CHECKPOINT.name}`, the baseline here) on all, obstacles and near obstacles; the real sky "
             f"published at σ/D {SKY_RULE[1]} at most {SKY_RULE[0]:.0%} (or the default's share); scan phantoms at most "
             f"{PHANTOM_MARGIN * 100:g} points above the default's; the fused ground within max({factor:g}×, +{margin:g}) "
             f"of the analytic h/θ ground. **{'Yes' if rule['met'] else 'No'}.**", "",
             "| set | all: model / default | obstacles | near obstacles | ground: fused / analytic (limit) | real sky published | scan phantoms | met |",
             "|---|---|---|---|---|---|---|---|"]
    for name, r in rule["sets"].items():
        cells = [f"{m:.3f} / {b:.3f}" + ("" if m <= b else " **worse**")
                 for m, b in (r["all"], r["obstacles"], r["near_obstacles"])]
        ground, analytic, limit = r["ground"]
        cells.append(f"{ground:.3f} / {analytic:.3f} ({limit:.3f})" + ("" if ground <= limit else " **over**"))
        if "sky" in r:
            sky, base = r["sky"]
            cells.append(f"{sky:.1%} / {base:.1%}" + ("" if sky <= max(SKY_RULE[0], 0.0 if base != base else base) else " **over**"))
        else:
            cells.append("-")
        if "phantoms" in r:
            mine, base = r["phantoms"]
            cells.append(f"{mine:.1%} / {base:.1%}" + ("" if mine <= base + PHANTOM_MARGIN else " **over**"))
        else:
            cells.append("-")
        lines.append(f"| {name} | {' | '.join(cells)} | {'yes' if r['met'] else '**no**'} |")
    return lines


def targets(rows: list[dict[str, Any]], default_height: str, speed_result: dict | None) -> list[dict[str, Any]]:
    """The issue's targets, each with its measured value and whether it is met."""
    at = {(r["set"], r["height"]): r for r in rows}
    out = []

    def add(what, value, target, met):
        out.append({"what": what, "value": value, "target": target, "met": bool(met)})
    for r in (r for r in rows if r["training"]):
        fused, obstacles = r["fused"]["abs_rel"], region(r, "obstacles", "fused")
        add(f"training fit: fused / obstacles, {r['set']}", f"{fused:.3f} / {obstacles:.3f}", "≤ 0.08 / ≤ 0.12",
            fused <= 0.08 and obstacles <= 0.12)
    # the accuracy a model of record must reach on the city's later frames and other drives
    for name, limits in (("kitti_city_later", (0.12, 0.20, 0.20)), ("kitti_depth_gt", (0.09, 0.14, 0.14))):
        r = at.get((name, default_height))
        if r:
            values = (r["fused"]["abs_rel"], region(r, "obstacles", "fused"), region(r, "near_obstacles", "fused"))
            add(f"{name} fused / obstacles / near obstacles", " / ".join(f"{v:.3f}" for v in values),
                " / ".join(f"≤ {x:.2f}" for x in limits), all(v <= x for v, x in zip(values, limits)))
        if r and r["regions"].get("gate_kept", {}).get("near_obstacles"):
            kept = {g["max_relative_uncertainty"]: g["kept"] for g in r["regions"]["gate_kept"]["near_obstacles"]}
            add(f"near-obstacle pixels kept at σ/D 0.2 (v2's gate), {name}", f"{kept.get(0.2, math.nan):.1%}", "≥ 95%",
                kept.get(0.2, 0) >= 0.95)
        if r and r.get("scan"):
            add(f"obstacle scan: near bearings missed, {name}", f"{r['scan']['missed_share']:.1%}", "≤ 10%",
                r["scan"]["missed_share"] <= 0.10)
    city = at.get(("kitti_city_later", default_height))
    if city and city.get("stereo"):  # where no LiDAR return supervises: against stereo depth
        above = city["stereo"]["above_lidar"]["fused"]["abs_rel"]
        add("above the LiDAR's top row against stereo depth, kitti_city_later (fused A.Rel)", f"{above:.3f}", "≤ 0.25",
            above <= 0.25)
    later = at.get(("kitti_raw_later", default_height))
    if later:
        add("kitti_raw_later (frames 60-76) fused, δ1", f"{later['fused']['abs_rel']:.3f}, {later['fused']['a1']:.3f}",
            "≤ 0.10, ≥ 0.90", later["fused"]["abs_rel"] <= 0.10 and later["fused"]["a1"] >= 0.90)
    r = at.get(("ddad_scene_01", default_height))
    if r:
        near = region(r, "near_obstacles", "fused")
        add("ddad_scene_01 (zero-shot) fused / near obstacles", f"{r['fused']['abs_rel']:.3f} / {near:.3f}",
            "≤ 0.20 / ≤ 0.25", r["fused"]["abs_rel"] <= 0.20 and near <= 0.25)
    held_out = sorted({r["set"] for r in rows if r["real"] and not r["training"]})
    for name in held_out:
        r = at.get((name, default_height))
        if not r:
            continue
        for which in ("obstacles", "near_obstacles"):
            model, prior = region(r, which, "fused"), region(r, which, "prior")
            add(f"{which.replace('_', ' ')} against the layout prior, {name}", f"{model:.3f} vs {prior:.3f}",
                "better than the prior", model < prior)
        fused, analytic = region(r, "ground", "fused"), region(r, "ground", "analytic")
        add(f"fused on ground pixels / analytic, {name}", f"{fused / analytic:.2f}× ({fused:.3f} / {analytic:.3f})",
            "≤ 1.3×", fused <= 1.3 * analytic)
    r = at.get(("ddad_scene_01", default_height))
    if r and r["sky"].get("sky_pixels"):
        add("real sky (blue, no return, top 30%) published nearer than max_depth, ddad_scene_01",
            f"{r['sky']['published_fused']:.1%} (median {r['sky']['median_published_depth_m']:.0f} m)", "≤ 5%",
            r["sky"]["published_fused"] <= 0.05)
        for gate, share in r["sky"].get("published_fused_gated", {}).items():
            add(f"the same with the σ/D gate at {gate} (points/depth_max_relative_uncertainty), ddad_scene_01",
                f"{share:.1%}", "≤ 5%", share <= 0.05)
    for name in held_out:
        values = [at[(name, h)]["fused"]["abs_rel"] for h in HEIGHTS if (name, h) in at]
        if len(values) > 1:
            spread = max(values) / min(values)
            add(f"spread over 128/192/256/native, {name}", f"{spread:.2f}× ({min(values):.3f}-{max(values):.3f})",
                "≤ 1.1×", spread <= 1.1)
    for name in held_out:
        r = at.get((name, default_height))
        if r:
            best = min(r["focal"]["abs_rel"], r["vertical"]["abs_rel"])
            add(f"fused ≤ the better cue, {name}", f"{r['fused']['abs_rel']:.3f} vs {best:.3f}", "fused ≤ best cue",
                r["fused"]["abs_rel"] <= best)
            add(f"fused AURG (A.Rel), {name}", f"{r['fused']['aurg']:.4f}", "> 0", r["fused"]["aurg"] > 0)
    sky = [r["sky"] for r in rows if r["height"] == default_height and r["set"].startswith("synthetic")
           and r["sky"].get("sky_pixels")]
    if sky:
        share = sum(s["published_fused"] * s["sky_pixels"] for s in sky) / sum(s["sky_pixels"] for s in sky)
        add("synthetic sky pixels published nearer than max_depth (fused, all presets)", f"{share:.2%}", "≤ 1%", share <= 0.01)
    if speed_result:
        add("speed: the model at its default height / the baseline at its own",
            f"{speed_result['ratio']:.2f}× ({speed_result['default_ms']:.1f} / {speed_result['baseline_ms']:.1f} ms)",
            "≤ 1.3×", speed_result["ratio"] <= 1.3)
    return out


def previews(models: dict[str, Path], sets: list[ValidationSet], datasets: dict[str, DepthDataset], out: Path) -> Path:
    """One frame per held-out real set: per model (side by side) the image, the LiDAR points and the fused depth at
    its default height in one colour range per image, the fused depth over the LiDAR's at its points, and σ/D
    (preview.depth_panel; black is NaN: beyond max_depth, e.g. the sky, or no answer)."""
    import cv2

    from gvdepth_core.evaluation.preview import depth_panel

    predictors = {name: Predictor(path, threads=2, warn=lambda m: None) for name, path in models.items()}
    tiles = []
    for vset in (s for s in sets if s.real and not s.training):
        dataset = datasets[vset.name]
        sample = dataset[len(dataset) // 2]
        panels = []
        for name, predictor in predictors.items():
            pred = predictor.predict(sample.image, sample.camera)
            panel = depth_panel(sample.image, sample.depth, pred.depth, pred.relative_uncertainty, width=640)
            cv2.putText(panel, f"{vset.name} {sample.name}: {name}", (6, 36), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 255, 255), 1)
            panels.append(np.pad(panel, ((0, 6), (0, 6), (0, 0))))
        tiles.append(np.concatenate(panels, 1))
    width = max(t.shape[1] for t in tiles)
    cv2.imwrite(str(out), np.concatenate([np.pad(t, ((0, 0), (0, width - t.shape[1]), (0, 0))) for t in tiles], 0),
                [cv2.IMWRITE_JPEG_QUALITY, 85])
    return out


def point_clouds(models: dict[str, Path], sample, out: Path) -> Path:
    """The published point cloud of one real frame per model, seen from the side (forward distance against height
    above the ground) and from above: what the points topic shows, sky included where it is published. A model
    that recommends a σ/D gate gets a second column: what the node publishes at its default settings."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from gvdepth_core.geometry.formulas import backproject, height_above_ground

    columns = []
    for name, path in models.items():
        predictor = Predictor(path, threads=2, warn=lambda m: None)
        pred = predictor.predict(sample.image, sample.camera)
        gate = predictor.recommended_gate
        columns.append((f"{name}, ungated" if gate else name, pred.depth))
        if gate:
            columns.append((f"{name}, its σ/D gate {gate:g} (the default)", pred.gated_depth(gate)))
    fig, axes = plt.subplots(2, len(columns), figsize=(6 * len(columns), 8), squeeze=False)
    cam = sample.camera.tensor()[None]
    for column, (name, published) in enumerate(columns):
        depth = torch.from_numpy(np.nan_to_num(published, nan=0.0))[None, None]
        points = backproject(depth, cam)
        height = height_above_ground(points, cam)[0].numpy()
        x, z = points[0, 0].numpy(), points[0, 2].numpy()
        keep = np.isfinite(published)
        keep[::3] = False  # every third row left out: enough to see, light to draw
        colours = sample.image[keep] / 255.0
        share = np.isfinite(published[: int(0.3 * keep.shape[0])]).mean()
        axes[0, column].scatter(z[keep], height[keep], s=0.2, c=colours)
        axes[0, column].set(xlim=(0, 80), ylim=(-2, 25), xlabel="forward (m)", ylabel="height above ground (m)",
                            title=f"{name}\nside view: {share:.0%} of the top 30% published")
        axes[0, column].title.set_fontsize(9)
        axes[1, column].scatter(x[keep], z[keep], s=0.2, c=colours)
        axes[1, column].set(xlim=(-30, 30), ylim=(0, 80), xlabel="right (m)", ylabel="forward (m)", title="top view")
    fig.suptitle(f"published points (fused depth ≤ max_depth), {sample.name}")
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def markdown(report: dict[str, Any]) -> str:
    lines = [f"# Real-camera accuracy: `{report['checkpoint']}`", "",
             f"Made by `python bench/real_accuracy.py` at commit {report['commit']} ({report['date']}). Default height: "
             f"{report['default_height']} rows (the checkpoint's recommendation). Metrics: A.Rel / RMS (m) / δ1 per cue, "
             "1e-3-80 m, no median scaling, no Garg crop; AUSE/AURG from A.Rel sparsification over the set's pooled "
             "pixels (AURG > 0: Σ orders pixels better than chance).", "", "Validation sets:", ""]
    lines += [f"- `{name}`: {text}" for name, text in report["sets"].items()]
    lines += ["", "## Targets", "", "| what | measured | target | met |", "|---|---|---|---|"]
    lines += [f"| {t['what']} | {t['value']} | {t['target']} | {'yes' if t['met'] else '**no**'} |" for t in report["targets"]]
    lines += default_rule_lines(report)
    for model, rows in report["models"].items():
        lines += ["", f"## {model}", "", "A.Rel / RMS (m) / δ1 over every scored pixel (frames averaged):", "",
                  "| set | height | frames | fused | focal | vertical | AUSE / AURG fused | AURG focal / vertical |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            cells = [f"{r[c]['abs_rel']:.3f} / {r[c]['rmse']:.2f} / {r[c]['a1']:.3f}" for c in ("fused", "focal", "vertical")]
            note = " (outside band)" if r["out_of_band"] else ""
            lines.append(f"| {r['set']} | {r['height']}{note} | {r['frames']} | " + " | ".join(cells)
                         + f" | {r['fused']['ause']:.3f} / {r['fused']['aurg']:.3f} | {r['focal']['aurg']:.3f} / "
                         f"{r['vertical']['aurg']:.3f} |")
        real = [r for r in rows if r["real"]]
        if real:
            lines += ["", "By region, A.Rel (pixels pooled): ground against the analytic h/θ depth; obstacles and near "
                      "obstacles per cue against the layout prior. Real sky: blue pixels without a LiDAR return in the "
                      "image's top 30%, the share published nearer than max_depth (fused). σ_Y ≤ σ_F: the share of the "
                      "region's pixels on which the fusion believes the vertical cue more.", "",
                      "| set | height | ground: fused / focal / vertical / oracle / analytic | obstacles: fused / focal / "
                      "vertical / oracle / prior | near obstacles: fused / focal / vertical / oracle / prior | real sky "
                      "published | σ_Y ≤ σ_F: ground / obstacles |", "|---|---|---|---|---|---|---|"]
            for r in real:  # oracle: per pixel the better cue, what the fusion loses to σ that do not know the errors
                ground = " / ".join(f"{region(r, 'ground', c):.3f}" for c in ("fused", "focal", "vertical", "oracle",
                                                                              "analytic"))
                obstacles = " / ".join(f"{region(r, 'obstacles', c):.3f}"
                                       for c in ("fused", "focal", "vertical", "oracle", "prior"))
                near = " / ".join(f"{region(r, 'near_obstacles', c):.3f}"
                                  for c in ("fused", "focal", "vertical", "oracle", "prior"))
                sky = f"{r['sky']['published_fused']:.1%}" if r["sky"].get("sky_pixels") else "-"
                preferred = r["regions"].get("vertical_preferred") or {}
                believed = " / ".join(f"{preferred[k]:.0%}" if k in preferred else "-" for k in ("ground", "obstacles"))
                lines.append(f"| {r['set']} | {r['height']} | {ground} | {obstacles} | {near} | {sky} | {believed} |")
        extra = [r for r in real if r["height"] == str(report["default_height"])
                 and (r.get("video") or r.get("scan") or r.get("stereo"))]
        if extra:
            lines += ["", "On video and as a scan, at the default height: the photometric error (minimum reprojection, "
                      "0.85 (1 - SSIM) / 2 + 0.15 L1, of the neighbouring frames warped by the OXTS ego-motion; whole "
                      "image and above the LiDAR's top row, where no return supervises), the TAE (each depth map warped "
                      "into the next, A.Rel, both ways), and the obstacle scan of the published depth (the model's gate) "
                      "against the LiDAR's on bearings with an obstacle nearer than 20 m. Against stereo: A.Rel against "
                      "SGM depth of the rectified pair (left-right check, confidence ≥ 0.5, 3-40 m, not sky-blue) above "
                      "the LiDAR's top row (fused / focal / vertical) and on every pixel without a return (fused).", "",
                      "| set | photometric, all | photometric, above LiDAR | TAE | against stereo, above LiDAR | "
                      "against stereo, no LiDAR | scan bearings | scan range A.Rel | missed | phantoms |",
                      "|---|---|---|---|---|---|---|---|---|---|"]
            for r in extra:
                v, sc = r.get("video") or {}, r.get("scan") or {}
                cells = [f"{v[k]:.4f}" if k in v else "-" for k in ("photometric", "photometric_above_lidar", "tae")]
                st = r.get("stereo") or {}
                cells += [" / ".join(f"{st['above_lidar'][c]['abs_rel']:.3f}" for c in ("fused", "focal", "vertical"))
                          if st else "-", f"{st['no_lidar']['fused']['abs_rel']:.3f}" if st else "-"]
                cells += [str(sc.get("near_bearings", "-")), f"{sc['abs_rel']:.3f}" if sc else "-",
                          f"{sc['missed_share']:.1%}" if sc else "-", f"{sc['phantom_share']:.1%}" if sc else "-"]
                lines.append(f"| {r['set']} | " + " | ".join(cells) + " |")
        sky = [r for r in rows if not r["real"] and r["sky"].get("sky_pixels")]
        if sky:
            lines += ["", "Synthetic sky pixels published nearer than max_depth (fused / focal / vertical):", "",
                      "| set | height | sky pixels | fused | focal | vertical |", "|---|---|---|---|---|---|"]
            lines += [f"| {r['set']} | {r['height']} | {r['sky']['sky_pixels']} | {r['sky']['published_fused']:.2%} | "
                      f"{r['sky']['published_focal']:.2%} | {r['sky']['published_vertical']:.2%} |" for r in sky]
    gate = report.get("gate")
    if gate:
        lines += ["", f"## Gating by σ/D (`points_max_relative_uncertainty`), {gate['set']} at {gate['height']} rows", "",
                  "| max σ/D | points kept | A.Rel kept | A.Rel removed | A.Rel all |", "|---|---|---|---|---|"]
        lines += [f"| {g['max_relative_uncertainty']:g} | {g['kept']:.1%} | {g['abs_rel_kept']:.3f} | {g['abs_rel_removed']:.3f} | "
                  f"{g['abs_rel_all']:.3f} |" for g in gate["rows"]]
    kept_rows = [(model, r, region, r["regions"]["gate_kept"][region]) for model, rows in report["models"].items()
                 for r in rows if r["real"] and not r.get("training") and r["height"] == str(report["default_height"])
                 for region in ("ground", "obstacles", "near_obstacles") if region in r["regions"].get("gate_kept", {})]
    if kept_rows:
        thresholds = [g["max_relative_uncertainty"] for g in kept_rows[0][3]]
        lines += ["", f"What each σ/D gate keeps of each region's LiDAR pixels, held-out real sets at "
                  f"{report['default_height']} rows (does a gate cost obstacles?):", "",
                  "| model | set | region | " + " | ".join(f"≤ {t:g}" for t in thresholds) + " |",
                  "|---|---|---|" + "---|" * len(thresholds)]
        lines += [f"| {model.split()[0]} | {r['set']} | {region} | " + " | ".join(f"{g['kept']:.0%}" for g in kept) + " |"
                  for model, r, region, kept in kept_rows]
    if report.get("preview"):
        lines += ["", "## Previews", "", f"![previews]({report['preview']}) — per held-out real set and model (side by "
                  "side): the image, the LiDAR points and the fused depth at the default height in one log colour range "
                  "per image (the bar below them, red near), "
                  + ("the fused depth over the LiDAR's at its points (blue too near, white right, red too far), "
                     if report.get("preview_error_row") else "")
                  + "then σ/D; black is NaN: beyond max_depth (e.g. the sky) or no answer."]
    if report.get("points"):
        lines += ["", "## Point clouds", "", f"![points]({report['points']}) — the published points of DDAD scene_01's "
                  "first frame per model, from the side and from above (every point is a pixel with a fused depth "
                  "≤ max_depth; the real sky should publish none); a model that recommends a σ/D gate is shown "
                  "ungated and at its gate, which is what the node publishes at its default settings."]
    if report.get("speed"):
        s = report["speed"]
        lines += ["", "## Speed", "", f"onnxruntime, 1 thread, 375×1242 input, medians of 15 alternating runs: the model "
                  f"({s['default_height']} rows) {s['default_ms']:.1f} ms, the baseline ({s['baseline_height']} rows) "
                  f"{s['baseline_ms']:.1f} ms, ratio {s['ratio']:.2f}."]
    lines += ["", "## Recipe candidates", "", "What each training choice bought: `docs/results/history/recipe_candidates.md` "
              "(`bench/ablations.py`, in git history at 176484b: fine-tunes of one step budget with one choice changed, scored by the training fit "
              "and on the same held-out frames); the previous recipe's: `docs/results/history/ablations.md`."]
    if report.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in report["notes"]]
    return "\n".join(lines) + "\n"


def rewrite_stored(parser: argparse.ArgumentParser, out: Path, notes: str | None, render) -> None:
    """``--table-only``: notes written after the numbers re-render a report from its stored JSON, no set scored
    again (this bench's and the benches that build on it). Without a notes file the stored notes stay."""
    stored = out.with_suffix(".json")
    if not stored.is_file():
        parser.error(f"--table-only needs a stored report, {stored} is missing")
    report = json.loads(stored.read_text())
    report["notes"] = Path(notes).read_text().strip().splitlines() if notes else report.get("notes", [])
    stored.write_text(json.dumps(report, indent=1, default=float))
    out.with_suffix(".md").write_text(render(report))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(BUNDLED_CHECKPOINT))
    parser.add_argument("--baseline", default=str(BASELINE_MODEL), help="a second checkpoint to compare ('none': skip)")
    parser.add_argument("--heights", default=",".join(HEIGHTS))
    parser.add_argument("--synthetic-frames", type=int, default=6)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="real sets at the default height only, 2 synthetic frames")
    parser.add_argument("--no-speed", action="store_true")
    parser.add_argument("--notes", help="a text file of notes to add (one a line)")
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "real_accuracy"))
    parser.add_argument("--table-only", action="store_true", help="rewrite the markdown from the stored JSON and notes")
    args = parser.parse_args(argv)
    out = Path(args.out)
    if args.table_only:
        rewrite_stored(parser, out, args.notes, markdown)
        return 0
    from tqdm import tqdm

    checkpoint = Path(args.checkpoint)
    default_height = str(load_checkpoint(checkpoint).resolution.inference_height)
    heights = [default_height] if args.quick else list(dict.fromkeys(args.heights.split(",")))
    sets = validation_sets(2 if args.quick else args.synthetic_frames)
    models = {f"model {checkpoint.name}": checkpoint}
    if args.baseline != "none" and Path(args.baseline).is_file() and Path(args.baseline).resolve() != checkpoint.resolve():
        models[f"baseline {Path(args.baseline).name}"] = Path(args.baseline)
    jobs = [(m, s, h) for m in models for s in sets for h in (heights if s.real and not s.training else [default_height])]
    results: dict[str, list] = {m: [] for m in models}
    datasets = {s.name: s.build() for s in sets}
    for model, vset, height in tqdm(jobs, unit="run", dynamic_ncols=True):
        results[model].append(score(models[model], vset, height, args.threads, datasets[vset.name]))
    rows = results[f"model {checkpoint.name}"]
    speed_result = None if args.no_speed else speed(checkpoint, Path(args.baseline) if len(models) > 1 else None)
    gate_row = next((r for r in rows if r["set"] == "kitti_raw_later" and r["height"] == default_height), None)
    out.parent.mkdir(parents=True, exist_ok=True)
    preview = previews(models, sets, datasets, out.parent / f"{out.name}_preview.jpg")  # JPEG: a tenth of the PNG
    clouds = None
    if "ddad_scene_01" in datasets:
        clouds = point_clouds(models, datasets["ddad_scene_01"][0], out.parent / f"{out.name}_points_ddad.png").name
    commit = head_commit()
    report = {"checkpoint": str(checkpoint.relative_to(REPO) if checkpoint.is_relative_to(REPO) else checkpoint),
              "commit": commit, "date": time.strftime("%Y-%m-%d"), "default_height": int(default_height),
              "sets": {s.name: s.describe for s in sets}, "models": results,
              "targets": targets(rows, default_height, speed_result), "speed": speed_result,
              "gate": {"set": "kitti_raw_later", "height": default_height, "rows": gate_row["gate"]} if gate_row else None,
              "preview": preview.name, "preview_error_row": True, "points": clouds,
              "notes": Path(args.notes).read_text().strip().splitlines() if args.notes else []}
    out.with_suffix(".json").write_text(json.dumps(report, indent=1, default=float))
    out.with_suffix(".md").write_text(markdown(report))
    print(markdown(report).split("## model")[0])
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

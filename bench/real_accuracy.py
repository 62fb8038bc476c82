#!/usr/bin/env python3
"""Accuracy on real frames no model here was trained on, at every inference height; writes
docs/results/real_accuracy.{md,json}.

    python bench/real_accuracy.py                                   # the bundled model against the old demo model
    python bench/real_accuracy.py --checkpoint out/train/last.pt --baseline none --quick

Per validation set and inference height: fused / focal / vertical A.Rel, RMS, δ1 and AUSE/AURG (A.Rel
sparsification, pooled pixels); on real ground pixels (GT within 15 cm of the camera's ground plane) the
vertical cue against the analytic ground-plane depth from h and θ alone; on the synthetic presets the share of
sky pixels published nearer than max_depth; the σ/D gate table; the speed of the default setting against the
old default (192 rows); and the issue's targets, met or by how much not. The ablations are
bench/ablations.py's (docs/results/ablations.md).

Validation sets (none of their frames is in the bundled model's training data):
- kitti_raw_later: frames 60-76 of the shared 77-frame drive (training used frames 0-54: 0.5 s gap, later in time)
- kitti_depth_gt: 3 frames of other KITTI drives, semi-dense annotated depth
- ddad_scene_01: 3 frames of a DDAD-format scene (another camera, zero-shot), with its own h / θ
- synthetic:<preset>: frames of the five synthetic setups rendered with a seed no training config uses
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gvdepth_core.checkpoint import BUNDLED_CHECKPOINT, load_checkpoint
from gvdepth_core.data.base import DepthDataset, FrameRange
from gvdepth_core.evaluate import evaluate
from gvdepth_core.predictor import Predictor
from gvdepth_core.scoring import GroundCheck, SkyCheck

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
DRIVE = SHARED / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_sfnd_sync"
#: the synthetic-only demo model this one was fine-tuned from; `make init-model` restores it (else no baseline)
OLD_DEMO_MODEL = REPO / "out" / "init" / "gvdepth_lite0_synthetic.pt"
HEIGHTS = ("128", "192", "256", "native")


@dataclass
class ValidationSet:
    name: str
    describe: str
    real: bool
    build: Callable[[], DepthDataset]
    path: Path | None = None


def validation_sets(synthetic_frames: int) -> list[ValidationSet]:
    from gvdepth_core.data.ddad import DDADScene
    from gvdepth_core.data.folder import KittiDepth
    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.data.synthetic import PRESETS, SyntheticWorld

    sets = [
        ValidationSet("kitti_raw_later", "KITTI raw drive, frames 60-76 (later than every training frame)", True,
                      lambda: FrameRange(KittiRaw(DRIVE), 60, 76), DRIVE),
        ValidationSet("kitti_depth_gt", "KITTI depth GT, 3 frames of other drives", True,
                      lambda: KittiDepth(SHARED / "kitti_depth_gt"), SHARED / "kitti_depth_gt"),
        ValidationSet("ddad_scene_01", "DDAD-format scene_01, 3 frames, h 1.459 m / θ -0.519° (zero-shot)", True,
                      lambda: DDADScene(SHARED / "ddad_format" / "test_scene" / "scene_01"),
                      SHARED / "ddad_format" / "test_scene" / "scene_01"),
    ]
    for preset in PRESETS:
        sets.append(ValidationSet(f"synthetic:{preset}", f"synthetic {preset}-like, {synthetic_frames} frames (seed 4242)",
                                  False, lambda p=preset: SyntheticWorld(p, synthetic_frames, width=640, seed=4242)))
    return [s for s in sets if s.path is None or s.path.exists()]


def cue_row(summary: dict[str, Any]) -> dict[str, Any]:
    row = {}
    for cue in ("fused", "focal", "vertical"):
        m = summary["metrics"][cue]
        u = summary.get("uncertainty", {}).get(cue, {})
        row[cue] = {"abs_rel": m["abs_rel"], "rmse": m["rmse"], "a1": m["a1"],
                    "ause": u.get("ause_abs_rel", math.nan), "aurg": u.get("aurg_abs_rel", math.nan)}
    return row


def score(checkpoint: Path, vset: ValidationSet, height: str, threads: int, dataset: DepthDataset) -> dict[str, Any]:
    predictor = Predictor(checkpoint, threads=threads, inference_height=None if height == "native" else int(height),
                          warn=lambda message: None)
    ground, sky = GroundCheck(), SkyCheck()

    def both(sample, pred, mask):
        ground(sample, pred, mask)
        sky(sample, pred, mask)
    start = time.perf_counter()
    summary, _ = evaluate(predictor, dataset, on_frame=both)
    fused = summary["uncertainty"].get("fused", {})
    return {"set": vset.name, "height": height, "frames": summary["frames_scored"], **cue_row(summary),
            "ground": {k: v for k, v in ground.summary().items() if k != "per_frame"},
            "ground_per_frame": ground.summary().get("per_frame", []),
            "sky": sky.summary() if not vset.real else None, "gate": fused.get("gate", []),
            "out_of_band": predictor.out_of_band, "seconds": time.perf_counter() - start}


def speed(checkpoint: Path, old: Path | None, repeats: int = 15) -> dict[str, Any]:
    """Median predict() time (onnxruntime, 1 thread, a 375x1242 frame): the model at its default height against the
    old default setting (the old model at 192 rows), alternating."""
    from gvdepth_core.geometry import Camera

    camera = Camera(721.5, 721.5, 609.6, 172.9, 1242, 375, 1.65, 0.0)
    image = np.random.default_rng(0).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    new = Predictor(checkpoint, backend="onnxruntime", threads=1, warn=lambda m: None)
    ref = Predictor(old or checkpoint, backend="onnxruntime", threads=1, inference_height=192, warn=lambda m: None)
    times: dict[str, list[float]] = {"default": [], "old_192": []}
    for _ in range(3):
        new.predict(image, camera), ref.predict(image, camera)
    for _ in range(repeats):
        for key, predictor in (("default", new), ("old_192", ref)):
            start = time.perf_counter()
            predictor.predict(image, camera)
            times[key].append((time.perf_counter() - start) * 1000)
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {"default_height": new.inference_height, "default_ms": med["default"], "old_192_ms": med["old_192"],
            "ratio": med["default"] / med["old_192"]}


def targets(rows: list[dict[str, Any]], default_height: str, speed_result: dict | None) -> list[dict[str, Any]]:
    """The issue's targets, each with its measured value and whether it is met."""
    at = {(r["set"], r["height"]): r for r in rows}
    out = []

    def add(what, value, target, met):
        out.append({"what": what, "value": value, "target": target, "met": bool(met)})
    later = at.get(("kitti_raw_later", default_height))
    if later:
        add("fused A.Rel / δ1, kitti_raw_later, default height", f"{later['fused']['abs_rel']:.3f} / {later['fused']['a1']:.3f}",
            "≤ 0.10 / ≥ 0.90", later["fused"]["abs_rel"] <= 0.10 and later["fused"]["a1"] >= 0.90)
    for name, limit in (("kitti_depth_gt", 0.15), ("ddad_scene_01", 0.13)):
        r = at.get((name, default_height))
        if r:
            add(f"fused A.Rel, {name}, default height", f"{r['fused']['abs_rel']:.3f}", f"≤ {limit}", r["fused"]["abs_rel"] <= limit)
    real = sorted({r["set"] for r in rows if not r["set"].startswith("synthetic")})
    for name in real:
        r = at.get((name, default_height))
        if r and r["ground"].get("frames"):
            ratio = r["ground"]["vertical_over_analytic"]
            add(f"vertical / analytic A.Rel on ground pixels, {name}", f"{ratio:.2f}× ({r['ground']['vertical']:.3f} / "
                f"{r['ground']['analytic']:.3f})", "≤ 1.5×", ratio <= 1.5)
    for name in real:
        values = [at[(name, h)]["fused"]["abs_rel"] for h in HEIGHTS if (name, h) in at]
        if values:
            spread = max(values) / min(values)
            add(f"spread over 128/192/256/native, {name}", f"{spread:.2f}× ({min(values):.3f}-{max(values):.3f})",
                "≤ 1.1×", spread <= 1.1)
    for name in real:
        r = at.get((name, default_height))
        if r:
            best = min(r["focal"]["abs_rel"], r["vertical"]["abs_rel"])
            add(f"fused ≤ the better cue, {name}", f"{r['fused']['abs_rel']:.3f} vs {best:.3f}", "fused ≤ best cue",
                r["fused"]["abs_rel"] <= best)
    for name in real:
        r = at.get((name, default_height))
        if r:
            add(f"fused AURG (A.Rel), {name}", f"{r['fused']['aurg']:.4f}", "> 0", r["fused"]["aurg"] > 0)
    sky = [r["sky"] for r in rows if r["height"] == default_height and r["sky"] and r["sky"]["sky_pixels"]]
    if sky:
        share = sum(s["published_fused"] * s["sky_pixels"] for s in sky) / sum(s["sky_pixels"] for s in sky)
        add("synthetic sky pixels published nearer than max_depth (fused, all presets)", f"{share:.2%}", "≤ 1%", share <= 0.01)
    if speed_result:
        add("speed: default model at its default height / old default (192×640)",
            f"{speed_result['ratio']:.2f}× ({speed_result['default_ms']:.1f} / {speed_result['old_192_ms']:.1f} ms)",
            "≤ 1.10×", speed_result["ratio"] <= 1.10)
    return out


def previews(models: dict[str, Path], sets: list[ValidationSet], datasets: dict[str, DepthDataset], out: Path) -> Path:
    """One real frame per real set: the image, then each model's fused depth at its default height (black: NaN,
    i.e. beyond max_depth or no answer), for people to look at the sky, the road and the objects."""
    import cv2

    from gvdepth_core.preview import colorize_depth, side_by_side

    predictors = {name: Predictor(path, threads=2, warn=lambda m: None) for name, path in models.items()}
    tiles = []
    for vset in (s for s in sets if s.real):
        dataset = datasets[vset.name]
        sample = dataset[len(dataset) // 2]
        rows = [sample.image[..., ::-1].copy()]
        for name, predictor in predictors.items():
            rows.append(colorize_depth(predictor.predict(sample.image, sample.camera).depth))
        for row, label in zip(rows, [f"{vset.name} {sample.name}"] + list(predictors)):
            cv2.putText(row, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7 * row.shape[1] / 1242, (255, 255, 255), 2)
        tiles.append(cv2.resize(side_by_side(*rows), (960, round(960 * sum(r.shape[0] / r.shape[1] for r in rows)))))
    cv2.imwrite(str(out), np.concatenate(tiles, 0))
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
    for model, rows in report["models"].items():
        lines += ["", f"## {model}", "", "| set | height | frames | fused | focal | vertical | AUSE / AURG fused | "
                  "AURG focal / vertical | ground: vertical / fused / analytic |", "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            cells = [f"{r[c]['abs_rel']:.3f} / {r[c]['rmse']:.2f} / {r[c]['a1']:.3f}" for c in ("fused", "focal", "vertical")]
            g = r["ground"]
            ground = f"{g['vertical']:.3f} / {g['fused']:.3f} / {g['analytic']:.3f}" if g.get("frames") else "-"
            note = " (outside band)" if r["out_of_band"] else ""
            lines.append(f"| {r['set']} | {r['height']}{note} | {r['frames']} | " + " | ".join(cells)
                         + f" | {r['fused']['ause']:.3f} / {r['fused']['aurg']:.3f} | {r['focal']['aurg']:.3f} / "
                         f"{r['vertical']['aurg']:.3f} | {ground} |")
        sky = [r for r in rows if r["sky"] and r["sky"]["sky_pixels"]]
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
    if report.get("preview"):
        lines += ["", "## Previews", "", f"![previews]({report['preview']}) — per real set, the image and then each "
                  "model's fused depth at its default height (turbo on inverse depth, red near; black is NaN: beyond "
                  "max_depth, e.g. the sky)."]
    if report.get("speed"):
        s = report["speed"]
        lines += ["", "## Speed", "", f"onnxruntime, 1 thread, 375×1242 input, medians of 15 alternating runs: default "
                  f"({s['default_height']} rows) {s['default_ms']:.1f} ms, old default (192 rows) {s['old_192_ms']:.1f} ms, "
                  f"ratio {s['ratio']:.2f}."]
    lines += ["", "## Ablations", "", "What each training choice bought: `docs/results/ablations.md` (`bench/ablations.py`, "
              "short fine-tunes of this recipe with one choice changed, scored on the same real validation frames)."]
    if report.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in report["notes"]]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(BUNDLED_CHECKPOINT))
    parser.add_argument("--baseline", default=str(OLD_DEMO_MODEL), help="a second checkpoint to compare ('none': skip)")
    parser.add_argument("--heights", default=",".join(HEIGHTS))
    parser.add_argument("--synthetic-frames", type=int, default=6)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="real sets at the default height only, 2 synthetic frames")
    parser.add_argument("--no-speed", action="store_true")
    parser.add_argument("--notes", help="a text file of notes to add (one a line)")
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "real_accuracy"))
    args = parser.parse_args(argv)
    from tqdm import tqdm

    checkpoint = Path(args.checkpoint)
    default_height = str(load_checkpoint(checkpoint).resolution.inference_height)
    heights = [default_height] if args.quick else list(dict.fromkeys(args.heights.split(",")))
    sets = validation_sets(2 if args.quick else args.synthetic_frames)
    models = {f"model {checkpoint.name}": checkpoint}
    if args.baseline != "none" and Path(args.baseline).is_file() and Path(args.baseline).resolve() != checkpoint.resolve():
        models[f"baseline {Path(args.baseline).name}"] = Path(args.baseline)
    jobs = [(m, s, h) for m in models for s in sets for h in (heights if s.real else [default_height])]
    results: dict[str, list] = {m: [] for m in models}
    datasets = {s.name: s.build() for s in sets}
    for model, vset, height in tqdm(jobs, unit="run", dynamic_ncols=True):
        results[model].append(score(models[model], vset, height, args.threads, datasets[vset.name]))
    rows = results[f"model {checkpoint.name}"]
    speed_result = None if args.no_speed else speed(checkpoint, Path(args.baseline) if len(models) > 1 else None)
    gate_row = next((r for r in rows if r["set"] == "kitti_raw_later" and r["height"] == default_height), None)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    preview = previews(models, sets, datasets, out.parent / f"{out.name}_preview.png")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    report = {"checkpoint": str(checkpoint.relative_to(REPO) if checkpoint.is_relative_to(REPO) else checkpoint),
              "commit": commit, "date": time.strftime("%Y-%m-%d"), "default_height": int(default_height),
              "sets": {s.name: s.describe for s in sets}, "models": results,
              "targets": targets(rows, default_height, speed_result), "speed": speed_result,
              "gate": {"set": "kitti_raw_later", "height": default_height, "rows": gate_row["gate"]} if gate_row else None,
              "preview": preview.name,
              "notes": Path(args.notes).read_text().strip().splitlines() if args.notes else []}
    out.with_suffix(".json").write_text(json.dumps(report, indent=1, default=float))
    out.with_suffix(".md").write_text(markdown(report))
    print(markdown(report).split("## model")[0])
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""The paper's cross-camera ablation on the synthetic world: train each representation on ONE camera setup
under one identical budget, evaluate zero-shot on all five setups (Table 3's shape).

Also: resolution adaptivity (fusion at inference heights 96/128/192) and calibration sensitivity (Gaussian
noise on h and θ at test time, vertical vs fusion). Writes docs/results/cross_camera.{md,json}.

    python bench/cross_camera.py              # the full run (sized for ~2 h on 2 CPU cores)
    python bench/cross_camera.py --quick      # minutes: a tiny network, a few steps (the slow test runs this)
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from provenance import REPO, head_commit

from gvdepth_core.data.base import DepthDataset, Sample
from gvdepth_core.data.synthetic import PRESETS, SyntheticWorld
from gvdepth_core.evaluation.evaluate import evaluate
from gvdepth_core.model import REPRESENTATIONS
from gvdepth_core.inference.predictor import Predictor
from gvdepth_core.training import TrainConfig, train


class NoisyPose(DepthDataset):
    """A dataset whose cameras get Gaussian noise on h (metres) and θ (degrees): calibration errors."""

    def __init__(self, base: DepthDataset, sigma_h: float, sigma_deg: float, seed: int = 0):
        self.base, self.sigma_h, self.sigma_deg, self.seed = base, sigma_h, sigma_deg, seed
        self.names = list(base.names)

    def load(self, name: str) -> Sample:
        sample = self.base.load(name)
        rng = np.random.default_rng([self.seed, self.names.index(name)])
        camera = sample.camera.with_pose(height_m=max(0.1, sample.camera.height_m + rng.normal(0, self.sigma_h)),
                                         pitch_rad=sample.camera.pitch_rad + math.radians(rng.normal(0, self.sigma_deg)))
        return replace(sample, camera=camera)


class Cached(DepthDataset):
    def __init__(self, base: DepthDataset):
        self.names, self._samples = list(base.names), [base[i] for i in range(len(base))]

    def load(self, name: str) -> Sample:
        return self._samples[self.names.index(name)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--train-presets", default="kitti,waymo")
    parser.add_argument("--representations", default=",".join(REPRESENTATIONS))
    parser.add_argument("--out", default=str(REPO / "docs" / "results"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, help="override the training steps of every run")
    parser.add_argument("--train-count", type=int, help="override the training frames per setup")
    parser.add_argument("--eval-count", type=int, help="override the evaluation frames per setup")
    parser.add_argument("--name", help="output file name (default cross_camera, or cross_camera_quick)")
    parser.add_argument("--analyse", metavar="WORKDIR",
                        help="analyse the fusion models a run left in WORKDIR (printed at its start) instead of training")
    args = parser.parse_args(argv)
    quick = args.quick
    # Every test setup runs at the top of the training height band (eval_height rows), as the paper's
    # H in [200, 500] band covers its test resolutions: at native size the 320-px-wide renders are 97-267 rows
    # high, and the focal cue then meets focal lengths up to 2.7x beyond any it was trained on.
    budget = dict(steps=6 if quick else 700, train_count=6 if quick else 300, eval_count=2 if quick else 40,
                  width=96 if quick else 320, height_range=(32, 48) if quick else (64, 96),
                  eval_height=48 if quick else 96)
    for key in ("steps", "train_count", "eval_count"):
        if getattr(args, key) is not None:
            budget[key] = getattr(args, key)
    backbone = {"backbone": "tiny", "encoder_weights": None} if quick else \
        {"backbone": "tf_efficientnet_lite0", "encoder_weights": "imagenet"}
    if args.analyse:
        analyse(Path(args.analyse), budget, args.threads, Path(args.out))
        return 0
    start, started_at = time.time(), head_commit(short=False)  # the code this run executes (HEAD may move while it runs)
    tests = {p: Cached(SyntheticWorld(p, budget["eval_count"], width=budget["width"], seed=1000, lidar=True))
             for p in PRESETS}
    runs, extra = [], {"resolution": [], "calibration_noise": []}
    work = Path(tempfile.mkdtemp(prefix="cross_camera_"))
    print(f"checkpoints in {work} (for --analyse)", flush=True)
    for train_preset in args.train_presets.split(","):
        for rep in args.representations.split(","):
            cfg = TrainConfig.from_dict(dict(
                model={**backbone, "representation": rep},
                data=[{"format": "synthetic", "preset": train_preset, "count": budget["train_count"],
                       "width": budget["width"], "seed": 1}],
                height_range=budget["height_range"], batch_size=4, accumulate=2, steps=budget["steps"],
                lr=3e-4, checkpoint_every=budget["steps"], threads=args.threads, out_dir=str(work / f"{train_preset}_{rep}")))
            result = train(cfg, progress=not quick)
            predictor = Predictor(result.checkpoint, threads=args.threads, inference_height=budget["eval_height"])
            for test_preset, data in tests.items():
                summary, _ = evaluate(predictor, data)
                m = summary["metrics"]["fused"]
                runs.append({"train": train_preset, "test": test_preset, "representation": rep,
                             "abs_rel": m["abs_rel"], "rmse": m["rmse"], "a1": m["a1"],
                             "abs_rel_focal": summary["metrics"]["focal"]["abs_rel"],
                             "abs_rel_vertical": summary["metrics"]["vertical"]["abs_rel"]})
                print(f"{train_preset:>13} -> {test_preset:<13} {rep:<9} A.Rel {m['abs_rel']:.3f} RMS {m['rmse']:.2f} "
                      f"δ1 {m['a1']:.3f}", flush=True)
            if rep == "fusion":
                for height in (96, 128, 192):
                    summary, _ = evaluate(Predictor(result.checkpoint, threads=args.threads, inference_height=height),
                                          tests[train_preset])
                    extra["resolution"].append({"train": train_preset, "inference_height": height,
                                                "abs_rel": summary["metrics"]["fused"]["abs_rel"]})
            if rep in ("fusion", "vertical"):
                for sigma_h, sigma_deg in ((0.0, 0.0), (0.05, 0.25), (0.1, 0.5), (0.2, 1.0)):
                    summary, _ = evaluate(predictor, NoisyPose(tests[train_preset], sigma_h, sigma_deg))
                    extra["calibration_noise"].append({"train": train_preset, "representation": rep, "sigma_h_m": sigma_h,
                                                       "sigma_pitch_deg": sigma_deg,
                                                       "abs_rel": summary["metrics"]["fused"]["abs_rel"]})
    report = {"commit": started_at, "quick": quick, "budget": budget, "backbone": backbone, "checkpoints": str(work),
              "wall_time_s": time.time() - start, "runs": runs, **extra}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = args.name or ("cross_camera_quick" if quick else "cross_camera")
    (out / f"{name}.json").write_text(json.dumps(report, indent=2))
    (out / f"{name}.md").write_text(markdown(report))
    print(f"wrote {out / name}.md and .json in {report['wall_time_s'] / 60:.1f} min")
    return 0


def analyse(work: Path, budget: dict, threads: int, out: Path) -> None:
    """The paper's Fig. 6b question for each fusion model of a run: where each cue fails, and whether Σ knows.

    Per training setup and test setup: A.Rel by depth bin for D, D_F and D_Y; how often the cue with the
    lower Σ is the cue with the lower error (pixels where the cues differ by over 5%); and the rank
    correlation between Σ and the actual error of each cue.
    """
    from gvdepth_core.evaluation.metrics import valid_mask
    from gvdepth_core.evaluation.scoring import DEPTH_BINS_M

    def ranks(x):
        return np.argsort(np.argsort(x)).astype(np.float64)

    rows = []
    for ckpt in sorted(work.glob("*_fusion/last.pt")):
        train_preset = ckpt.parent.name.split("_")[0]
        predictor = Predictor(ckpt, threads=threads, inference_height=budget["eval_height"])
        for test_preset in PRESETS:
            data = SyntheticWorld(test_preset, budget["eval_count"], width=budget["width"], seed=1000, lidar=True)
            g, d, f, y, sf, sy = ([] for _ in range(6))
            for sample in data:
                pred = predictor.predict(sample.image, sample.camera, "rgb8")
                mask = valid_mask(sample.depth) & np.isfinite(pred.depth_focal) & np.isfinite(pred.depth_vertical)
                for bucket, values in ((g, sample.depth), (d, pred.depth), (f, pred.depth_focal), (y, pred.depth_vertical),
                                       (sf, pred.sigma_focal), (sy, pred.sigma_vertical)):
                    bucket.append(values[mask])
            g, d, f, y, sf, sy = (np.concatenate(b).astype(np.float64) for b in (g, d, f, y, sf, sy))
            ef, ey = np.abs(f - g), np.abs(y - g)
            differ = np.abs(ef - ey) > 0.05 * g
            bins = []
            for lo, hi in zip(DEPTH_BINS_M[:-1], DEPTH_BINS_M[1:]):
                sel = (g >= lo) & (g < hi)
                bins.append({"bin_m": [lo, hi], "pixels": int(sel.sum()),
                             **{cue: float(np.mean(np.abs(v[sel] - g[sel]) / g[sel])) if sel.any() else math.nan
                                for cue, v in (("fused", d), ("focal", f), ("vertical", y))}})
            rows.append({"train": train_preset, "test": test_preset, "bins": bins,
                         "sigma_picks_better_cue": float(np.mean((sf < sy)[differ] == (ef < ey)[differ])),
                         "focal_better_share": float(np.mean((ef < ey)[differ])),
                         "sigma_error_rank_corr_focal": float(np.corrcoef(ranks(sf), ranks(ef))[0, 1]),
                         "sigma_error_rank_corr_vertical": float(np.corrcoef(ranks(sy), ranks(ey))[0, 1])})
            print(f"{train_preset:>6} -> {test_preset:<13} Σ picks the better cue {rows[-1]['sigma_picks_better_cue']:.2f}",
                  flush=True)
    lines = ["# Cross-camera analysis: where each cue fails, and whether Σ knows", "",
             f"Fusion models of the run in `{work}`, {budget['eval_count']} frames per setup at {budget['eval_height']} "
             "rows. A.Rel per depth bin for D / D_F / D_Y. 'Σ picks' = share of pixels (where the two cues' errors "
             "differ by over 5% of the depth) on which the cue with the lower Σ has the lower error; 'D_F better' = "
             "share of those pixels where the focal cue is the better one. ρ = rank correlation of Σ with |error|.", "",
             "| train → test | " + " | ".join(f"{lo:g}-{hi:g} m" for lo, hi in zip(DEPTH_BINS_M[:-1], DEPTH_BINS_M[1:]))
             + " | Σ picks | D_F better | ρ_F | ρ_Y |", "|---|" + "---|" * (len(DEPTH_BINS_M) + 3)]
    for r in rows:
        cells = [f"{b['fused']:.2f} / {b['focal']:.2f} / {b['vertical']:.2f}" if b["pixels"] else "" for b in r["bins"]]
        lines.append(f"| {r['train']} → {r['test']} | " + " | ".join(cells) + f" | {r['sigma_picks_better_cue']:.2f} | "
                     f"{r['focal_better_share']:.2f} | {r['sigma_error_rank_corr_focal']:.2f} | "
                     f"{r['sigma_error_rank_corr_vertical']:.2f} |")
    out.mkdir(parents=True, exist_ok=True)
    (out / "cross_camera_analysis.json").write_text(json.dumps({"commit": head_commit(short=False), "work": str(work), "rows": rows}, indent=2))
    (out / "cross_camera_analysis.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'cross_camera_analysis.md'}")


def markdown(report: dict) -> str:
    reps = sorted({r["representation"] for r in report["runs"]}, key=REPRESENTATIONS.index)
    lines = [f"# Cross-camera benchmark{' (quick)' if report['quick'] else ''}", "",
             f"Commit `{report['commit']}`, {report['wall_time_s'] / 60:.1f} min, budget {report['budget']}, "
             f"backbone {report['backbone']['backbone']}. Synthetic world; each model trained on one setup, "
             "evaluated zero-shot on all five at "
             f"{report['budget'].get('eval_height') or 'native'} rows. Cells: A.Rel / RMS / δ1 of the fused output.", ""]
    for train_preset in dict.fromkeys(r["train"] for r in report["runs"]):
        lines += [f"## Trained on {train_preset}", "", "| test | " + " | ".join(reps) + " |",
                  "|---|" + "---|" * len(reps)]
        for test in PRESETS:
            cells = []
            for rep in reps:
                r = next((r for r in report["runs"] if r["train"] == train_preset and r["test"] == test
                          and r["representation"] == rep), None)
                cells.append(f"{r['abs_rel']:.3f} / {r['rmse']:.2f} / {r['a1']:.3f}" if r else "")
            lines.append(f"| {test}{' (in-domain)' if test == train_preset else ''} | " + " | ".join(cells) + " |")
        lines.append("")
    if report["resolution"]:
        lines += ["## Resolution adaptivity (fusion, in-domain)", "", "| train | inference height | A.Rel |", "|---|---|---|"]
        lines += [f"| {r['train']} | {r['inference_height']} | {r['abs_rel']:.3f} |" for r in report["resolution"]]
        lines.append("")
    if report["calibration_noise"]:
        lines += ["## Calibration sensitivity (in-domain, noise on h and θ at test time)", "",
                  "| train | representation | σ_h (m) | σ_θ (°) | A.Rel |", "|---|---|---|---|---|"]
        lines += [f"| {r['train']} | {r['representation']} | {r['sigma_h_m']} | {r['sigma_pitch_deg']} | {r['abs_rel']:.3f} |"
                  for r in report["calibration_noise"]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""What each training choice of the bundled model buys: short fine-tunes of the same recipe with one choice
changed, scored on real validation frames; writes docs/results/ablations.{md,json}.

    python bench/ablations.py --steps 200            # every variant (~6 min each on the 2-core CPU)
    python bench/ablations.py --steps 200 --only full,no_synthetic

Each variant starts from the same checkpoint (the base config's ``init``) with the same seed and steps, so the
differences come from the choice alone (and the noise of a short run: compare differences against the spread
between heights). Scored on kitti_raw_later, kitti_depth_gt and ddad_scene_01 at 192 rows (see real_accuracy.py).
"""
from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
import time
from pathlib import Path

import yaml

from real_accuracy import REPO, score, validation_sets

from gvdepth_core.train import TrainConfig, train

BASE_CONFIG = REPO / "configs" / "gvdepth_lite0_kitti_real.yaml"

def synthetic_share(config: dict, per_real: float) -> dict:
    """The config with its synthetic weights scaled so that ``per_real`` synthetic samples are drawn per real one."""
    weight = (lambda d: float(d.get("weight", 1.0)))
    real = sum(weight(d) for d in config["data"] if d["format"] != "synthetic")
    synthetic = sum(weight(d) for d in config["data"] if d["format"] == "synthetic")
    scale = per_real * real / synthetic
    return {**config, "data": [{**d, "weight": weight(d) * scale} if d["format"] == "synthetic" else d
                               for d in config["data"]]}


#: Each variant: what it changes, and the change applied to the base config (a function of a config dict).
VARIANTS = {
    "full": ("the bundled model's recipe", lambda c: c),
    "no_synthetic": ("real frames only (no synthetic mix)",
                     lambda c: {**c, "data": [d for d in c["data"] if d["format"] != "synthetic"]}),
    "synthetic_5x": ("five synthetic frames per real one", lambda c: synthetic_share(c, 5.0)),
    "no_photometric": ("no photometric augmentation", lambda c: {**c, "photometric": None}),
    "no_flip": ("no horizontal flips", lambda c: {**c, "flip": False}),
    "encoder_lr_1": ("encoder at the full learning rate (scale 1.0, not 0.5)", lambda c: {**c, "encoder_lr_scale": 1.0}),
    "absolute_cy": ("the absolute C_Y sigmoid instead of the relative offset",
                    lambda c: {**c, "model": {**c.get("model", {}), "vertical_row": "absolute"}}),
    "narrow_band": ("the old band: 96-160 rows, crops 0.6-1.0", lambda c: {**c, "height_range": [96, 160],
                                                                           "crop_range": [0.6, 1.0]}),
}
SETS = ("kitti_raw_later", "kitti_depth_gt", "ddad_scene_01")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--only", help="comma list of variants (default: all)")
    parser.add_argument("--height", default="192")
    parser.add_argument("--work", default=str(REPO / "out" / "ablations"))
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "ablations"))
    args = parser.parse_args(argv)
    names = args.only.split(",") if args.only else list(VARIANTS)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        parser.error(f"unknown variants {unknown}; known: {', '.join(VARIANTS)}")
    base = yaml.safe_load(BASE_CONFIG.read_text())
    if not (REPO / base["init"]).is_file():
        parser.error(f"the recipe's init {base['init']} is missing: run `make init-model` first")
    sets = [s for s in validation_sets(1) if s.name in SETS]
    datasets = {s.name: s.build() for s in sets}
    out_json = Path(args.out).with_suffix(".json")
    results = json.loads(out_json.read_text())["variants"] if out_json.is_file() else {}
    for name in names:
        describe, change = VARIANTS[name]
        cfg = change(copy.deepcopy(base))
        cfg.update(steps=args.steps, out_dir=str(Path(args.work) / name), checkpoint_every=args.steps)
        start = time.monotonic()
        print(f"== {name}: {describe} ({args.steps} steps)", flush=True)
        result = train(TrainConfig.from_dict(cfg), progress=True)
        minutes = (time.monotonic() - start) / 60
        rows = {s.name: score(result.checkpoint, s, args.height, 2, datasets[s.name]) for s in sets}
        results[name] = {"describe": describe, "steps": args.steps, "train_minutes": minutes,
                         **{k: {c: r[c] for c in ("fused", "focal", "vertical")} | {"ground": r["ground"]}
                            for k, r in rows.items()}}
        write(results, base, args)  # after every variant, so an interrupted run keeps what it measured
    return 0


def write(results: dict, base: dict, args: argparse.Namespace) -> None:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"commit": commit, "base_config": str(BASE_CONFIG.relative_to(REPO)),
                                                    "height": args.height, "variants": results}, indent=1, default=float))
    full = results.get("full")
    lines = ["# Ablations", "",
             f"`python bench/ablations.py --steps {args.steps}` at commit {commit}: each variant fine-tunes "
             f"`{base.get('init')}` for {args.steps} steps with the recipe of `{BASE_CONFIG.relative_to(REPO)}` and one "
             f"choice changed (same seed), scored at {args.height} rows on frames no variant trained on. Fused A.Rel "
             "(vertical A.Rel) per set; Δ is the variant's fused A.Rel minus `full`'s, averaged over the three sets: "
             "positive means the recipe's choice is better by that much, negative that the variant is.", "",
             "| variant | what changes | " + " | ".join(SETS) + " | Δ vs full | ground: vertical / analytic (KITTI later) |",
             "|---|---|" + "---|" * len(SETS) + "---|---|"]
    for name, r in results.items():
        cells = [f"{r[s]['fused']['abs_rel']:.3f} ({r[s]['vertical']['abs_rel']:.3f})" if s in r else "-" for s in SETS]
        delta = ""
        if full and name != "full":
            diffs = [r[s]["fused"]["abs_rel"] - full[s]["fused"]["abs_rel"] for s in SETS if s in r and s in full]
            delta = f"{sum(diffs) / len(diffs):+.3f}"
        g = r.get("kitti_raw_later", {}).get("ground", {})
        ground = f"{g['vertical']:.3f} / {g['analytic']:.3f}" if g.get("frames") else "-"
        lines.append(f"| {name} | {r['describe']} | " + " | ".join(cells) + f" | {delta} | {ground} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())

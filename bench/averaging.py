#!/usr/bin/env python3
"""What averaging a run's last checkpoints buys: the newest checkpoint alone against the mean of the last k
(`gvdepth average`), scored on the held-out real sets and the training fit; writes
docs/results/weight_averaging.{md,json}.

    python bench/averaging.py out/train/step*.pt --windows 1,3,5 [--baseline gvdepth_core/models/gvdepth_lite0_kitti.pt]

Scored as `bench/ablations.py` scores (192 rows, fused A.Rel per region, the city drive's photometric error and
TAE): held-out kitti_city_later (frames 90-109), kitti_raw_later (60-76), kitti_depth_gt, ddad_scene_01; the fit
on train:kitti_city_0-89.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ablations import VIDEO_COLUMNS, summarise
from provenance import head_commit
from real_accuracy import REPO, score, validation_sets

from gvdepth_core.inference.checkpoint import BUNDLED_CHECKPOINT, read_checkpoint
from gvdepth_core.training.averaging import write_average

HELD_OUT = ("kitti_city_later", "kitti_raw_later", "kitti_depth_gt", "ddad_scene_01")
TRAINING = ("train:kitti_city_0-89",)


def step_of(path: Path) -> int:
    return int((read_checkpoint(path).get("extra") or {}).get("step", -1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="*", help="checkpoints of one run (kept copies, any order)")
    parser.add_argument("--windows", default="1,3,5", help="average the last k checkpoints, for each k (1: the "
                                                           "newest alone; default: %(default)s)")
    parser.add_argument("--baseline", default=str(BUNDLED_CHECKPOINT), help="a row to compare with ('none': no row)")
    parser.add_argument("--height", default="192")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--work", default=str(REPO / "out" / "averaging"))
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "weight_averaging"))
    parser.add_argument("--table-only", action="store_true", help="rewrite the markdown from the stored JSON and notes")
    args = parser.parse_args(argv)
    if args.table_only:
        stored = json.loads(Path(args.out).with_suffix(".json").read_text())
        names = list(next(iter(stored["candidates"].values())))
        write(stored["candidates"], args, names, stored["commit"])
        return 0
    if not args.checkpoints:
        parser.error("give the run's checkpoints (or --table-only)")
    paths = sorted((Path(p) for p in args.checkpoints), key=step_of)
    steps = [step_of(p) for p in paths]
    windows = sorted({int(k) for k in args.windows.split(",")})
    if not windows or windows[0] < 1 or windows[-1] > len(paths):
        parser.error(f"--windows must be between 1 and the {len(paths)} checkpoints given, got {args.windows}")
    candidates: dict[str, tuple[Path, str]] = {}
    if args.baseline != "none":
        candidates["baseline"] = (Path(args.baseline), f"`{Path(args.baseline).name}`")
    work = Path(args.work)
    for k in windows:
        if k == 1:
            candidates["newest"] = (paths[-1], f"step {steps[-1]} alone")
        else:
            out = write_average(paths[-k:], work / f"last{k}.pt")
            candidates[f"mean_last_{k}"] = (out, f"mean of steps {', '.join(map(str, steps[-k:]))}")
    sets = [s for s in validation_sets(1) if s.name in HELD_OUT + TRAINING]
    datasets = {s.name: s.build() for s in sets}
    results = {}
    for name, (path, describe) in candidates.items():
        print(f"== {name}: {describe}", flush=True)
        results[name] = {"describe": describe, **{s.name: summarise(score(path, s, args.height, args.threads,
                                                                            datasets[s.name])) for s in sets}}
    write(results, args, [s.name for s in sets])
    return 0


def write(results: dict, args: argparse.Namespace, names: list[str], commit: str | None = None) -> None:
    commit = commit or head_commit()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"commit": commit, "height": args.height, "candidates": results},
                                                   indent=1, default=float))
    held_out = [s for s in HELD_OUT if s in names]
    training = [s for s in TRAINING if s in names]
    f = (lambda x: f"{x:.3f}")
    lines = ["# Weight averaging", "",
             f"`python bench/averaging.py` at commit {commit} ({time.strftime('%Y-%m-%d')}): a run's newest checkpoint "
             "against the mean of its last k (`gvdepth average`), scored at "
             f"{args.height} rows. Fused A.Rel all / obstacles / near obstacles, and the ground (fused / analytic), "
             "pixels pooled per region; held-out frames only, then the fit on the run's own training frames. "
             f"Video ({held_out[0] if held_out else '-'}): photometric error whole image / above the LiDAR's top row, TAE.", "",
             "| candidate | what | " + " | ".join(f"{s}: all / obstacles / near; ground" for s in held_out)
             + " | photometric all / above LiDAR / TAE | " + " | ".join(f"fit {s}: all / obstacles" for s in training) + " |",
             "|---|---|" + "---|" * (len(held_out) + 1 + len(training))]
    for name, r in results.items():
        cells = [f"{f(r[s]['fused'])} / {f(r[s]['obstacles_fused'])} / {f(r[s]['near_obstacles_fused'])}; "
                 f"{f(r[s]['ground_fused'])} / {f(r[s]['ground_analytic'])}" for s in held_out]
        video = r.get(held_out[0], {}) if held_out else {}
        cells.append(" / ".join(f"{video[k]:.4f}" if k in video else "-" for k in VIDEO_COLUMNS))
        cells += [f"{f(r[s]['fused'])} / {f(r[s]['obstacles_fused'])}" for s in training]
        lines.append(f"| {name} | {r['describe']} | " + " | ".join(cells) + " |")
    notes = out.with_name(f"{out.name}_notes.txt")  # what the numbers mean, by hand, one note a line
    if notes.is_file():
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes.read_text().strip().splitlines()]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())

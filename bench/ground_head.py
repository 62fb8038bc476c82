#!/usr/bin/env python3
"""The ground where h and θ put it (issue 29): models with and without a ground head (configs/
gvdepth_lite0_ground_head.yaml), and the head's threshold, on the held-out real sets and the training frames; writes
docs/results/ground_head.{md,json}.

    python bench/ground_head.py --model v2=gvdepth_core/models/gvdepth_lite0_kitti.pt \\
        --model long_run=out/candidate/gvdepth_lite0_long_video.pt --model head=out/train_ground_head/last.pt \\
        --settings 0.9:0.1,0.9:0.2,0.9:inf --notes docs/results/ground_head_notes.txt
    python bench/ground_head.py --model joint=runs/gvdepth_lite0_stereo_long/state.pt --add   # one more row

Per set at 192 rows: fused A.Rel overall, on obstacles and near obstacles, on the ground (against the analytic h/θ
depth beside it), and how many GT ground and obstacle pixels get the analytic ground depth (the fused depth within
0.2% of it: what the head snaps, and what a fusion that trusts the vertical cue gives). A setting
``THRESHOLD:AGREEMENT`` (the head's probability, and how near the fused depth must already be to the analytic one;
``inf``: no such check) applies to a model with a ground head only (the others are scored once).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from provenance import head_commit
from real_accuracy import REPO, region, rewrite_stored, score, validation_sets

from gvdepth_core.inference.checkpoint import load_checkpoint
from gvdepth_core.model import network
from gvdepth_core.evaluation.scoring import RegionSplit, hidden_returns, pixel_heights

SETS = ("kitti_city_later", "kitti_raw_later", "kitti_depth_gt", "ddad_scene_01")
FIT = ("train:kitti_city_0-89", "train:kitti_raw_0-54")
#: the fused depth within this of the analytic ground depth counts as "given the analytic depth" (the depth map is
#: upsampled from the network's rows, so an exact snap is not exactly the analytic depth of the image's row)
SNAP_TOLERANCE = 0.002


class AnalyticShare:
    """Per region, the GT pixels whose fused depth is the analytic ground depth of their row; and the ground's
    A.Rel without the returns the camera cannot see."""

    def __init__(self):
        self.counts = {"ground": [0, 0], "obstacles": [0, 0]}
        # the ground without the returns the camera cannot see (scoring.hidden_returns): A.Rel sums and counts
        self.screened = {"fused": 0.0, "analytic": 0.0, "seen": 0, "ground": 0}
        self.split = RegionSplit()

    def __call__(self, sample, pred, mask) -> None:
        index = np.flatnonzero(mask)
        gt = sample.depth.reshape(-1)[index]
        regions = self.split.split(pixel_heights(index, gt, sample.camera), gt)
        rows = index // sample.camera.width
        analytic = sample.camera.ground_depth(np.arange(sample.camera.height))[rows]
        fused = pred.depth.reshape(-1)[index]
        with np.errstate(invalid="ignore", divide="ignore"):
            snapped = np.abs(fused / analytic - 1.0) < SNAP_TOLERANCE
        for name in self.counts:
            self.counts[name][0] += int((snapped & regions[name]).sum())
            self.counts[name][1] += int(regions[name].sum())
        ground = regions["ground"] & np.isfinite(fused)
        seen = ground & ~hidden_returns(sample.depth).reshape(-1)[index]
        self.screened["fused"] += float((np.abs(fused[seen] - gt[seen]) / gt[seen]).sum())
        self.screened["analytic"] += float((np.abs(analytic[seen] - gt[seen]) / gt[seen]).sum())
        self.screened["seen"] += int(seen.sum())
        self.screened["ground"] += int(ground.sum())

    def summary(self) -> dict[str, float]:
        shares = {name: taken / total if total else float("nan") for name, (taken, total) in self.counts.items()}
        seen, ground = self.screened["seen"], self.screened["ground"]
        return {**shares, "ground_seen": self.screened["fused"] / seen if seen else float("nan"),
                "analytic_seen": self.screened["analytic"] / seen if seen else float("nan"),
                "ground_hidden": 1.0 - seen / ground if ground else float("nan")}


def row(result: dict, share: dict) -> dict:
    return {"fused": result["fused"]["abs_rel"], "obstacles": region(result, "obstacles", "fused"),
            "near": region(result, "near_obstacles", "fused"), "ground": region(result, "ground", "fused"),
            "ground_vertical": region(result, "ground", "vertical"), "analytic": region(result, "ground", "analytic"),
            "ground_snapped": share["ground"], "obstacles_snapped": share["obstacles"],
            "ground_seen": share["ground_seen"], "analytic_seen": share["analytic_seen"],
            "ground_hidden": share["ground_hidden"],
            "sky": result["sky"].get("published_fused", float("nan"))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", action="append", required=True, metavar="NAME=PATH")
    parser.add_argument("--settings", default=f"{network.GROUND_HEAD_THRESHOLD}:{network.GROUND_HEAD_AGREEMENT}")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--notes", help="a text file of notes to add (one a line)")
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "ground_head"))
    parser.add_argument("--table-only", action="store_true", help="rewrite the markdown from the stored JSON and notes")
    parser.add_argument("--add", action="store_true", help="add these models' rows to the stored JSON's (the others kept)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    if args.table_only:
        rewrite_stored(parser, out, args.notes, markdown)
        return 0
    models = dict(m.split("=", 1) for m in args.model)
    settings = [tuple(float(x) for x in pair.split(":")) for pair in args.settings.split(",")]
    sets = [s for s in validation_sets(1) if s.name in SETS + FIT]
    datasets = {s.name: s.build() for s in sets}
    results: dict[str, dict] = {}
    default = network.GROUND_HEAD_THRESHOLD, network.GROUND_HEAD_AGREEMENT
    for name, path in models.items():
        has_head = load_checkpoint(path).ground_head is not None
        for setting in (settings if has_head else [None]):
            key = name if setting is None else f"{name} (p ≥ {setting[0]:g}, within {setting[1]:g})"
            network.GROUND_HEAD_THRESHOLD, network.GROUND_HEAD_AGREEMENT = setting or default
            started = time.monotonic()
            results[key] = {"checkpoint": path, "setting": setting}
            for vset in sets:
                share = AnalyticShare()
                results[key][vset.name] = row(score(Path(path), vset, "192", args.threads, datasets[vset.name],
                                                    also=share), share.summary())
            print(f"{key}: {time.monotonic() - started:.0f} s", flush=True)
    network.GROUND_HEAD_THRESHOLD, network.GROUND_HEAD_AGREEMENT = default
    commit = head_commit()
    for row_of_model in results.values():  # each row says where it was measured
        row_of_model["commit"] = commit
    if args.add and out.with_suffix(".json").is_file():
        stored = json.loads(out.with_suffix(".json").read_text())
        for row_of_model in stored["models"].values():
            row_of_model.setdefault("commit", stored["commit"])
        results = {**stored["models"], **results}
    report = {"commit": commit, "date": time.strftime("%Y-%m-%d"), "models": results,
              "notes": Path(args.notes).read_text().strip().splitlines() if args.notes else []}
    out.with_suffix(".json").write_text(json.dumps(report, indent=1, default=float))
    out.with_suffix(".md").write_text(markdown(report))
    print(markdown(report))
    return 0


def seen_ground(r: dict) -> str:
    """The ground cell without the returns the camera cannot see ('-' for rows scored before it was measured)."""
    if "ground_seen" not in r:
        return "-"
    return f"{r['ground_seen']:.3f} / {r['analytic_seen']:.3f} ({r['ground_hidden']:.1%})"


def markdown(report: dict) -> str:
    f = (lambda x: f"{x:.3f}")
    lines = ["# The ground where h and θ put it: a ground head", "",
             f"`python bench/ground_head.py` at commit {report['commit']} ({report['date']}), 192 rows, fused A.Rel, "
             "pixels pooled per region (ground: GT within 0.15 m of the h/θ plane; obstacles: 0.3 m or more above it and "
             "nearer than 40 m; near: nearer than 20 m). Snapped: the share of the region's GT pixels whose fused depth is "
             f"the analytic ground depth of their row (within {SNAP_TOLERANCE:.1%}). Seen ground: the ground pixels "
             "without the LiDAR returns the camera cannot see (a return 15% nearer within 4 px, at or above the "
             "pixel's row: road seen over a car's roof; scoring.hidden_returns), fused and analytic A.Rel there and "
             "the share of ground pixels left out. None of the held-out frames was "
             "trained on by any model; the fit rows are training frames of the long run (v2 never saw the city drive).",
             "", "| model (commit) | set | all | obstacles | near | ground: fused / vertical / analytic | ground / analytic | "
             "seen ground: fused / analytic (hidden) | snapped: ground / obstacles | real sky published |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for key, result in report["models"].items():
        for name in SETS + FIT:
            r = result.get(name)
            if not r:
                continue
            lines.append(f"| {key} ({result.get('commit') or report['commit']}) | {name} | {f(r['fused'])} | {f(r['obstacles'])} | {f(r['near'])} | "
                         f"{f(r['ground'])} / {f(r['ground_vertical'])} / {f(r['analytic'])} | "
                         f"{r['ground'] / r['analytic']:.2f}× | {seen_ground(r)} | "
                         f"{r['ground_snapped']:.0%} / {r['obstacles_snapped']:.1%} | "
                         f"{r['sky']:.0%} |")
    if report.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in report["notes"]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())

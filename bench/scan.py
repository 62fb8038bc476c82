#!/usr/bin/env python3
"""The obstacle scan (`obstacle_scan`): its cost per frame at each pixel stride, and its accuracy against the same scan
built from the LiDAR on the held-out frames of the two KITTI drives, at each stride; writes docs/results/scan.{md,json}.

    python bench/scan.py [--checkpoint PATH] [--repeats 30]

Cost: median of ``--repeats`` calls on one KITTI frame's published depth (1242x375), interleaved across strides.
Accuracy: bearings with a LiDAR obstacle nearer than 20 m (0.2-2 m above the h/θ plane), range A.Rel, the share
missed (more than 1.5x too far or none) and phantom obstacles, the published depth at the model's σ/D gate.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from provenance import REPO, head_commit, write_report

from gvdepth_core.inference.checkpoint import BUNDLED_CHECKPOINT
from gvdepth_core.data.base import FrameRange
from gvdepth_core.data.kitti import KittiRaw
from gvdepth_core.inference.predictor import Predictor
from gvdepth_core.inference.scan import ScanConfig, ScanTally, obstacle_scan, score_scan

RAW = REPO.parent / "shared" / "data" / "kitti_raw" / "2011_09_26"
#: the held-out stretches (later than every training frame of the long run and of v2)
SETS = {"sfnd 60-76": (RAW / "2011_09_26_drive_sfnd_sync", 60, 76), "city 90-109": (RAW / "2011_09_26_drive_0005_sync", 90, 109)}
STRIDES = (1, 2, 3)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(BUNDLED_CHECKPOINT))
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "scan"))
    args = parser.parse_args(argv)
    from tqdm import tqdm

    predictor = Predictor(args.checkpoint, threads=2, warn=lambda _: None)
    gate = predictor.recommended_gate
    config = ScanConfig()
    tallies = {stride: ScanTally() for stride in STRIDES}
    timing_depth = timing_camera = None
    per_set = {}
    for name, (drive, first, last) in SETS.items():
        if not drive.exists():
            continue
        set_tallies = {stride: ScanTally() for stride in STRIDES}
        for sample in tqdm(FrameRange(KittiRaw(drive), first, last), desc=name, unit="frame"):
            pred = predictor.predict(sample.image, sample.camera)
            published = pred.network_gated_depth(gate or 0.0)  # what the node reads: the network's resolution
            reference = obstacle_scan(sample.depth, sample.camera, config)
            for stride in STRIDES:
                score = score_scan(obstacle_scan(published, pred.network_camera, config, stride), reference)
                set_tallies[stride].add(score)
                tallies[stride].add(score)
            if timing_depth is None:
                timing_depth, timing_camera = published, pred.network_camera
        per_set[name] = {stride: t.summary() for stride, t in set_tallies.items()}
    if timing_depth is None:
        print("no KITTI raw drive under ../shared/data: nothing to measure")
        return 1
    times = {stride: [] for stride in STRIDES}
    for _ in range(args.repeats):
        for stride in STRIDES:
            start = time.perf_counter()
            obstacle_scan(timing_depth, timing_camera, config, stride)
            times[stride].append((time.perf_counter() - start) * 1000)
    rows = [{"stride": stride, "ms_median": float(np.median(times[stride])), **tallies[stride].summary()}
            for stride in STRIDES]
    commit = head_commit()
    report = {"checkpoint": str(args.checkpoint), "commit": commit, "date": time.strftime("%Y-%m-%d"), "gate": gate,
              "config": config.__dict__, "rows": rows, "per_set": per_set}
    lines = ["# The obstacle scan: cost and accuracy", "",
             f"Made by `python bench/scan.py` at commit {commit} ({report['date']}), model `{Path(args.checkpoint).name}` "
             f"at its default height and σ/D gate ({gate}); heights {config.min_height_m}-{config.max_height_m} m, "
             f"{np.degrees(config.angle_increment_rad):.2f}° bearings, to {config.range_max_m:g} m. Frames: "
             + ", ".join(f"{n} ({last - first + 1} frames)" for n, (_, first, last) in SETS.items())
             + ", none trained on. The scan reads the published depth at the network's resolution "
             f"({timing_camera.width}×{timing_camera.height} for a KITTI frame at 192 rows), as the node does. Cost: median "
             f"of {args.repeats} interleaved calls on one frame (numpy, one thread).", "",
             "| stride (`scan_stride`) | ms per frame | near bearings | range A.Rel | missed | phantoms |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['stride']} | {r['ms_median']:.2f} | {r['near_bearings']} | {r['abs_rel']:.3f} | "
              f"{r['missed_share']:.1%} | {r['phantom_share']:.1%} |" for r in rows]
    lines += ["", "Per set (stride 1, the node's default):", "", "| set | near bearings | range A.Rel | missed | phantoms |",
              "|---|---|---|---|---|"]
    lines += [f"| {n} | {t[1]['near_bearings']} | {t[1]['abs_rel']:.3f} | {t[1]['missed_share']:.1%} | "
              f"{t[1]['phantom_share']:.1%} |" for n, t in per_set.items()]
    write_report(args.out, report, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

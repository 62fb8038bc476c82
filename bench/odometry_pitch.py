#!/usr/bin/env python3
"""What per-frame pitch from odometry buys: a pitch-jittered synthetic drive replayed with and without
``--odom-topic``; writes docs/results/odometry_pitch.{md,json}.

    python bench/odometry_pitch.py [--checkpoint C] [--frames 24] [--oscillation-deg 1.5]

The bag is the sample bag's world (KITTI-like, 64-beam LiDAR, /odom) with a stronger pitch oscillation (braking
and bumps) and jitter; every frame is rendered at the pitch /odom reports. Without odometry the replay assumes
the static pitch of the preset, as a node without use_odometry_pitch would.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

from provenance import REPO, head_commit

from gvdepth_core.inference.checkpoint import bundled_checkpoint
from gvdepth_core.data.synthetic import PRESETS, SyntheticWorld
from gvdepth_core.inference.predictor import Predictor
from gvdepth_ros.bags.convert import write_samples
from gvdepth_ros.bags.replay import Replay, ReplayOptions


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(bundled_checkpoint()))
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--oscillation-deg", type=float, default=1.5)
    parser.add_argument("--jitter-deg", type=float, default=0.3)
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "odometry_pitch"))
    args = parser.parse_args(argv)
    world = SyntheticWorld("kitti", args.frames, width=args.width, seed=77, lidar=True, pitch_jitter_deg=args.jitter_deg,
                           pitch_oscillation_deg=args.oscillation_deg, oscillation_period_s=1.2)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "pitch"
        write_samples(world, bag, "mcap", pitch_change=world.pitch_change)
        for name, odom in (("static pitch", None), ("odometry pitch", "/odom")):
            options = ReplayOptions(odom_topic=odom, height_m=PRESETS["kitti"].height_m,
                                    pitch_rad=math.radians(PRESETS["kitti"].pitch_deg))
            predictor = Predictor(args.checkpoint, threads=2)
            summary = Replay([bag], predictor, options).run().summary()
            rows[name] = {cue: summary["metrics"][cue] for cue in ("fused", "focal", "vertical")}
            rows[name]["frames"] = summary["frames_scored"]
    commit = head_commit()
    pitches = [math.degrees(world.pitch_change(i)) for i in range(args.frames)]
    lines = ["# What odometry pitch buys", "",
             f"`python bench/odometry_pitch.py` at commit {commit}, `{Path(args.checkpoint).name}` at its default height: "
             f"{args.frames} synthetic KITTI-like frames ({args.width} px wide) whose pitch swings ±{args.oscillation_deg}° "
             f"(1.2 s period) plus {args.jitter_deg}° jitter (per-frame change {min(pitches):+.2f}° to {max(pitches):+.2f}°), "
             "scored against the 64-beam LiDAR. A.Rel / δ1:", "",
             "| pitch | frames | fused | focal | vertical |", "|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['frames']} | " + " | ".join(f"{r[c]['abs_rel']:.3f} / {r[c]['a1']:.3f}"
                                                         for c in ("fused", "focal", "vertical")) + " |")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"commit": commit, "args": vars(args), "results": rows}, indent=1))
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

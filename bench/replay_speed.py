#!/usr/bin/env python3
"""Replay throughput against the bare predictor, side by side in one run (medians of several runs).

Converts N synthetic frames to a bag, then times (a) Predictor.predict alone on the same frames, and
(b) a full replay (bag reading, pairing, prediction, LiDAR projection, scoring). Prints a table, writes JSON.

    python bench/replay_speed.py --json out/replay_speed.json [--frames 12 --repeats 5 --threads 1]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gvdepth_core.inference.checkpoint import bundled_checkpoint, save_checkpoint
from gvdepth_core.model import build_model
from gvdepth_core.inference.predictor import Predictor
from gvdepth_ros.bags.io import BagReader
from gvdepth_ros.bags.replay import Replay, ReplayOptions
from gvdepth_ros.bags.sample import write_sample_bag
from gvdepth_ros.conversions import camera_from_camera_info, image_to_array


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint")
    parser.add_argument("--bag", help="default: a synthetic bag made for the run")
    parser.add_argument("--kitti", help="instead of --bag: a KITTI object folder, converted for the run")
    parser.add_argument("--frames", type=int, default=12, help="frames of the made bag (KITTI: 12 real frames, "
                                                                 "repeated with new stamps to reach it)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--backend", default="onnxruntime")
    parser.add_argument("--inference-height", type=int, default=0, help="0 = native (the synthetic bag is 126 rows)")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp())
    checkpoint = args.checkpoint or bundled_checkpoint() or save_checkpoint(tmp / "untrained.pt", build_model())
    if args.bag:
        bag = Path(args.bag)
    elif args.kitti:  # long drives amortise opening the bag; repeat the 12 real frames under new stamps
        from dataclasses import replace

        from gvdepth_core.data.kitti import KittiObject
        from gvdepth_ros.bags.convert import write_samples

        real = list(KittiObject(args.kitti))
        samples = (replace(real[i % len(real)], stamp_ns=(i + 1) * 100_000_000) for i in range(args.frames))
        bag = tmp / "kitti"
        write_samples(samples, bag, "mcap")
    else:
        bag = write_sample_bag(tmp / "bag", frames=args.frames)
    predictor = Predictor(checkpoint, backend=args.backend, threads=args.threads,
                          inference_height=args.inference_height)

    with BagReader([bag]) as reader:  # decode the frames once for the bare predictor
        infos = {}
        frames = []
        for item in reader.messages():
            if item.msgtype.endswith("CameraInfo"):
                infos[item.timestamp_ns] = item.message
            elif item.msgtype.endswith("/Image"):
                frames.append((item.timestamp_ns, image_to_array(item.message)))
    cams = {t: camera_from_camera_info(m, height_m=1.659, pitch_rad=-0.0116) for t, m in infos.items()}
    inputs = [(array, enc, cams[t]) for t, (array, enc) in frames if t in cams]
    predictor.predict(inputs[0][0], inputs[0][2], inputs[0][1])  # warm-up

    bare, full = [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        for array, enc, cam in inputs:
            predictor.predict(array, cam, enc).depth  # the depth map at the input resolution
        bare.append(len(inputs) / (time.perf_counter() - start))
        start = time.perf_counter()
        summary = Replay([bag], predictor, ReplayOptions(pitch_rad=-0.0116, height_m=1.659)).run().summary()
        full.append(summary["frames_total"] / (time.perf_counter() - start))
    report = {"bag": str(args.bag or (f"kitti:{args.kitti}" if args.kitti else "synthetic")), "frames": len(inputs),
              "repeats": args.repeats, "threads": args.threads, "backend": args.backend,
              "bare_predictor_fps": float(np.median(bare)), "replay_fps": float(np.median(full)),
              # each repeat times both paths back to back; the median of the per-repeat ratios is robust to
              # the slow phases this shared machine has
              "ratio": float(np.median(np.array(full) / np.array(bare))), "ratios": list(np.array(full) / np.array(bare)),
              "frames_scored": summary["frames_scored"]}
    print("| path | frames/s (median of %d) |" % args.repeats)
    print("|---|---|")
    print(f"| bare predictor | {report['bare_predictor_fps']:.1f} |")
    print(f"| replay (read, pair, predict, project, score) | {report['replay_fps']:.1f} |")
    print(f"replay / bare = {report['ratio']:.2f}, median of the per-repeat ratios "
          f"{', '.join(f'{r:.2f}' for r in report['ratios'])} (target >= 0.8)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

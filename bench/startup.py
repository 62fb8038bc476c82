#!/usr/bin/env python3
"""Start-up: how long until a worker holds its Predictor, first and second start, in process and on Ray.

Each run is the user's command in a fresh process, timed by the fleet's own clock (metrics.json ``fleet``):

- ``make demo``'s replay (the sample bag, in process) with an empty ONNX graph cache, then again with the cache
  the first run filled: "worker ready" (imports, the checkpoint, the exported graph or the cached one);
- the small fleet (8 bags of 8 frames, bench/fleet_replay.py's row) on 2 Ray workers of a local cluster: Ray's
  own start-up, then the workers ready after it (cache warm), against 1 in-process worker.

Medians over --rounds (the order alternates). Targets: second start ≤ 3 s, Ray workers ≤ 5 s after Ray.

    python bench/startup.py --json docs/results/startup.json --md docs/results/startup.md
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fleet_replay import REPO, small_fleet, small_fleet_lines, write_report

DEMO = ["replay", "bags/sample_synthetic", "--params", "params/kitti.yaml", "--odom-topic", "/odom"]


def demo_start(cache: Path, out: Path) -> float:
    """"worker ready" of the demo's replay with the ONNX graph cache at ``cache``."""
    env = {**os.environ, "GVDEPTH_CACHE_DIR": str(cache)}
    cmd = [sys.executable, "-m", "gvdepth_ros.cli", *DEMO, "--json", str(out)]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    return json.loads(out.read_text())["fleet"]["worker_start_s"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads per fleet worker (default 1)")
    parser.add_argument("--cache", default="out/bench_fleet", help="where the synthetic bags are kept")
    parser.add_argument("--json")
    parser.add_argument("--md")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp())
    first, second = [], []
    started = time.perf_counter()
    for r in range(args.rounds):
        cache = work / f"cache{r}"  # empty: the first start exports the graph, the second reuses it
        first.append(demo_start(cache, work / "demo.json"))
        second.append(demo_start(cache, work / "demo.json"))
        print(f"round {r + 1}: demo worker ready {first[-1]:.1f} s first, {second[-1]:.1f} s second", file=sys.stderr)
    small = small_fleet(Path(args.cache), args.rounds, args.threads, work)
    report = {"machine": f"{os.cpu_count()} cores", "rounds": args.rounds,
              "demo_worker_ready_s": {"first": statistics.median(first), "second": statistics.median(second),
                                      "first_runs": first, "second_runs": second},
              "small_fleet": small, "bench_wall_s": time.perf_counter() - started}
    demo = report["demo_worker_ready_s"]
    lines = ["# Start-up", "",
             f"`python bench/startup.py` ({args.rounds} rounds, medians; {os.cpu_count()} cores; bundled model, "
             "onnxruntime, each run a fresh process).", "",
             "| what | first start | second start (graph cached) | target |", "|---|---|---|---|",
             f"| `make demo`'s replay: worker ready (s) | {demo['first']:.1f} | {demo['second']:.1f} | ≤ 3 s second |",
             "", f"The small fleet ({small['bags']} bags of 8 frames, graph cached; per-frame results identical: "
             f"{small['per_frame_identical']}); target: Ray workers ready ≤ 5 s after Ray is up:", "",
             *small_fleet_lines(small)]
    write_report(lines, report, args.json, args.md)
    return 0


if __name__ == "__main__":
    sys.exit(main())

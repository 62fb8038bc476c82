#!/usr/bin/env python3
"""Fleet replay: 1 worker in-process against 2 Ray workers (each with the same intra-op threads), side by side.

Makes a fleet of synthetic bags of mixed lengths (the sample bag's world, cached under --cache), then per round,
alternating the order, times the user's command end to end in a fresh process (`gvdepth replay FLEET --json
...`: imports, Ray start-up, model load and ONNX export included):

- ``in-process``: ``--workers 1 --threads T``
- ``ray``: ``--workers 2 --threads T`` on a local cluster
- ``in-process, 2 threads``: the best single-process setting on this 2-core machine, for reference

The ratio is of medians over the rounds. Every configuration's per-frame results must equal the in-process
run's (checked). Memory: each Ray worker's peak resident memory on the fleet against a fleet 4x shorter (the first
quarter of each bag). Prints a table and writes JSON and markdown.

    python bench/fleet_replay.py --json docs/results/fleet_replay.json --md docs/results/fleet_replay.md
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: frames per bag (10 Hz: 16-48 s drives): mixed, so that whole-bag scheduling alone would leave a worker idle;
#: 2720 frames in all
LENGTHS = (160, 480, 240, 400, 200, 480, 320, 440)
#: the small fleet: 8 bags of 8 frames, where start-up is most of the wall time
SMALL_LENGTHS = (8,) * 8
EXTRA = ["--params", "params/kitti.yaml", "--odom-topic", "/odom"]


def make_fleet(cache: Path, lengths: tuple[int, ...]) -> list[Path]:
    """Bags of the first N frames of one rendered synthetic drive (the sample bag's world): rendering once
    keeps making the fleet to a couple of minutes."""
    from gvdepth_ros.bags.convert import write_samples
    from gvdepth_ros.bags.sample import sample_world

    bags = [cache / f"drive_{i:02d}_{n}f" for i, n in enumerate(lengths)]
    missing = [(bag, n) for bag, n in zip(bags, lengths) if not (bag / "metadata.yaml").is_file()]
    if missing:
        from tqdm import tqdm

        world = sample_world(max(n for _, n in missing))
        samples = [world[i] for i in tqdm(range(len(world)), desc="rendering the synthetic drive", file=sys.stderr)]
        for bag, n in missing:
            shutil.rmtree(bag, ignore_errors=True)
            write_samples(samples[:n], bag, "mcap", pitch_change=world.pitch_change)
    return bags


def replay(bags: list[Path], out: Path, workers: int, threads: int, extra: list[str]) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    # --json, not --out: the plots are the same work after either run and would only dilute the ratio
    cmd = [sys.executable, "-m", "gvdepth_ros.cli", "replay", *map(str, bags), "--workers", str(workers),
           "--threads", str(threads), "--json", str(out / "metrics.json"), *extra]
    start = time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    metrics = json.loads((out / "metrics.json").read_text())
    fleet = metrics["fleet"]
    return {"wall_s": wall, "frames": metrics["frames_total"], "frames_per_s": metrics["frames_total"] / wall,
            "ray_startup_s": fleet["ray_startup_s"], "worker_start_s": fleet["worker_start_s"],
            "fleet_wall_s": fleet["wall_s"], "peak_rss_mb_per_worker": fleet["peak_rss_mb_per_worker"],
            "shard_wall_s": fleet["shard_wall_s"], "shard_frames": fleet["shard_frames"],
            "per_frame": json.dumps(metrics["per_frame"], sort_keys=True, default=float),
            "final_line": done.stdout.strip().splitlines()[-1]}


def small_fleet(cache: Path, rounds: int, threads: int, work: Path) -> dict:
    """The small fleet on 1 in-process worker and on 2 Ray workers, rounds alternating the order: medians of the
    wall time, Ray's start-up and the workers' (after Ray is up)."""
    bags = make_fleet(cache, SMALL_LENGTHS)
    runs: dict[str, list[dict]] = {"in-process": [], "ray": []}
    for r in range(rounds):
        for name in (("in-process", "ray") if r % 2 == 0 else ("ray", "in-process")):
            runs[name].append(replay(bags, work / "small", 1 if name == "in-process" else 2, threads, EXTRA))
    med = lambda name, key: statistics.median(run[key] for run in runs[name])
    return {"bags": len(bags), "frames": sum(SMALL_LENGTHS), "rounds": rounds,
            "wall_s": {name: med(name, "wall_s") for name in runs},
            "worker_start_s": {name: med(name, "worker_start_s") for name in runs},
            "ray_startup_s": med("ray", "ray_startup_s"),
            "per_frame_identical": all(run["per_frame"] == runs["in-process"][0]["per_frame"]
                                       for rs in runs.values() for run in rs)}


def small_fleet_lines(small: dict) -> list[str]:
    """The small fleet's table."""
    return ["| configuration | wall (s) | Ray start-up (s) | workers ready after it (s) |", "|---|---|---|---|"] + [
        f"| {name} | {small['wall_s'][name]:.1f} | " + (f"{small['ray_startup_s']:.1f} | " if name == "ray" else "– | ")
        + f"{small['worker_start_s'][name]:.1f} |" for name in ("in-process", "ray")]


def write_report(lines: list[str], report: dict, json_path: str | None, md_path: str | None) -> None:
    """Print the markdown and write it and the JSON where asked."""
    text = "\n".join(lines) + "\n"
    print(text)
    for path, content in ((json_path, json.dumps(report, indent=2)), (md_path, text)):
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(content)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads of every worker (default 1)")
    parser.add_argument("--cache", default="out/bench_fleet", help="where the synthetic bags are kept")
    parser.add_argument("--scale", type=float, default=1.0, help="multiply the bag lengths (a quick run: 0.25)")
    parser.add_argument("--memory-times", type=int, default=4,
                        help="memory check: the fleet against one this many times shorter (its bags' first frames)")
    parser.add_argument("--json")
    parser.add_argument("--md")
    args = parser.parse_args(argv)
    cache = Path(args.cache)
    lengths = tuple(max(4, round(n * args.scale)) for n in LENGTHS)
    short_lengths = tuple(max(4, n // args.memory_times) for n in lengths)
    bags = make_fleet(cache, lengths)
    short_bags = make_fleet(cache, short_lengths)
    extra = EXTRA
    tmp = Path(tempfile.mkdtemp())
    configs = {"in-process": (1, args.threads), "ray": (2, args.threads), "in-process, 2 threads": (1, 2)}
    runs: dict[str, list[dict]] = {name: [] for name in configs}
    for r in range(args.rounds):
        order = list(configs) if r % 2 == 0 else [list(configs)[1], list(configs)[0], list(configs)[2]]
        for name in order:
            workers, threads = configs[name]
            result = replay(bags, tmp / "run", workers, threads, extra)
            runs[name].append(result)
            print(f"round {r + 1} {name}: {result['frames_per_s']:.2f} frames/s ({result['wall_s']:.1f} s)", file=sys.stderr)
    reference = runs["in-process"][0]["per_frame"]
    identical = all(run["per_frame"] == reference for rs in runs.values() for run in rs)

    def median(name: str, key: str) -> float:
        return statistics.median(run[key] for run in runs[name])
    rate = {name: median(name, "frames_per_s") for name in configs}
    ratios = [ray["frames_per_s"] / one["frames_per_s"] for ray, one in zip(runs["ray"], runs["in-process"])]

    short = replay(short_bags, tmp / "run_short", 2, args.threads, extra)
    small_rss = max(short["peak_rss_mb_per_worker"].values())
    big_rss = max(max(run["peak_rss_mb_per_worker"].values()) for run in runs["ray"])
    big = {"frames": sum(lengths)}
    shard_s = [s for run in runs["ray"] for s in run["shard_wall_s"]]
    shard_f = [f for run in runs["ray"] for f in run["shard_frames"]]
    per_shard = {"median_s": statistics.median(shard_s), "median_frames": statistics.median(shard_f),
                 "s_per_frame": sum(shard_s) / sum(shard_f)}
    report = {
        "machine": f"{os.cpu_count()} cores", "bags": len(bags), "lengths": list(lengths), "frames": sum(lengths),
        "threads_per_worker": args.threads, "rounds": args.rounds,
        "frames_per_s": rate, "ratio_ray_2_over_in_process_1": statistics.median(ratios), "ratios": ratios,
        "ratio_ray_2_over_in_process_2_threads": rate["ray"] / rate["in-process, 2 threads"],
        "ray_startup_s": median("ray", "ray_startup_s"), "ray_worker_start_s": median("ray", "worker_start_s"),
        "in_process_worker_start_s": median("in-process", "worker_start_s"),
        "wall_s": {name: median(name, "wall_s") for name in configs}, "per_shard": per_shard,
        "per_frame_identical": identical,
        "memory": {"short_fleet_frames": short["frames"], "short_peak_rss_mb": small_rss,
                   "fleet_frames": big["frames"], "peak_rss_mb": big_rss, "ratio": big_rss / small_rss,
                   "in_process_peak_rss_mb": max(max(run["peak_rss_mb_per_worker"].values())
                                                 for run in runs["in-process"])},
        "final_line_example": runs["ray"][-1]["final_line"],
        "small_fleet": small_fleet(cache, args.rounds, args.threads, tmp),
    }
    lines = [
        "# Fleet replay: 2 Ray workers against 1 in-process worker",
        "",
        f"{len(bags)} synthetic bags ({', '.join(map(str, lengths))} frames; {sum(lengths)} in all, KITTI-like "
        f"416x126 camera, LiDAR, /odom), bundled model at its default height, onnxruntime, {args.threads} intra-op "
        f"thread per worker; `gvdepth replay` end to end in a fresh process (imports, Ray start-up, model load "
        f"included), {args.rounds} rounds alternating the order, medians. Machine: {os.cpu_count()} cores.",
        "",
        "| configuration | frames/s | wall (s) |", "|---|---|---|",
        *[f"| {name} ({configs[name][0]} worker{'s' if configs[name][0] > 1 else ''}, {configs[name][1]} thread"
          f"{'s' if configs[name][1] > 1 else ''} each) | {rate[name]:.2f} | {report['wall_s'][name]:.1f} |" for name in configs],
        "",
        f"- Ray 2 workers / in-process 1 worker: **{report['ratio_ray_2_over_in_process_1']:.2f}x** (per round: "
        + ", ".join(f"{x:.2f}" for x in ratios) + "; target ≥ 1.6x)",
        f"- Ray 2 workers / in-process with 2 threads: {report['ratio_ray_2_over_in_process_2_threads']:.2f}x",
        f"- Ray's own start-up: {report['ray_startup_s']:.1f} s; then the workers' start-up (imports, model, ONNX "
        f"export, in parallel): {report['ray_worker_start_s']:.1f} s (in-process: {report['in_process_worker_start_s']:.1f} s)",
        f"- Per shard: median {per_shard['median_s']:.1f} s for {per_shard['median_frames']:.0f} frames "
        f"({per_shard['s_per_frame'] * 1e3:.0f} ms per frame on one worker with {args.threads} thread)",
        f"- Per-frame results identical across all configurations and rounds: {identical}",
        f"- Peak memory per Ray worker: {small_rss:.0f} MB on a fleet of {short['frames']} frames, {big_rss:.0f} MB on "
        f"the fleet of {big['frames']} ({report['memory']['ratio']:.2f}x; target within 10%); in-process: "
        f"{report['memory']['in_process_peak_rss_mb']:.0f} MB",
        f"- Final line: `{report['final_line_example']}`",
        "",
        f"The small fleet: {report['small_fleet']['bags']} bags of 8 frames, medians of {args.rounds} rounds "
        f"(per-frame results identical: {report['small_fleet']['per_frame_identical']}):",
        "",
        *small_fleet_lines(report["small_fleet"]),
    ]
    write_report(lines, report, args.json, args.md)
    shutil.rmtree(tmp, ignore_errors=True)
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())

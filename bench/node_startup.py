#!/usr/bin/env python3
"""The node's start-up: seconds from launching gvdepth_node to its first `depth` for a 10 Hz camera, and its memory
(RSS) then, with an empty graph cache (the first start exports the ONNX graph) and with the cache that start filled
(no torch, no timm); writes docs/results/node_startup.{md,json}.

    python bench/node_startup.py [--rounds 3]

The test peer (test/harness.py) is up before the node starts and sends a KITTI-sized frame every 0.1 s from then on,
so the time includes the process start, imports, the model, discovery and the first inference. Medians over the
warm rounds.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from provenance import REPO, head_commit

sys.path.insert(0, str(REPO / "test"))
from harness import NodeProcess, Peer, camera_info_message, image_message, next_domain_id  # noqa: E402

from gvdepth_core.geometry.camera import Camera  # noqa: E402
from gvdepth_ros.settings import SPECS  # noqa: E402


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    """A memory figure of /proc/PID/status (MB): VmRSS, or RssShmem (the DDS shared-memory segments it maps)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def one_start(cache: Path, timeout: float = 120.0) -> dict:
    domain = next_domain_id()
    peer = Peer(domain)
    image = np.random.default_rng(0).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    camera = Camera(721.5, 721.5, 609.6, 172.9, 1242, 375, 1.65, 0.0)
    import os

    os.environ["GVDEPTH_CACHE_DIR"] = str(cache)
    start = time.perf_counter()
    node = NodeProcess(domain)
    try:
        stamp, first = 1, None
        while time.perf_counter() - start < timeout:
            peer.send(image_message(image, "rgb8", stamp * 100_000_000), camera_info_message(camera, stamp * 100_000_000))
            stamp += 1
            time.sleep(0.1)
            if peer.count("depth"):
                first = peer.arrival["depth"][0] - start
                break
        if first is None:
            raise RuntimeError("no depth within the timeout; node output:\n" + node.output())
        at_first = rss_mb(node.process.pid)
        for _ in range(50):  # 5 s more at 10 Hz: the memory a running node settles at
            peer.send(image_message(image, "rgb8", stamp * 100_000_000), camera_info_message(camera, stamp * 100_000_000))
            stamp += 1
            time.sleep(0.1)
        return {"first_depth_s": first, "rss_mb": at_first, "rss_mb_after_5s": rss_mb(node.process.pid),
                "shmem_mb_after_5s": rss_mb(node.process.pid, "RssShmem")}
    finally:
        peer.close()
        node.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--conditions", default="on the 2-core machine with nothing else running",
                        help="how the machine was, for the report")
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "node_startup"))
    args = parser.parse_args(argv)
    cache = Path(tempfile.mkdtemp(prefix="gvdepth_cache_"))
    cold = one_start(cache)
    warm = [one_start(cache) for _ in range(args.rounds)]
    commit = head_commit()
    result = {"commit": commit, "date": time.strftime("%Y-%m-%d"), "cold": cold, "warm": warm,
              "warm_median": {k: statistics.median(r[k] for r in warm) for k in ("first_depth_s", "rss_mb",
                                                                                     "rss_mb_after_5s", "shmem_mb_after_5s")}}
    lines = ["# The node's start-up", "",
             f"Made by `python bench/node_startup.py` at commit {commit} ({result['date']}): the bundled model, the "
             f"node's defaults ({SPECS['backend'].default}, {SPECS['inference_workers'].default} workers of "
             f"{SPECS['threads'].default} thread), a 1242×375 frame sent every 0.1 s from the node's "
             "launch; seconds from the launch to the first `depth` received, and the node's RSS then and after 5 s more "
             "at 10 Hz.", "",
             "| start | first depth (s) | RSS at first depth / after 5 s (MB) | of which shared memory (DDS) |",
             "|---|---|---|---|",
             f"| first (empty graph cache: torch loads, the graph is exported) | {cold['first_depth_s']:.2f} | "
             f"{cold['rss_mb']:.0f} / {cold['rss_mb_after_5s']:.0f} | {cold['shmem_mb_after_5s']:.0f} |",
             f"| later (the cached graph: no torch, no timm), median of {len(warm)} | "
             f"{result['warm_median']['first_depth_s']:.2f} | {result['warm_median']['rss_mb']:.0f} / "
             f"{result['warm_median']['rss_mb_after_5s']:.0f} | {result['warm_median']['shmem_mb_after_5s']:.0f} |", "",
             f"Measured {args.conditions} (the issue's targets: first depth ≤ 3 s with the graph cached, RSS ≤ 500 MB).",
             ""]
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    out.with_suffix(".md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Node latency benchmark: real-size frames over DDS into gvdepth_node, timed against the bare predictor.

Publishes a 375x1242 frame (inference at 192 rows) from this process to the node in a subprocess, with every
output subscribed (points included), and measures end-to-end latency (publish -> `depth` received), output
rate and drops. The bare Predictor is timed in this process in the same run, with the node idle: back to
back, and at the latency phase's rate (idle between frames, as the node is; it runs a few % slower so).
Each round ends with an echo phase: an echo process (this script with --echo-domain, in a domain of its own)
stands in for the node and answers each image with a depth-sized 32FC1 image of zeros at once, serialized
as the node serializes depth. That is the DDS round trip of the two messages, a floor under the node's
end-to-end latency that no node code can remove; e2e minus echo is what the node itself adds.

    python bench/node_latency.py --json out/node_latency.json [--rate 10 --duration 30] [--threads 1] [--repeats 3]
    python bench/node_latency.py --soak 300 --json out/node_soak.json     # the node at its defaults, 10 Hz for 300 s

--soak: one long phase at --rate with every output subscribed and the node at its own defaults (backend, workers,
queue policy, QoS) unless flags say otherwise: frames in and out, output Hz, e2e p50/p95, the node's own
/diagnostics (stamp -> depth sent p50/p95, drops by reason) and its RSS (start and end).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gvdepth_core.inference.checkpoint import bundled_checkpoint, save_checkpoint
from gvdepth_core.demo import kitti_like_camera, make_demo_frame
from gvdepth_core.model import build_model
from gvdepth_core.inference.predictor import Predictor
from gvdepth_ros.cdr import image_bytes
from gvdepth_ros.settings import SPECS

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))  # the node's DDS test peer
from harness import (NodeProcess, Peer, camera_info_message, compressed_message, image_message,  # noqa: E402
                     next_domain_id, odometry_message, ros_environment)
from harness import stamp as harness_stamp  # noqa: E402

SEC = 1_000_000_000


def publish_phase(peer: Peer, image: np.ndarray, camera, rate_hz: float, duration_s: float, base_ns: int,
                  compressed: bool = False, lens=None, drive: list[tuple[np.ndarray, np.ndarray]] | None = None) -> dict:
    """``compressed``: the image as a JPEG CompressedImage on image/compressed; ``lens``: the CameraInfo of a raw camera
    with that :class:`~gvdepth_core.inference.rectify.Lens` (the node rectifies every frame); ``drive``: (BGR image,
    odom_from_base_link) per frame, cycled, each frame's pose on ``odom`` just before its image (``image`` unused)."""
    sent: dict[int, float] = {}
    start_count = peer.count("depth")
    period = 1.0 / rate_hz
    # one message of each, restamped per frame: a camera driver does not rebuild frames in Python, and
    # this process shares the node's two cores
    image_msg = compressed_message(image, base_ns) if compressed else image_message(image, "bgr8", base_ns)
    drive_msgs = [(image_message(frame, "bgr8", base_ns), body) for frame, body in drive] if drive else None
    info_msg = camera_info_message(camera, base_ns)
    if lens is not None:
        info_msg.distortion_model, info_msg.d, info_msg.k = lens.model, list(lens.d), list(lens.K)
    image_pub = peer.compressed_pub if compressed else peer.image_pub
    start = time.perf_counter()
    i = 0
    while time.perf_counter() - start < duration_s:
        stamp = base_ns + i * int(period * SEC)
        if drive_msgs:  # the drive's next frame and its pose (looping back: a pose jump, the filter restarts)
            image_msg, body = drive_msgs[i % len(drive_msgs)]
            peer.odom_pub.publish(odometry_message(0.0, stamp, pose=body))
        info_msg.header.stamp = image_msg.header.stamp = harness_stamp(stamp)
        peer.info_pub.publish(info_msg)
        sent[stamp] = time.perf_counter()
        image_pub.publish(image_msg)
        i += 1
        time.sleep(max(0.0, start + i * period - time.perf_counter()))
    time.sleep(1.0)  # let the last frames arrive
    stamps = peer.stamps["depth"][start_count:]
    arrivals = peer.arrival["depth"][start_count:]
    latencies = [(t - sent[stamp]) * 1000 for stamp, t in zip(stamps, arrivals) if stamp in sent]
    span = (arrivals[-1] - arrivals[0]) if len(arrivals) > 1 else float("nan")
    return {"rate_hz": rate_hz, "duration_s": duration_s, "frames_sent": len(sent), "frames_received": len(stamps),
            "output_hz": (len(arrivals) - 1) / span if len(arrivals) > 1 else 0.0,
            "latency_ms_p50": float(np.percentile(latencies, 50)) if latencies else float("nan"),
            "latency_ms_p90": float(np.percentile(latencies, 90)) if latencies else float("nan"),
            "latency_ms_p95": float(np.percentile(latencies, 95)) if latencies else float("nan")}


def run_echo(domain_id: int) -> int:
    """Stand in for the node: subscribe to `image` as the node does (decoded, reliable) and answer each with
    a 32FC1 `depth` of the same size, header copied, with no work in between."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    rclpy.init(domain_id=domain_id)
    node = rclpy.create_node("gvdepth_node")
    reliable = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
    depth = np.zeros((375, 1242), np.float32)
    publisher = node.create_publisher(Image, "depth", reliable)

    def answer(msg: Image) -> None:
        nonlocal depth
        if depth.shape != (msg.height, msg.width):
            depth = np.zeros((msg.height, msg.width), np.float32)
        # serialized per message, as the node sends depth
        publisher.publish(image_bytes(msg.header, depth, "32FC1"))

    node.create_subscription(Image, "image", answer, reliable)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


class Echo:
    """The echo stand-in in a subprocess and its peer here, kept for the whole run (idle between phases)."""

    def __init__(self) -> None:
        domain = next_domain_id()
        self.process = subprocess.Popen([sys.executable, __file__, "--echo-domain", str(domain)],
                                        env=ros_environment(domain))
        self.peer = Peer(domain, count_only=("depth",))

    def start(self, image: np.ndarray, camera) -> None:
        self.peer.wait_connected(60, topics=("depth",), camera_info=False, parameters=False)
        publish_phase(self.peer, image, camera, 5.0, 1.0, 1 * SEC)  # warm-up

    def phase(self, image: np.ndarray, camera, rate_hz: float, duration_s: float, base_ns: int) -> dict:
        """publish -> `depth` received with the echo in the node's place."""
        return publish_phase(self.peer, image, camera, rate_hz, duration_s, base_ns)

    def close(self) -> None:
        self.peer.close()
        self.process.terminate()
        self.process.wait(10)


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    """A process's resident memory (MB): VmRSS, or its part RssAnon / RssFile / RssShmem (DDS shared memory)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process, all its threads."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def soak(args: argparse.Namespace) -> int:
    """The node at its defaults (the flags given aside), one phase of ``args.soak`` s at ``args.rate`` Hz."""
    checkpoint = args.checkpoint or bundled_checkpoint()
    camera = kitti_like_camera()
    image = np.ascontiguousarray(make_demo_frame(camera)[..., ::-1])
    given = {"backend": args.backend, "threads": args.threads, "inference_workers": args.workers}
    lens = None
    if args.distorted:  # a raw camera with barrel distortion whose rectified camera (P) is the frame's
        from gvdepth_core.inference.rectify import Lens, distort_image

        lens = Lens.from_arrays("plumb_bob", (-0.25, 0.07, 0.0005, -0.0005, 0.0),
                                [camera.fx * 1.04, 0, camera.cx + 2, 0, camera.fy * 1.04, camera.cy - 1.5, 0, 0, 1],
                                None, [camera.fx, 0, camera.cx, 0, 0, camera.fy, camera.cy, 0, 0, 0, 1, 0],
                                camera.width, camera.height)
        image = distort_image(image, lens)
    transport = {"image_transport": "compressed"} if args.compressed else {}
    drive = None
    if args.temporal:  # the city drive's held-out frames with their OXTS motion as odometry
        drive, camera = city_drive()
        given.update(temporal=True, ego_motion="odom")
    domain = next_domain_id()
    node = NodeProcess(domain, checkpoint=str(checkpoint), **given, **transport)
    peer = Peer(domain, count_only=("depth", "depth_focal", "depth_vertical", "uncertainty_focal", "uncertainty_vertical",
                                    "points", "depth_preview", "obstacle_scan", "depth/camera_info"))
    inputs = {"compressed": args.compressed, "lens": lens, "drive": drive}
    try:
        peer.wait_connected(timeout=120, compressed=args.compressed, odometry=args.temporal)
        publish_phase(peer, image, camera, 5.0, 3.0, 1 * SEC, **inputs)  # warm-up
        rss_start = rss_mb(node.process.pid)
        before = peer.diagnostics()
        cpu = (cpu_s(node.process.pid), cpu_s(os.getpid()), time.perf_counter())
        # stamped with the wall clock, so that the node's stamp -> depth sent latency means what it says
        phase = publish_phase(peer, image, camera, args.rate, args.soak, time.time_ns(), **inputs)
        elapsed = time.perf_counter() - cpu[2]
        node_cores, bench_cores = (cpu_s(node.process.pid) - cpu[0]) / elapsed, (cpu_s(os.getpid()) - cpu[1]) / elapsed
        time.sleep(1.2)
        after = peer.diagnostics()
        rss_end = rss_mb(node.process.pid)
        rss_parts = {part: rss_mb(node.process.pid, part) for part in ("RssAnon", "RssFile", "RssShmem")}
    finally:
        peer.close()
        node.stop()
    report = {"node_rss_parts_mb_end": rss_parts, "soak_s": args.soak, "rate_hz": args.rate, **given,
              "input": ("JPEG CompressedImage" if args.compressed else "raw Image")
              + (", plumb_bob lens (rectified in the node)" if args.distorted else "")
              + (", temporal on: city drive 0005 frames 90-109 looped, OXTS motion on odom" if args.temporal else ""),
              "checkpoint": str(checkpoint), **phase,
              "frames_lost": phase["frames_sent"] - phase["frames_received"],
              "node_rss_mb_start": rss_start, "node_rss_mb_end": rss_end, "node_cores": node_cores,
              "benchmark_cores": bench_cores, "cpus": os.cpu_count(),
              "diagnostics_before": before, "diagnostics_after": after}
    lines = [f"soak {args.soak:.0f} s at {args.rate:g} Hz, {report['input']}, backend {args.backend}, "
             f"{args.workers} worker(s) x {args.threads} thread(s)",
             f"frames in {phase['frames_sent']}, depth out {phase['frames_received']} ({phase['output_hz']:.2f} Hz)",
             f"e2e publish -> depth received: p50 {phase['latency_ms_p50']:.1f} ms, "
             f"p95 {phase['latency_ms_p95']:.1f} ms",
             f"node: stamp -> depth sent p50 {after.get('stamp_latency_ms_p50')} ms, p95 "
             f"{after.get('stamp_latency_ms_p95')} ms; inference p50 {after.get('inference_ms_p50')} ms",
             f"node RSS {rss_start:.0f} -> {rss_end:.0f} MB ("
             + ", ".join(f"{k[3:].lower()} {v:.0f}" for k, v in rss_parts.items())
             + f"); CPU: the node {node_cores:.2f} cores, this benchmark "
             f"(publisher and every subscriber) {bench_cores:.2f}, of {os.cpu_count()}",
             "drops: " + (", ".join(f"{k}={v}" for k, v in after.items() if k.startswith("dropped")) or "none")]
    print("\n".join(lines))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


def city_drive():
    """KITTI city drive 0005's frames 90-109 (BGR) with base_link's odometry pose per frame (the OXTS camera track
    under the node's default mounting), and their camera."""
    from gvdepth_core.data.base import FrameRange
    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.inference.scan import ground_from_optical

    raw = KittiRaw(Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_raw" / "2011_09_26" /
                   "2011_09_26_drive_0005_sync")
    track = raw.ego_motion()
    samples = list(FrameRange(raw, 90, 109))
    camera = samples[0].camera
    mount = ground_from_optical(camera.with_pose(SPECS["camera_height"].default, SPECS["camera_pitch"].default))
    return [(np.ascontiguousarray(s.image[..., ::-1]), track.at(s.stamp_ns) @ np.linalg.inv(mount)) for s in samples], camera


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="default: the bundled model, else the default (untrained) architecture")
    parser.add_argument("--backend", default=SPECS["backend"].default, choices=SPECS["backend"].choices)
    parser.add_argument("--threads", type=int, default=SPECS["threads"].default)
    parser.add_argument("--workers", type=int, default=SPECS["inference_workers"].default,
                        help="the node's inference_workers")
    parser.add_argument("--inference-height", type=int, default=192)
    parser.add_argument("--rate", type=float, default=10.0, help="publish rate of the latency phase (Hz)")
    parser.add_argument("--duration", type=float, default=30.0, help="length of the latency phase (s)")
    parser.add_argument("--burst-rate", type=float, default=30.0, help="publish rate of the throughput phase (Hz)")
    parser.add_argument("--burst-duration", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3, help="rounds of bare predictor + both phases")
    parser.add_argument("--echo-duration", type=float, default=10.0, help="length of each round's echo phase (s)")
    parser.add_argument("--echo-domain", type=int, help=argparse.SUPPRESS)  # internal: run as the echo process
    parser.add_argument("--soak", type=float, metavar="SECONDS", help="one phase of this length at --rate instead")
    parser.add_argument("--compressed", action="store_true", help="--soak: JPEG CompressedImage in (image_transport "
                                                                   "compressed), decoded by the node")
    parser.add_argument("--distorted", action="store_true", help="--soak: a plumb_bob CameraInfo: the node rectifies "
                                                                  "every frame")
    parser.add_argument("--temporal", action="store_true", help="--soak: temporal on, the city drive's frames with "
                                                               "their motion on odom (looped)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)
    if args.echo_domain is not None:
        return run_echo(args.echo_domain)
    if args.soak:
        return soak(args)

    checkpoint = args.checkpoint or bundled_checkpoint()
    if checkpoint is None:
        checkpoint = Path(tempfile.mkdtemp()) / "default_untrained.pt"
        save_checkpoint(checkpoint, build_model())
        print(f"no bundled model: benchmarking the default architecture, untrained ({checkpoint})", file=sys.stderr)
    camera = kitti_like_camera()
    image = np.ascontiguousarray(make_demo_frame(camera)[..., ::-1])  # BGR, 375 x 1242

    predictor = Predictor(checkpoint, backend=args.backend, threads=args.threads, inference_height=args.inference_height)
    for _ in range(3):
        predictor.predict(image, camera, "bgr8")

    def time_bare(rate_hz: float | None = None, frames: int = 30) -> list[float]:
        """Back to back, or one frame per 1 / rate_hz as in the latency phase (idle in between)."""
        times = []
        next_start = time.perf_counter()
        for _ in range(frames):
            if rate_hz:
                next_start += 1.0 / rate_hz
                time.sleep(max(0.0, next_start - time.perf_counter()))
            start = time.perf_counter()
            predictor.predict(image, camera, "bgr8").depth  # the depth map at the input resolution, as published
            times.append((time.perf_counter() - start) * 1000)
        return times

    domain = next_domain_id()
    node = NodeProcess(domain, checkpoint=str(checkpoint), backend=args.backend, threads=args.threads,
                       inference_workers=args.workers,
                       inference_height=args.inference_height, qos_reliability="reliable", queue_policy="latest",
                       points_stride=2)
    # every output is subscribed; all arrive undecoded and are only counted and stamped, so that the
    # subscriber's own decoding and storage do not take the CPU the node runs on
    peer = Peer(domain, count_only=("depth", "depth_focal", "depth_vertical", "uncertainty_focal", "uncertainty_vertical",
                                    "points", "depth_preview"))
    echo = Echo()
    rounds = []
    try:
        peer.wait_connected(timeout=120)
        echo.start(image, camera)
        publish_phase(peer, image, camera, 5.0, 2.0, 1 * SEC)  # warm-up
        # Rounds interleave the bare predictor (node idle) with the node phases, so that each ratio is
        # measured side by side; the summary is the median over rounds (this machine is shared and noisy).
        for r in range(args.repeats):
            before, before_paced = time_bare(), time_bare(args.rate)
            latency = publish_phase(peer, image, camera, args.rate, args.duration, (1000 + 10000 * r) * SEC)
            time.sleep(1.2)  # a /diagnostics of this phase: the node's own window of the last 200 frames
            inside = peer.diagnostics()
            # timed on both sides of the latency phase: this machine's speed drifts by 20-30% within minutes
            bare, paced = before + time_bare(), before_paced + time_bare(args.rate)
            burst = publish_phase(peer, image, camera, args.burst_rate, args.burst_duration, (5000 + 10000 * r) * SEC)
            floor = echo.phase(image, camera, args.rate, args.echo_duration, (100 + 10000 * r) * SEC)
            bare_ms, paced_ms = float(np.median(bare)), float(np.median(paced))
            rounds.append({"bare_predictor_ms_p50": bare_ms,
                           "bare_predictor_ms_p90": float(np.percentile(bare, 90)),
                           # the same predictor at the latency phase's rate, idle between frames as the node is
                           "bare_at_rate_ms_p50": paced_ms,
                           "latency_over_bare_at_rate": latency["latency_ms_p50"] / paced_ms,
                           "latency_phase": latency, "throughput_phase": burst, "echo_phase": floor,
                           "node_inference_ms_p50": float(inside.get("inference_ms_p50", "nan")),
                           "node_latency_ms_p50": float(inside.get("latency_ms_p50", "nan")),
                           "latency_over_bare": latency["latency_ms_p50"] / bare_ms,
                           # the best e2e / bare any node could reach in this round: bare plus the echo's round trip
                           "floor_over_bare": (bare_ms + floor["latency_ms_p50"]) / bare_ms,
                           # what the node adds beyond the transport, as a share of the bare predictor
                           "node_share": (latency["latency_ms_p50"] - floor["latency_ms_p50"] - bare_ms) / bare_ms})
        diagnostics = peer.diagnostics()
    finally:
        echo.close()
        peer.close()
        node.stop()

    def median_of(key, phase=None):
        return float(np.median([(r[phase] if phase else r)[key] for r in rounds]))

    report = {"backend": args.backend, "threads": args.threads, "inference_workers": args.workers, "inference_height": args.inference_height,
              "repeats": args.repeats, "rounds": rounds,
              "bare_predictor_ms_p50": median_of("bare_predictor_ms_p50"),
              "latency_ms_p50": median_of("latency_ms_p50", "latency_phase"),
              "latency_over_bare": median_of("latency_over_bare"),
              "bare_at_rate_ms_p50": median_of("bare_at_rate_ms_p50"),
              "latency_over_bare_at_rate": median_of("latency_over_bare_at_rate"),
              "throughput_output_hz": median_of("output_hz", "throughput_phase"),
              "echo_ms_p50": median_of("latency_ms_p50", "echo_phase"),
              "floor_over_bare": median_of("floor_over_bare"),
              "node_share": median_of("node_share"),
              "node_diagnostics": diagnostics}
    print(f"{args.backend}, {args.workers} worker(s) of {args.threads} thread(s), 375x1242 -> {args.inference_height} rows, {args.repeats} rounds")
    print(f"| round | bare p50 ms | 10 Hz: e2e p50 / p90 ms | e2e / bare | echo p50 ms | (bare + echo) / bare "
          f"| node share | bare at {args.rate:g} Hz p50 ms | e2e / bare at {args.rate:g} Hz "
          "| in the node: predictor / paired->sent ms | 10 Hz: out Hz | 30 Hz: out Hz | 30 Hz: e2e p50 ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for i, r in enumerate(rounds):
        lat, burst, echoed = r["latency_phase"], r["throughput_phase"], r["echo_phase"]
        print(f"| {i + 1} | {r['bare_predictor_ms_p50']:.1f} | {lat['latency_ms_p50']:.1f} / {lat['latency_ms_p90']:.1f} | "
              f"{r['latency_over_bare']:.2f} | {echoed['latency_ms_p50']:.1f} | {r['floor_over_bare']:.2f} | "
              f"{r['node_share']:+.1%} | {r['bare_at_rate_ms_p50']:.1f} | {r['latency_over_bare_at_rate']:.2f} | "
              f"{r['node_inference_ms_p50']:.1f} / {r['node_latency_ms_p50']:.1f} | "
              f"{lat['output_hz']:.1f} | {burst['output_hz']:.1f} | {burst['latency_ms_p50']:.1f} |")
    print(f"| median | {report['bare_predictor_ms_p50']:.1f} | {report['latency_ms_p50']:.1f} | "
          f"{report['latency_over_bare']:.2f} | {report['echo_ms_p50']:.1f} | {report['floor_over_bare']:.2f} | "
          f"{report['node_share']:+.1%} | {report['bare_at_rate_ms_p50']:.1f} | {report['latency_over_bare_at_rate']:.2f} | "
          f"{median_of('node_inference_ms_p50'):.1f} / {median_of('node_latency_ms_p50'):.1f} "
          f"| | {report['throughput_output_hz']:.1f} | |")
    print("echo: an echo process in the node's place (DDS round trip of the image and a depth-sized reply, no work); "
          "node share: (e2e - echo - bare) / bare; bare at a rate: one frame per period, idle in between, as in the node")
    print(f"node counted {diagnostics.get('frames_in')} in, {diagnostics.get('frames_out')} out, "
          f"{diagnostics.get('frames_dropped')} dropped ({', '.join(f'{k[8:]}: {v}' for k, v in diagnostics.items() if k.startswith('dropped.'))})")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

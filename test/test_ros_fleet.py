"""Fleet replay, evaluate and calibrate (gvdepth_ros.fleet) on synthetic bags: sharded results equal whole-bag
ones, Ray with 2 workers equals the in-process run even with a worker killed mid-run, a broken bag is reported,
per-input output bags, resume, and the CLI."""
from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from gvdepth_core.calibrate import calibrate
from gvdepth_core.evaluation.evaluate import evaluate
from gvdepth_core.fleet import run_fleet
from gvdepth_core.inference.predictor import PredictorSpec
from gvdepth_core.evaluation.scoring import ScoreBoard
from gvdepth_ros.bags.io import BagReader
from gvdepth_ros.bags.replay import Replay, ReplayOptions, replay_summary
from gvdepth_ros.bags.sample import write_sample_bag
from gvdepth_ros.cli import main
from gvdepth_ros.fleet import CalibrateJob, EvaluateJob, ReplayJob
from gvdepth_ros.sources import expand_sources, open_dataset

LENGTHS = {"a": 7, "b": 4, "c": 10}  # mixed lengths; the same synthetic drive, so stamps repeat across bags
OPTIONS = ReplayOptions(odom_topic="/odom", pitch_rad=-0.0116)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fleet")
    for name, frames in LENGTHS.items():
        write_sample_bag(folder / name, frames=frames, width=160)
    return folder


@pytest.fixture(scope="module")
def bags(fleet):
    return [str(fleet / name) for name in LENGTHS]


@pytest.fixture(scope="module")
def spec(tiny_checkpoint):
    return PredictorSpec(checkpoint=str(tiny_checkpoint), backend="onnxruntime", threads=1, inference_height=96)


@pytest.fixture(scope="module")
def serial(spec, bags):
    """The in-process fleet: every bag in shards of 3 frames."""
    job = ReplayJob(spec, OPTIONS)
    run = run_fleet(job, bags, shard_frames=3)
    assert [r.shard.count for r in run.results if r.shard.index == 0] == [3, 2, 4]
    return job.merge(run)[0]


def comparable(per_frame):
    return [json.dumps(f, sort_keys=True, default=float) for f in per_frame]


def test_sharded_replay_equals_whole_bag_replays_pooled_as_one_board(serial, spec, bags):
    predictor = spec.build()
    board, frames = ScoreBoard(OPTIONS.min_depth_m, OPTIONS.max_depth_m), []
    for bag in bags:  # one board scores every frame of every bag: pooling "all frames at once"
        replay = Replay([bag], predictor, OPTIONS, source=bag)
        replay.board = board
        frames += replay.run().frames
    whole = replay_summary(frames, board, [])
    assert comparable(serial["per_frame"]) == comparable(whole["per_frame"])
    for key in ("metrics", "depth_bins", "uncertainty", "frames_scored", "frames_total"):
        assert json.dumps(serial[key], default=float) == json.dumps(whole[key], default=float), key
    assert serial["frames_scored"] == sum(LENGTHS.values())
    assert {f["pose_source"] for f in serial["per_frame"]} == {"odometry"}  # every shard found its /odom
    # frames of different bags share stamps, and their entries say which bag they are from
    stamps = [(f["bag"], f["stamp"]) for f in serial["per_frame"]]
    assert len(set(stamps)) == len(stamps) and len({f["stamp"] for f in serial["per_frame"]}) == LENGTHS["c"]
    table = {row["source"]: row for row in serial["sources"]}
    assert {b: table[b]["frames_scored"] for b in bags} == {b: LENGTHS[n] for b, n in zip(bags, LENGTHS)}
    mean = np.mean([f["fused"]["abs_rel"] for f in serial["per_frame"] if f["bag"] == bags[0]])
    assert table[bags[0]]["abs_rel"]["fused"] == pytest.approx(mean)


def test_two_ray_workers_with_one_killed_mid_run_and_a_broken_bag_equal_the_serial_run(serial, spec, bags, tmp_path):
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n" + os.urandom(300))
    killed, niceness = [], []

    def kill_one(pids):
        # a local cluster's workers run at the driver's priority (Ray's default, 15, starved them at start-up)
        niceness.extend(os.getpriority(os.PRIO_PROCESS, pid) - os.getpriority(os.PRIO_PROCESS, 0) for pid in pids)
        os.kill(pids[0], signal.SIGKILL)  # its first shard is in flight
        killed.append(pids[0])
    job = ReplayJob(spec, OPTIONS)
    run = run_fleet(job, [bags[0], str(broken), *bags[1:]], workers=2, threads_per_worker=1, shard_frames=3,
                    on_workers=kill_one)
    summary = job.merge(run)[0]
    assert run.backend == "Ray, local cluster" and run.startup_s > 0 and niceness == [0, 0]
    assert killed and killed[0] not in {r.worker.rsplit(":", 1)[1] for r in run.results}
    assert comparable(summary["per_frame"]) == comparable(serial["per_frame"])  # each frame once, as serially
    for key in ("metrics", "depth_bins", "uncertainty"):
        assert json.dumps(summary[key], default=float) == json.dumps(serial[key], default=float), key
    table = {row["source"]: row for row in summary["sources"]}
    assert table[str(broken)]["frames_total"] == 0 and table[str(broken)]["error"]
    assert [s for s, _ in run.failed_sources] == [str(broken)]


def test_cli_replays_a_folder_with_one_output_bag_per_input_and_resumes(fleet, tiny_checkpoint, tmp_path, capsys):
    out, written = tmp_path / "report", tmp_path / "outputs"
    base = ["replay", str(fleet), "--checkpoint", str(tiny_checkpoint), "--inference-height", "96",
            "--odom-topic", "/odom", "--shard-frames", "4", "--threads", "1", "--out", str(out)]
    assert main(base + ["--write-bag", str(written)]) == 0
    first = json.loads((out / "metrics.json").read_text())
    assert sorted(p.name for p in written.iterdir()) == sorted(LENGTHS)  # the parts were joined and removed
    for name, frames in LENGTHS.items():
        with BagReader([written / name]) as reader:
            stamps = [m.timestamp_ns for m in reader.messages(["/gvdepth/depth"])]
        assert len(stamps) == frames and stamps == sorted(stamps)
    assert "| source | frames |" in (out / "report.md").read_text()
    assert "frames/s on 1 worker (in-process, no Ray); worker ready in" in capsys.readouterr().out

    assert main(base + ["--resume", str(out / "shards")]) == 0
    again = json.loads((out / "metrics.json").read_text())
    assert again["fleet"]["shards_from_store"] == again["fleet"]["shards"] == first["fleet"]["shards"]
    assert comparable(again["per_frame"]) == comparable(first["per_frame"])
    assert again["metrics"] == first["metrics"]

    # a changed setting reruns every shard, here on a local cluster of 2 workers
    assert main(base + ["--resume", str(out / "shards"), "--max-depth", "60", "--workers", "2"]) == 0
    rerun = json.loads((out / "metrics.json").read_text())
    assert rerun["fleet"]["shards_from_store"] == 0 and rerun["fleet"]["backend"] == "Ray, local cluster"
    assert rerun["frames_scored"] == sum(LENGTHS.values())
    assert "frames/s on 2 workers (Ray, local cluster); Ray start-up" in capsys.readouterr().out


def test_sharded_evaluate_and_calibrate_equal_whole_bag_runs(spec, bags):
    params = {"camera_height": 1.65, "camera_pitch": -0.0116}
    job = EvaluateJob(params=params, predictor=spec)
    summary = job.merge(run_fleet(job, bags[::2], shard_frames=3))[0]
    predictor, entries = spec.build(), []
    for bag in bags[::2]:
        whole = evaluate(predictor, open_dataset(bag, params))[0]
        entries += [{"bag": bag, **f} for f in whole["per_frame"]]
    assert comparable(summary["per_frame"]) == comparable(entries)
    assert [row["frames_scored"] for row in summary["sources"]] == [LENGTHS["a"], LENGTHS["c"]]

    cal_job = CalibrateJob(params=params)
    result, report = cal_job.merge(run_fleet(cal_job, bags, shard_frames=4))
    frames = [(s.name, s.lidar_in_camera()) for bag in bags for s in open_dataset(bag, params)]
    pooled = calibrate(frames)
    assert (result.height_m, result.pitch_rad) == (pooled.height_m, pooled.pitch_rad)
    assert result.height_m == pytest.approx(1.65, abs=0.05)
    assert [e["bag"] for e in report["per_frame"]] == [b for b, n in zip(bags, LENGTHS.values()) for _ in range(n)]
    assert all(abs(row["height_m"] - 1.65) < 0.05 for row in report["sources"])


def test_cli_evaluate_and_calibrate_take_many_sources(bags, tiny_checkpoint, tmp_path, capsys):
    assert main(["evaluate", "--checkpoint", str(tiny_checkpoint), "--data", *bags[:2], "--inference-height", "96",
                 "--params", "params/kitti.yaml", "--threads", "1", "--json", str(tmp_path / "m.json")]) == 0
    summary = json.loads((tmp_path / "m.json").read_text())
    assert summary["frames_scored"] == LENGTHS["a"] + LENGTHS["b"] and len(summary["sources"]) == 2
    assert main(["calibrate", *bags[:2], "--json", str(tmp_path / "c.json")]) == 0
    assert "source " + bags[1] in capsys.readouterr().out
    assert len(json.loads((tmp_path / "c.json").read_text())["sources"]) == 2


def test_sources_expand_globs_and_folders_of_bags(fleet, tmp_path):
    assert expand_sources([str(fleet)], bags_only=True) == [str(fleet / n) for n in sorted(LENGTHS)]
    assert expand_sources([str(fleet / "[ab]")]) == [str(fleet / "a"), str(fleet / "b")]
    with pytest.raises(FileNotFoundError, match="matches no file"):
        expand_sources([str(fleet / "z*")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds no bag"):
        expand_sources([str(tmp_path / "empty")], bags_only=True)


def test_ctrl_c_stops_the_cli_cleanly_keeps_finished_shards_and_resume_reuses_them(fleet, tiny_checkpoint, tmp_path):
    import subprocess
    import sys
    import time
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    out = tmp_path / "report"
    cmd = [sys.executable, "-m", "gvdepth_ros.cli", "replay", str(fleet), "--checkpoint", str(tiny_checkpoint),
           "--inference-height", "96", "--shard-frames", "1", "--threads", "1", "--out", str(out)]
    # a parent that ignores SIGINT (a background job, nohup) would pass that on: give the child Python's default
    proc = subprocess.Popen(cmd, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not list((out / "shards").glob("*.pkl")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the fleet ended before a shard was kept: nothing to interrupt"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "interrupted;" in stderr and f"--resume {out / 'shards'}" in stderr and "Traceback" not in stderr
    partial = json.loads((out / "metrics.json").read_text())
    kept = len(list((out / "shards").glob("*.pkl")))
    assert partial["fleet"]["interrupted"] and 1 <= kept < sum(LENGTHS.values())
    assert partial["frames_total"] == kept  # one frame per shard: the report covers the finished shards only

    done = subprocess.run(cmd + ["--resume", str(out / "shards")], cwd=repo, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    final = json.loads((out / "metrics.json").read_text())
    assert final["fleet"]["shards_from_store"] == kept and final["frames_total"] == sum(LENGTHS.values())

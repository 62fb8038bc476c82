"""The fleet engine (gvdepth_core.fleet) with a cheap job: sharding, plan-order merging, a failing source and
shard, resume keys, Ctrl-C, and no Ray import on the in-process path. Ray itself: test_ros_fleet.py."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import pytest

from gvdepth_core.fleet import (END_OF_TIME, FleetInterrupted, FleetJob, ShardResult, ShardStore, index_shards,
                                plan_fleet, run_fleet, split_counts, time_spans)


@dataclass
class CountingJob(FleetJob):
    """Source "NAME:COUNT" has COUNT frames; a frame's value is (name, index, scale). "bad:*" cannot be planned,
    "crash:N" fails its shards."""

    scale: int = 1
    ran: list = field(default_factory=list)
    stop_after: int | None = None  # Ctrl-C once this many shards ran
    name: ClassVar[str] = "counting"

    def plan(self, source, source_index, shard_frames):
        name, _, count = source.partition(":")
        if name == "bad":
            raise OSError("cannot open")
        return index_shards(source, source_index, int(count), shard_frames)

    def run_shard(self, state, shard, progress):
        if self.stop_after is not None and len(self.ran) >= self.stop_after:
            raise KeyboardInterrupt
        self.ran.append(shard)
        if shard.source.startswith("crash"):
            raise RuntimeError("decoder crashed")
        values = [(shard.source, i, self.scale) for i in range(shard.span[0], shard.span[1] + 1)]
        progress(len(values))
        return ShardResult(shard, values, frames=len(values))

    def settings(self):
        return {"scale": self.scale}

    def source_files(self, source):
        return []


def test_split_counts_are_near_equal_bounded_and_cover_every_frame_once():
    for count in (1, 5, 63, 64, 65, 200):
        ranges = split_counts(count, 64)
        covered = [i for first, last in ranges for i in range(first, last + 1)]
        assert covered == list(range(count))
        sizes = [last - first + 1 for first, last in ranges]
        assert max(sizes) <= 64 and max(sizes) - min(sizes) <= 1
    assert split_counts(0, 64) == []


def test_time_spans_put_every_stamp_in_exactly_one_span():
    stamps = [10, 20, 20, 35, 50, 51, 90]
    spans = time_spans(stamps, 3)
    assert spans[0][0][0] == 0 and spans[-1][0][1] == END_OF_TIME
    for stamp in stamps:
        assert sum(start <= stamp < stop for (start, stop), _ in spans) == 1
    assert [n for _, n in spans] == [sum(start <= s < stop for s in stamps) for (start, stop), _ in spans]


def test_results_come_in_plan_order_and_a_bad_source_or_shard_leaves_the_rest():
    job = CountingJob()
    run = run_fleet(job, ["a:5", "bad:3", "crash:2", "b:4", "a:5"], shard_frames=2)
    assert run.failed_sources == [("bad:3", "OSError: cannot open")]
    assert [(r.shard.source, r.shard.index) for r in run.results] == [
        ("a:5", 0), ("a:5", 1), ("a:5", 2), ("crash:2", 0), ("b:4", 0), ("b:4", 1)]  # the duplicate is dropped
    crashed = [r for r in run.results if not r.ok]
    assert [r.error for r in crashed] == ["RuntimeError: decoder crashed"]
    frames = [v for r in run.results if r.ok for v in r.payload]
    assert frames == [("a:5", i, 1) for i in range(5)] + [("b:4", i, 1) for i in range(4)]
    assert run.frames == 9 and run.backend == "in-process" and run.startup_s == 0.0
    assert "9 frames" in run.summary_line() and "2 failed" in run.summary_line()


def test_progress_counts_every_frame_of_the_fleet_once():
    seen = []
    run_fleet(CountingJob(), ["a:5", "b:3"], shard_frames=2, progress=lambda done, rates: seen.append(done))
    assert seen[-1] == 8 and seen == sorted(seen)


def test_resume_skips_stored_shards_and_reruns_when_settings_or_content_change(tmp_path):
    store_dir = tmp_path / "shards"
    first = CountingJob()
    run_fleet(first, ["a:5", "b:3"], shard_frames=2, store=ShardStore(store_dir, first))
    assert len(first.ran) == 5

    again = CountingJob()
    run = run_fleet(again, ["a:5", "b:3"], shard_frames=2, store=ShardStore(store_dir, again))
    assert again.ran == [] and all(r.from_store for r in run.results)
    assert [v for r in run.results for v in r.payload] == [("a:5", i, 1) for i in range(5)] + [("b:3", i, 1) for i in range(3)]

    changed = CountingJob(scale=2)  # a changed setting reruns everything
    run_fleet(changed, ["a:5", "b:3"], shard_frames=2, store=ShardStore(store_dir, changed))
    assert len(changed.ran) == 5

    write_only = CountingJob()  # keeps shards for a later --resume, reads none
    run_fleet(write_only, ["a:5"], shard_frames=2, store=ShardStore(store_dir, write_only, resume=False))
    assert len(write_only.ran) == 3


def test_the_resume_key_follows_the_source_files_content(tmp_path):
    bag = tmp_path / "drive.mcap"
    bag.write_bytes(b"first recording")

    class FileJob(CountingJob):
        def source_files(self, source):
            return [bag]
    job = FileJob()
    shard = index_shards("a:2", 0, 2, 2)[0]
    before = ShardStore(tmp_path / "s", job).key(shard)
    bag.write_bytes(b"another recording")
    assert ShardStore(tmp_path / "s", job).key(shard) != before


def test_ctrl_c_keeps_the_finished_shards_and_resume_runs_only_the_rest(tmp_path):
    job = CountingJob(stop_after=2)
    with pytest.raises(FleetInterrupted) as stopped:
        run_fleet(job, ["a:5", "b:3"], shard_frames=2, store=ShardStore(tmp_path, job))
    assert stopped.value.run.interrupted and [r.shard.index for r in stopped.value.run.results] == [0, 1]
    rest = CountingJob()
    run = run_fleet(rest, ["a:5", "b:3"], shard_frames=2, store=ShardStore(tmp_path, rest))
    assert len(rest.ran) == 3 and sum(r.from_store for r in run.results) == 2 and run.frames == 8


class CtrlCWhileSaving(ShardStore):
    """Ctrl-C arrives while the second finished shard is being written to the store."""

    saves = 0

    def save(self, result):
        self.saves += 1
        if self.saves == 2:
            os.kill(os.getpid(), signal.SIGINT)
        super().save(result)


@pytest.fixture
def ctrl_c_raises():
    """Python's own SIGINT handler for the test: a run started in the background (nohup, `cmd &`) inherits SIGINT
    ignored, and Ctrl-C would raise nothing there."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_while_a_shard_is_stored_leaves_the_report_and_the_store_with_the_same_shards(tmp_path, ctrl_c_raises):
    job = CountingJob()
    with pytest.raises(FleetInterrupted) as stopped:
        run_fleet(job, ["a:8"], shard_frames=2, store=CtrlCWhileSaving(tmp_path, job))
    kept = sorted(p.name for p in tmp_path.glob("*.pkl"))
    reported = sorted(ShardStore(tmp_path, job)._path(r.shard).name for r in stopped.value.run.results)
    assert len(job.ran) == 2 and kept == reported and len(kept) == 2  # the shard being saved finished both ways
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # Ctrl-C works again afterwards


def test_a_stored_file_cut_short_is_rerun(tmp_path):
    job = CountingJob()
    store = ShardStore(tmp_path, job)
    run_fleet(job, ["a:2"], shard_frames=2, store=store)
    (stored,) = tmp_path.glob("*.pkl")
    stored.write_bytes(stored.read_bytes()[:10])
    again = CountingJob()
    run_fleet(again, ["a:2"], shard_frames=2, store=ShardStore(tmp_path, again))
    assert len(again.ran) == 1


def test_plan_fleet_reports_a_source_without_frames():
    shards, failed = plan_fleet(CountingJob(), ["empty:0", "a:1"], 4)
    assert failed == [("empty:0", "no frames")] and len(shards) == 1


def test_the_in_process_path_never_imports_ray(tmp_path):
    repo = Path(__file__).resolve().parents[1]
    code = ("import sys; from gvdepth_ros.cli import main; "
            f"code = main(['replay', 'bags/sample_synthetic', '--inference-height', '96', '--out', {str(tmp_path)!r}]); "
            "assert 'ray' not in sys.modules, 'ray was imported'; sys.exit(code)")
    result = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "on 1 worker (in-process, no Ray)" in result.stdout


def test_a_deferred_ctrl_c_keeps_an_ignored_sigint_ignored_and_raises_after_the_block_otherwise(ctrl_c_raises):
    from gvdepth_core.fleet import ctrl_c_deferred

    done = []
    with pytest.raises(KeyboardInterrupt):
        with ctrl_c_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            done.append("the block finished first")
    assert done == ["the block finished first"]
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with ctrl_c_deferred():
            os.kill(os.getpid(), signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN  # ignored before, ignored after, nothing raised
    finally:
        signal.signal(signal.SIGINT, previous)

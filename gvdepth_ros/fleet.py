"""`replay`, `evaluate` and `calibrate` over a fleet of sources: their jobs for :mod:`gvdepth_core.fleet`.

Each job plans a source into shards (a bag by receive-time spans of its images, a dataset by frame index),
runs a shard with the same per-frame code as the single-source tools (:class:`~gvdepth_ros.bags.replay.Replay`,
:func:`~gvdepth_core.evaluation.evaluate.score_sample`, :func:`~gvdepth_core.calibrate.fit_ground_plane`), and merges
the shards in plan order into the single-source report's shape, plus a per-source table.
"""
from __future__ import annotations

import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from gvdepth_core.calibrate import Calibration, PlaneFit, calibration_from_fits, fit_ground_plane
from gvdepth_core.data.base import FrameRange, with_neighbours
from gvdepth_core.evaluation.evaluate import evaluation_summary, score_sample
from gvdepth_core.fleet import FleetJob, FleetRun, Shard, ShardResult, index_shards, time_shards
from gvdepth_core.inference.predictor import PredictorSpec
from gvdepth_core.evaluation.scoring import ScoreBoard, source_table
from gvdepth_core.evaluation.video_metrics import SequenceScorer

from .bags.frames import BagError, pick_topic
from .bags.io import BagReader, concatenate_bags
from .bags.replay import FrameResult, Replay, ReplayOptions, replay_summary
from .sources import bag_path, frame_range, open_dataset


def bag_image_stamps(path: str, image_topic: str | None = None) -> list[int]:
    """Receive times of a bag's images (undecoded): what a bag's shards are planned by."""
    with BagReader([path]) as reader:
        topic = pick_topic(reader.topics, "image", image_topic)
        stamps = reader.receive_stamps(topic)
        error = reader.error
    if not stamps:
        raise BagError(f"no {topic} message could be read" + (f" ({error})" if error else ""))
    return stamps


def _merge_boards(run: FleetRun, min_depth_m: float, max_depth_m: float, key: str = "board") -> ScoreBoard:
    board = ScoreBoard(min_depth_m, max_depth_m)
    for result in run.results:
        if result.ok:
            board.add_state(result.payload[key])
    return board


def preview_frames(shard: Shard, frames: int = 3) -> int:
    """Preview frames a shard keeps: the report shows the fleet's first ones, so only each source's first shard
    keeps any (a preview is about 0.6 MB at 416x126, 5 MB at 1242x375: carried by every shard, they would
    grow a worker's memory and the driver's with the fleet's length)."""
    return frames if shard.index == 0 else 0


def source_errors(run: FleetRun) -> dict[str, str]:
    """Per failed source, why: it could not be planned, or a shard failed (the first shard's reason)."""
    errors = dict(run.failed_sources)
    for result in run.results:
        if not result.ok and result.shard.source not in errors:
            errors[result.shard.source] = f"{result.shard.label}: {result.error}"
    return errors


def fleet_sources(run: FleetRun) -> list[str]:
    """The fleet's sources in plan order, failed ones included."""
    return list(dict.fromkeys([r.shard.source for r in run.results] + [s for s, _ in run.failed_sources]))


def fleet_facts(run: FleetRun) -> dict[str, Any]:
    return {"workers": run.workers, "backend": run.backend, "shards": len(run.results),
            "shards_failed": sum(not r.ok for r in run.results), "shards_from_store": sum(r.from_store for r in run.results),
            "wall_s": run.wall_s, "ray_startup_s": run.startup_s, "worker_start_s": run.worker_start_s, "interrupted": run.interrupted,
            "frames_per_s": run.frames / run.wall_s if run.wall_s > 0 else None,
            # what a shard costs here: the basis for sizing a real cluster
            "shard_wall_s": [r.wall_s for r in run.results if r.ok and not r.from_store],
            "shard_frames": [r.frames for r in run.results if r.ok and not r.from_store],
            "shard_cpu_s": [r.cpu_s for r in run.results if r.ok and not r.from_store],
            "peak_rss_mb_per_worker": {w: max(r.peak_rss_mb for r in run.results if r.worker == w)
                                       for w in sorted({r.worker for r in run.results if r.worker and not r.from_store})}}


# ---- replay ----------------------------------------------------------------------------------------------
@dataclass
class ReplayJob(FleetJob):
    """Replay bags against their LiDAR. ``output_bags``: source -> output bag (``--write-bag``), each written as
    one part per shard under ``<output>.parts`` and joined in time order by :meth:`join_output_bags`."""

    predictor: PredictorSpec
    options: ReplayOptions
    output_bags: dict[str, str] = field(default_factory=dict)
    name: ClassVar[str] = "replay"

    def plan(self, source: str, source_index: int, shard_frames: int) -> list[Shard]:
        return time_shards(source, source_index, bag_image_stamps(source, self.options.image_topic), shard_frames)

    def start_worker(self):
        return self.predictor.build()

    def part_path(self, shard: Shard) -> Path | None:
        output = self.output_bags.get(shard.source)
        return Path(f"{output}.parts") / f"part_{shard.index:05d}" if output else None

    def run_shard(self, state, shard: Shard, progress) -> ShardResult:
        part = self.part_path(shard)
        if part is not None:
            if part.exists():  # left by an attempt whose worker died
                shutil.rmtree(part)
            part.parent.mkdir(parents=True, exist_ok=True)
        # a bag in one shard is read whole, exactly as a single-bag replay reads it
        replay = Replay([shard.source], state, self.options, span=shard.span if shard.count > 1 else None,
                        source=shard.source).run(progress=progress, write_bag=part,
                                                 preview_frames=preview_frames(shard))
        return ShardResult(shard, {"frames": replay.frames, "board": replay.board.state(),
                                   "single_board": replay.single_board.state() if replay.single_board else None,
                                   "read_errors": replay.read_errors, "video_unavailable": replay.video_unavailable},
                           frames=len(replay.frames))

    def settings(self) -> dict[str, Any]:
        options = asdict(self.options)
        if options["lidar_to_camera"] is not None:
            options["lidar_to_camera"] = np.asarray(options["lidar_to_camera"]).tolist()
        # --write-bag is not a setting: a stored shard without its output part is rerun (still_valid)
        return {"predictor": self.predictor.identity(), "options": options}

    def still_valid(self, result: ShardResult) -> bool:
        part = self.part_path(result.shard)
        return part is None or part.exists()

    def merge(self, run: FleetRun) -> tuple[dict[str, Any], list[FrameResult], ScoreBoard]:
        """(metrics.json, frames, pooled board) of the fleet: frames pooled as one replay pools them."""
        frames: list[FrameResult] = []
        read_errors: list[str] = []
        for result in run.results:
            if result.ok:
                frames += result.payload["frames"]
                read_errors += [f"{result.shard.source}: {e}" for e in result.payload["read_errors"]]
        board = _merge_boards(run, self.options.min_depth_m, self.options.max_depth_m)
        unavailable = next((r.payload.get("video_unavailable") for r in run.results
                            if r.ok and r.payload.get("video_unavailable")), "")
        single = _merge_boards(run, self.options.min_depth_m, self.options.max_depth_m, "single_board") \
            if self.options.temporal is not None else None
        summary = replay_summary(frames, board, read_errors, unavailable, single)
        summary["sources"] = source_table(summary["per_frame"], fleet_sources(run), source_errors(run))
        summary["fleet"] = fleet_facts(run)
        return summary, frames, board

    def join_output_bags(self, run: FleetRun) -> dict[str, str]:
        """Each source's parts into its output bag, in shard (time) order; sources with a failed shard keep their
        parts for a resumed run. Returns source -> output bag written."""
        written = {}
        for source, output in self.output_bags.items():
            shards = [r for r in run.results if r.shard.source == source]
            if not shards or not all(r.ok for r in shards):
                continue
            parts = [self.part_path(r.shard) for r in sorted(shards, key=lambda r: r.shard.index)]
            concatenate_bags(parts, output)
            shutil.rmtree(f"{output}.parts")
            written[source] = output
        return written


def output_bag_paths(sources: list[str], write_bag: str) -> dict[str, str]:
    """``--write-bag``: the output bag itself for one source, else a folder with one bag per source, named
    after it (an index in front where two sources share a name)."""
    if len(sources) == 1:
        return {sources[0]: write_bag}
    names = [Path(s).stem if Path(s).suffix in (".bag", ".mcap") else Path(s).name for s in sources]
    clash = len(set(names)) < len(names)
    return {s: str(Path(write_bag) / (f"{i:03d}_{n}" if clash else n)) for i, (s, n) in enumerate(zip(sources, names))}


# ---- datasets: evaluate and calibrate ---------------------------------------------------------------------
@dataclass
class DatasetJob(FleetJob):
    """Samples of datasets or bags (``params``: a bag's camera height and pitch; ``frames``: ``--frames``)."""

    params: dict[str, Any] = field(default_factory=dict)
    frames: str | None = None

    def plan(self, source: str, source_index: int, shard_frames: int) -> list[Shard]:
        bag = bag_path(source)
        if bag is not None and not self.frames:  # a bag: by receive time, like replay
            return time_shards(source, source_index, bag_image_stamps(bag), shard_frames)
        return index_shards(source, source_index, len(frame_range(open_dataset(source, self.params), self.frames)),
                            shard_frames)

    def dataset(self, shard: Shard):
        if shard.by == "time":
            return open_dataset(shard.source, self.params, span=shard.span if shard.count > 1 else None)
        return FrameRange(frame_range(open_dataset(shard.source, self.params), self.frames), *shard.span)

    def source_files(self, source: str) -> list[Path]:
        return super().source_files(bag_path(source) or source)


def _skipped_frames(dataset, source: str) -> list[dict[str, Any]]:
    """A bag's frames that are no sample (no CameraInfo, scan or TF), as per_frame entries: counted, not dropped."""
    return [{"bag": source, "name": name, "status": "skipped", "reason": reason, "gt_points": 0}
            for name, reason in getattr(dataset, "skipped", ())]


@dataclass
class EvaluateJob(DatasetJob):
    predictor: PredictorSpec = field(default_factory=PredictorSpec)
    garg_crop: bool = False
    min_depth_m: float = 1e-3
    name: ClassVar[str] = "evaluate"

    def start_worker(self):
        return self.predictor.build()

    def run_shard(self, state, shard: Shard, progress) -> ShardResult:
        dataset = self.dataset(shard)
        board = ScoreBoard(self.min_depth_m, self.predictor.max_depth_m, preview_frames=preview_frames(shard))
        per_frame, sequence = [], SequenceScorer(self.predictor.max_depth_m)
        for sample in with_neighbours(dataset):  # a shard's first frame has no TAE: its previous one is elsewhere
            per_frame.append({"bag": shard.source, **score_sample(state, board, sample, garg_crop=self.garg_crop,
                                                                  sequence=sequence)})
            progress(len(per_frame))
        per_frame += _skipped_frames(dataset, shard.source)
        return ShardResult(shard, {"per_frame": per_frame, "board": board.state()}, frames=len(per_frame))

    def settings(self) -> dict[str, Any]:
        return {"predictor": self.predictor.identity(), "params": self.params, "frames": self.frames,
                "garg_crop": self.garg_crop, "min_depth_m": self.min_depth_m}

    def merge(self, run: FleetRun) -> tuple[dict[str, Any], ScoreBoard]:
        per_frame = [f for r in run.results if r.ok for f in r.payload["per_frame"]]
        board = _merge_boards(run, self.min_depth_m, self.predictor.max_depth_m)
        summary = evaluation_summary(per_frame, board)
        summary["sources"] = source_table(per_frame, fleet_sources(run), source_errors(run))
        summary["fleet"] = fleet_facts(run)
        return summary, board


@dataclass
class CalibrateJob(DatasetJob):
    max_depth_m: float = 20.0
    inlier_m: float = 0.02
    name: ClassVar[str] = "calibrate"

    def run_shard(self, state, shard: Shard, progress) -> ShardResult:
        dataset = self.dataset(shard)
        fits: list[PlaneFit] = []
        for sample in dataset:
            fit = fit_ground_plane(sample.lidar_in_camera(), name=sample.name, max_depth_m=self.max_depth_m,
                                   inlier_m=self.inlier_m)
            if self.params.get("ground_frame"):  # the robot description's mounting, to hold the fit against
                fit.tf_mounting = (sample.camera.height_m, sample.camera.pitch_rad)
            fits.append(fit)
            progress(len(fits))
        skipped = list(getattr(dataset, "skipped", ()))
        return ShardResult(shard, {"fits": fits, "skipped": skipped}, frames=len(fits) + len(skipped))

    def settings(self) -> dict[str, Any]:
        return {"params": self.params, "frames": self.frames, "max_depth_m": self.max_depth_m, "inlier_m": self.inlier_m}

    def merge(self, run: FleetRun) -> tuple[Calibration, dict[str, Any]]:
        """The calibration over every frame of the fleet (raises ValueError when none gave a plane), and its JSON
        with ``bag`` in each per-frame entry and the per-source table (each source's own h and θ)."""
        fits, bags, frames = [], [], []
        for result in run.results:
            if not result.ok:
                continue
            source = result.shard.source
            fits += result.payload["fits"]
            bags += [source] * len(result.payload["fits"])
            frames += [{"bag": source, "status": "scored" if f.ok else "skipped", "reason": f.status}
                       for f in result.payload["fits"]]
            frames += [{"bag": source, "status": "skipped", "reason": reason} for _, reason in result.payload["skipped"]]
        calibration = calibration_from_fits(fits)
        report = calibration.to_json()
        for entry, bag in zip(report["per_frame"], bags):
            entry["bag"] = bag
        report["sources"] = source_table(frames, fleet_sources(run), source_errors(run))
        for row in report["sources"]:
            own = [f for f, b in zip(fits, bags) if b == row["source"]]
            try:
                mine = calibration_from_fits(own)
                row["height_m"], row["pitch_rad"] = mine.height_m, mine.pitch_rad
            except ValueError:
                row["height_m"] = row["pitch_rad"] = float("nan")
        report["skipped"] = [{"bag": r.shard.source, "name": n, "reason": why}
                             for r in run.results if r.ok for n, why in r.payload["skipped"]]
        report["fleet"] = fleet_facts(run)
        return calibration, report

#!/usr/bin/env python3
"""Temporal depth (`temporal: true`): each frame fused with the ones before through the camera's motion, against
the single-frame depth on the same frames; writes docs/results/temporal.{md,json}.

    python bench/temporal.py [--checkpoint PATH] [--sets city,sfnd,train] [--out PATH]

Per set and mode: fused A.Rel over all LiDAR pixels, ground / obstacles / near obstacles (pixels pooled), TAE (each
map moved into the next frame by the ego-motion), the share of LiDAR pixels with a published depth at the
checkpoint's σ/D gate, the frames on which near obstacles got worse (by more than 0.01), and the median cost per
frame of each stage. Modes: the single frame; the filter with motion stereo, the motion from ``/tf`` (the drive's
OXTS, as a bag carries it), from odometry (the drive's LiDAR scans registered by ICP) and from the camera alone;
the ablation: the filter alone, motion stereo alone. The camera-alone scale: the visual steps' translation against
the OXTS motion between the same frames.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from provenance import REPO, head_commit, write_report

from gvdepth_core.data.base import FrameRange
from gvdepth_core.data.kitti import KittiRaw
from gvdepth_core.evaluation.evaluate import evaluate
from gvdepth_core.evaluation.scoring import RegionPool, RegionSplit, ScoreBoard, pixel_heights
from gvdepth_core.inference.checkpoint import BUNDLED_CHECKPOINT
from gvdepth_core.inference.predictor import Predictor
from gvdepth_core.temporal.depth_filter import FilterConfig
from gvdepth_core.temporal.temporal_depth import TemporalDepth

RAW = REPO.parent / "shared" / "data" / "kitti_raw" / "2011_09_26"
CITY, SFND = RAW / "2011_09_26_drive_0005_sync", RAW / "2011_09_26_drive_sfnd_sync"


@dataclass(frozen=True)
class Mode:
    name: str
    #: None: the single frame
    config: FilterConfig | None = None
    ego_motion: str = "tf"
    #: where the poses come from: the reader's ``ego_motion`` (oxts, lidar)
    track: str = "oxts"


FILTER = FilterConfig()
MODES = {
    "single": Mode("single frame"),
    "tf": Mode("filter + motion stereo, /tf", FILTER),
    "odom": Mode("filter + motion stereo, odometry", FILTER, "odom", "lidar"),
    "visual": Mode("filter + motion stereo, camera alone", FILTER, "visual"),
    "filter": Mode("filter alone, /tf", replace(FILTER, stereo=None)),
    "stereo": Mode("motion stereo alone, /tf", replace(FILTER, propagate=False)),
}


@dataclass(frozen=True)
class FrameSet:
    name: str
    drive: Path
    first: int
    last: int
    modes: tuple[str, ...]
    #: frames the default model trained on (the fit, not accuracy)
    trained: bool = False
    #: the camera's (height m, pitch rad); None: the reader's (KITTI's 1.65 m, level), as real_accuracy scores it
    mounting: tuple[float, float] | None = None


#: the validation stretches (later than every training frame) and a training stretch of v2 (sfnd 0-54)
SETS = {
    "city": FrameSet("city 90-109", CITY, 90, 109, ("single", "tf", "odom", "visual", "filter", "stereo")),
    "sfnd": FrameSet("sfnd 60-76", SFND, 60, 76, ("single", "odom", "visual")),
    "train": FrameSet("train: sfnd 35-54", SFND, 35, 54, ("single", "odom", "visual"), trained=True),
    # the paper's calibration of KITTI's camera (params/kitti.yaml): 1.659 m, 0.664° down. The camera-alone scale
    # comes from the ground's h/θ depth, which a level pitch puts 7-14% too far at 10-20 m
    "city_calibrated": FrameSet("city 90-109, params/kitti.yaml's mounting", CITY, 90, 109, ("single", "tf", "visual"),
                                mounting=(1.659, -0.011589)),
}


@dataclass
class FrameTally:
    """What the standard report does not say: per frame, near obstacles' A.Rel and the published share."""

    gate: float
    temporal: TemporalDepth | None = None
    near: list[float] = field(default_factory=list)
    published: list[float] = field(default_factory=list)
    network_ms: list[float] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)
    #: (previous stamp, stamp, current_from_previous) of each frame the camera alone gave a motion for
    visual_steps: list[tuple[int, int, np.ndarray]] = field(default_factory=list)

    def __call__(self, sample, pred, mask) -> None:
        self.network_ms.append(pred.inference_ms)
        last = self.temporal.last if self.temporal is not None else None
        if last is not None and last.visual is not None and last.visual.current_from_previous is not None and self.stamps:
            self.visual_steps.append((self.stamps[-1], sample.stamp_ns, last.visual.current_from_previous))
        self.stamps.append(sample.stamp_ns)
        index = np.flatnonzero(mask)
        g = sample.depth.reshape(-1)[index].astype(np.float64)
        pool = RegionPool(RegionSplit())
        values = ScoreBoard._region_values(pred, index, sample.camera, None)
        pool.score(g, values, pixel_heights(index, g, sample.camera), 1e-3, 80.0)
        near = pool.summary().get("near_obstacles", {}).get("fused")
        self.near.append(near["abs_rel"] if near else float("nan"))
        self.published.append(float(np.isfinite(pred.gated_depth(self.gate).reshape(-1)[index]).mean()) if len(index)
                              else float("nan"))


def run_mode(predictor: Predictor, frame_set: FrameSet, mode: Mode) -> dict:
    mounting = {} if frame_set.mounting is None else dict(zip(("height_m", "pitch_rad"), frame_set.mounting))
    dataset = FrameRange(KittiRaw(frame_set.drive, ego_motion=mode.track, **mounting), frame_set.first, frame_set.last)
    if mode.config is not None and mode.ego_motion != "visual" and dataset.ego_motion() is None:
        return {"skipped": f"{frame_set.drive.name} records no {mode.track} ego-motion"}
    temporal = TemporalDepth(mode.config, mode.ego_motion) if mode.config is not None else None
    tally = FrameTally(predictor.recommended_gate or 0.0, temporal)
    start = time.perf_counter()
    summary, _ = evaluate(predictor, dataset, on_frame=tally, temporal=temporal,
                          pose_source="odom" if mode.ego_motion == "odom" else "tf")
    seconds = time.perf_counter() - start
    regions = summary["regions"]
    per_frame = summary["per_frame"]
    diagnostics = [f.get("temporal", {}) for f in per_frame]
    row = {"mode": mode.name, "frames": summary["frames_scored"], "seconds": round(seconds, 1),
           "all": summary["metrics"]["fused"]["abs_rel"],
           **{region: regions.get(region, {}).get("fused", {}).get("abs_rel") for region in
              ("ground", "obstacles", "near_obstacles")},
           "tae": summary["video"].get("tae"), "photometric_above_lidar": summary["video"].get("photometric_above_lidar"),
           "published": float(np.nanmean(tally.published)),
           "near_per_frame": tally.near, "published_per_frame": tally.published,
           "network_ms": float(np.median(tally.network_ms))}
    if temporal is not None:
        for stage in ("visual_ms", "filter_ms", "stereo_ms", "temporal_ms"):
            values = [d[stage] for d in diagnostics if stage in d]
            row[stage] = float(np.median(values)) if values else None
        row["sources"] = dict(temporal.sources)
        row["resets"] = [d.get("reset", "") for d in diagnostics]
        row["history_share"] = float(np.mean([d.get("history_share", 0.0) for d in diagnostics]))
        row["stereo_pixels"] = float(np.mean([d.get("stereo_pixels", 0) for d in diagnostics]))
        if mode.ego_motion == "visual":
            row["visual_scale"] = visual_scale(frame_set, tally.visual_steps)
    return row


def visual_scale(frame_set: FrameSet, steps: list[tuple[int, int, np.ndarray]]) -> dict | None:
    """The camera-alone translation over the frames against OXTS's (None without OXTS)."""
    track = KittiRaw(frame_set.drive).ego_motion()
    if track is None or not steps:
        return None
    visual, reference = [], []
    for (stamp_a, stamp_b, current_from_previous) in steps:
        oxts = track.motion(stamp_a, stamp_b)  # previous-camera points into the current camera
        visual.append(float(np.linalg.norm(current_from_previous[:3, 3])))
        reference.append(float(np.linalg.norm(oxts[:3, 3])))
    ratio = sum(visual) / max(sum(reference), 1e-9)
    per_step = np.array(visual) / np.maximum(np.array(reference), 1e-9)
    return {"steps": len(steps), "distance_m": sum(visual), "oxts_distance_m": sum(reference), "ratio": ratio,
            "step_ratio_median": float(np.median(per_step)), "step_ratio_p90_error": float(np.percentile(np.abs(per_step - 1), 90))}


def fmt(value, digits=3) -> str:
    return "–" if value is None or (isinstance(value, float) and not np.isfinite(value)) else f"{value:.{digits}f}"


def table(report: dict) -> list[str]:
    lines = []
    for set_name, rows in report["sets"].items():
        single = rows.get("single", {})
        lines += ["", f"### {set_name}", "",
                  "| mode | all | ground | obstacles | near obstacles | TAE | photometric above the LiDAR | published at the gate | near worse (frames) | ms: visual / filter (stereo) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for key, row in rows.items():
            if "skipped" in row:
                lines.append(f"| {MODES[key].name} | skipped: {row['skipped']} ||||||||")
                continue
            worse = "–"
            if key != "single" and single:
                worse = str(sum(1 for a, b in zip(row["near_per_frame"], single["near_per_frame"])
                                if np.isfinite(a) and np.isfinite(b) and a > b + 0.01))
            cost = "–" if row.get("filter_ms") is None else \
                f"{fmt(row['visual_ms'], 1)} / {fmt(row['filter_ms'], 1)} ({fmt(row['stereo_ms'], 1)})"
            lines.append(f"| {row['mode']} | {fmt(row['all'])} | {fmt(row['ground'])} | {fmt(row['obstacles'])} | "
                         f"{fmt(row['near_obstacles'])} | {fmt(row['tae'])} | {fmt(row.get('photometric_above_lidar'), 4)} | "
                         f"{row['published']:.1%} | {worse} | {cost} |")
        scale = rows.get("visual", {}).get("visual_scale")
        if scale:
            lines += ["", f"Camera alone: {scale['steps']} steps, {scale['distance_m']:.2f} m against OXTS's "
                          f"{scale['oxts_distance_m']:.2f} m (ratio {scale['ratio']:.3f}; per step median "
                          f"{scale['step_ratio_median']:.3f}, 90th percentile error {scale['step_ratio_p90_error']:.1%})."]
    return lines


def targets(report: dict) -> list[str]:
    """The issue's targets on the held-out city frames, each measured and met or missed."""
    rows = []

    def add(what, measured, target, met):
        rows.append(f"| {what} | {measured} | {target} | {'yes' if met else '**no**'} |")

    for set_name in ("city 90-109", "city 90-109, params/kitti.yaml's mounting"):
        modes = report["sets"].get(set_name, {})
        single, tf, visual = modes.get("single"), modes.get("tf"), modes.get("visual")
        if not (single and tf):
            continue
        add(f"{set_name}, /tf: all", f"{tf['all']:.3f} (single {single['all']:.3f})", "≤ 0.15", tf["all"] <= 0.15)
        add(f"{set_name}, /tf: near obstacles", f"{tf['near_obstacles']:.3f} (single {single['near_obstacles']:.3f})",
            "≤ 0.28", tf["near_obstacles"] <= 0.28)
        worse = sum(1 for a, b in zip(tf["near_per_frame"], single["near_per_frame"]) if a > b + 0.01)
        add(f"{set_name}, /tf: frames whose near obstacles got worse (by > 0.01)", str(worse), "0", worse == 0)
        add(f"{set_name}, /tf: TAE", f"{tf['tae']:.3f} (single {single['tae']:.3f})", "≤ 0.06", tf["tae"] <= 0.06)
        add(f"{set_name}, /tf: LiDAR pixels published at the gate", f"{tf['published']:.1%} (single "
            f"{single['published']:.1%})", "≥ single frame", tf["published"] >= single["published"])
        if visual:
            add(f"{set_name}, camera alone: all against /tf", f"{visual['all']:.3f} / {tf['all']:.3f}", "within 0.02",
                abs(visual["all"] - tf["all"]) <= 0.02)
            scale = visual.get("visual_scale")
            if scale:
                add(f"{set_name}, camera alone: distance against OXTS's", f"{scale['ratio']:.3f}", "within 5%",
                    abs(scale["ratio"] - 1) <= 0.05)
    if not rows:
        return []
    return ["", "## Targets", "", "| what | measured | target | met |", "|---|---|---|---|", *rows]


def render(report: dict, threads: int) -> list[str]:
    lines = ["# Temporal depth: the filter over the camera's motion against single frames", "",
             f"Made by `python bench/temporal.py` at commit {report['commit']} ({report['date']}), model "
             f"`{Path(report['checkpoint']).name}` at its default height and σ/D gate ({report['gate']}), {threads} "
             "threads. Fused A.Rel, 1e-3-80 m, no median scaling; regions pooled over pixels (ground: within 0.15 m "
             "of the h/θ plane; obstacles ≥ 0.3 m above it and < 40 m; near: < 20 m). `train:` frames are training "
             "frames of the model (its fit, not accuracy); the others none was trained on. ms: median per frame."]
    lines += targets(report)
    lines += table(report)
    if report.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in report["notes"]]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(BUNDLED_CHECKPOINT))
    parser.add_argument("--sets", default=",".join(SETS), help=f"comma-separated, of {', '.join(SETS)}")
    parser.add_argument("--modes", default=None, help=f"comma-separated subset of {', '.join(MODES)}")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=str(REPO / "docs" / "results" / "temporal"))
    parser.add_argument("--notes", help="a text file of notes to add (one a line)")
    parser.add_argument("--table-only", action="store_true", help="rewrite the markdown from the stored JSON and notes")
    args = parser.parse_args(argv)
    out = Path(args.out)
    notes = [n.strip() for n in Path(args.notes).read_text().splitlines() if n.strip()] if args.notes else None
    if args.table_only:
        report = json.loads(out.with_suffix(".json").read_text())
        if notes is not None:
            report["notes"] = notes
            out.with_suffix(".json").write_text(json.dumps(report, indent=1, default=float))
        out.with_suffix(".md").write_text("\n".join(render(report, report.get("threads", args.threads))) + "\n")
        return 0
    unknown = [s for s in args.sets.split(",") if s not in SETS]
    if unknown:
        parser.error(f"unknown sets {unknown}: {', '.join(SETS)}")
    predictor = Predictor(args.checkpoint, threads=args.threads, warn=lambda _: None)
    wanted = set(args.modes.split(",")) if args.modes else set(MODES)
    report = {"checkpoint": str(args.checkpoint), "commit": head_commit(), "date": time.strftime("%Y-%m-%d"),
              "gate": predictor.recommended_gate, "filter": repr(FILTER), "threads": args.threads, "sets": {},
              **({"notes": notes} if notes else {})}
    for key in args.sets.split(","):
        frame_set = SETS[key]
        if not frame_set.drive.exists():
            print(f"{frame_set.drive} is absent: {frame_set.name} skipped")
            continue
        rows = {}
        for mode_key in frame_set.modes:
            if mode_key in wanted or mode_key == "single":
                print(f"{frame_set.name}: {MODES[mode_key].name}", flush=True)
                rows[mode_key] = run_mode(predictor, frame_set, MODES[mode_key])
        report["sets"][frame_set.name] = rows
    if not report["sets"]:
        print("no KITTI raw drive under ../shared/data: nothing to measure")
        return 1
    write_report(out, report, render(report, args.threads))
    return 0


if __name__ == "__main__":
    sys.exit(main())

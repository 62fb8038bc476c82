"""`gvdepth evaluate`: a checkpoint on a dataset, scored per cue with the same report shape as replay."""
from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..data.base import DepthDataset, Sample, with_neighbours
from .metrics import valid_mask
from ..inference.predictor import Prediction, Predictor
from .scoring import CUES, ScoreBoard, format_report, skipped_reasons
from .video_metrics import SequenceScorer, video_summary
from ..temporal.temporal_depth import TemporalDepth


def score_sample(predictor: Predictor, board: ScoreBoard, sample: Sample, *, garg_crop: bool = False,
                 on_frame: Callable[[Sample, Prediction, np.ndarray], None] | None = None,
                 sequence: SequenceScorer | None = None,
                 temporal: Callable[[Sample, Prediction], tuple[Prediction, dict]] | None = None) -> dict[str, Any]:
    """Predict and score one sample: its ``per_frame`` entry. The one per-frame function of ``evaluate``, in
    process or on a fleet's workers. A sample with video sources is also scored by ``sequence`` (the photometric
    error and the TAE: ``video`` in the entry). ``temporal`` turns the frame's prediction into the one scored (the
    temporal filter's) and says what it did (``temporal`` in the entry)."""
    pred = predictor.predict(sample.image, sample.camera, "rgb8")
    temporal_info = None
    if temporal is not None:
        pred, temporal_info = temporal(sample, pred)
    video = sequence.score(sample, pred.depth) if sequence is not None and sample.sources else None
    mask = valid_mask(sample.depth, board.min_depth_m, board.max_depth_m, garg_crop)
    if on_frame is not None:
        on_frame(sample, pred, mask)
    metrics = board.score(pred, sample.depth, mask, sample.image, sample.camera,
                          predictor.layout_prior) if mask.any() else {}
    return {"name": sample.name, "status": "scored" if metrics else "skipped",
            "reason": "" if metrics else "no valid ground truth", "gt_points": int(mask.sum()),
            **{cue: metrics.get(cue) for cue in CUES}, **({"video": video} if video else {}),
            **({"temporal": temporal_info} if temporal_info is not None else {})}


def temporal_hook(temporal: TemporalDepth, track=None, pose_source: str = "tf"
                  ) -> Callable[[Sample, Prediction], tuple[Prediction, dict]]:
    """``score_sample``'s ``temporal``: each sample's prediction through ``temporal`` with its pose from ``track``
    (a :class:`~gvdepth_core.geometry.poses.PoseTrack`; None or a stamp it does not cover: no pose), given as
    ``pose_source`` ("tf" or "odom")."""
    from ..geometry.poses import EgoMotionError

    def run(sample: Sample, pred: Prediction) -> tuple[Prediction, dict]:
        pose = None
        if track is not None:
            try:
                pose = track.at(sample.stamp_ns)
            except EgoMotionError:
                pose = None
        frame = temporal.update(pred, sample.stamp_ns, sample.image, pose, pose_source)
        return frame.prediction, frame.diagnostics()
    return run


def evaluation_summary(per_frame: list[dict[str, Any]], board: ScoreBoard) -> dict[str, Any]:
    """metrics.json of an evaluation: a mean over every scored frame, pixels pooled (one dataset or a fleet)."""
    scored = [f for f in per_frame if f["status"] == "scored"]
    return {"frames_total": len(per_frame), "frames_scored": len(scored), "skipped_reasons": skipped_reasons(per_frame),
            "metrics": board.mean_metrics([{c: f[c] for c in CUES if f.get(c)} for f in scored]),
            "depth_bins": board.depth_bins(), "uncertainty": board.uncertainty(), "regions": board.region_table(),
            "video": video_summary(per_frame), "per_frame": per_frame}  # video: camera-only frames too


def evaluate(predictor: Predictor, dataset: DepthDataset, *, garg_crop: bool = False, min_depth_m: float = 1e-3,
             max_depth_m: float = 80.0, progress: Callable[[int], None] | None = None,
             on_frame: Callable[[Sample, Prediction, np.ndarray], None] | None = None,
             temporal: TemporalDepth | None = None, pose_source: str = "tf") -> tuple[dict[str, Any], ScoreBoard]:
    """Score ``predictor`` on every frame of ``dataset``. ``on_frame(sample, prediction, mask)`` sees each frame
    with its scored-pixel mask, for analyses beyond the standard report (ground pixels, sky). A dataset with
    ego-motion is scored on video too (:func:`~gvdepth_core.data.base.with_neighbours`). With ``temporal`` the
    frames, in order, go through the temporal filter and its depth is what is scored; the dataset's ego-motion
    (OXTS: what a bag carries as /tf; a LiDAR track: odometry) is its pose as ``pose_source``, unless
    ``temporal.ego_motion`` is ``visual``."""
    board = ScoreBoard(min_depth_m, max_depth_m)
    track = dataset.ego_motion() if temporal is not None and hasattr(dataset, "ego_motion") else None
    dataset = with_neighbours(dataset)
    sequence = SequenceScorer(max_depth_m)
    hook = temporal_hook(temporal, track, pose_source) if temporal is not None else None
    per_frame = []
    for i, sample in enumerate(dataset):
        per_frame.append(score_sample(predictor, board, sample, garg_crop=garg_crop, on_frame=on_frame,
                                      sequence=sequence, temporal=hook))
        if progress:
            progress(i + 1)
    return evaluation_summary(per_frame, board), board


def write_evaluation(summary: dict[str, Any], board: ScoreBoard, out_dir: str | Path, title: str) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"metrics": out / "metrics.json", "report": out / "report.md"}
    paths["metrics"].write_text(json.dumps(summary, indent=2, default=float))
    paths["report"].write_text(format_report(summary, title))
    paths.update(board.write_plots(out))
    return paths

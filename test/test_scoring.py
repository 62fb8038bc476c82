import numpy as np
import pytest

from gvdepth_core.geometry import Camera
from gvdepth_core.metrics import compute_metrics
from gvdepth_core.predictor import Prediction
from gvdepth_core.scoring import ScoreBoard


def _prediction(maps: dict[str, np.ndarray]) -> Prediction:
    h, w = maps["depth"].shape
    camera = Camera(fx=100.0, fy=100.0, cx=w / 2, cy=h / 2, width=w, height=h, height_m=1.6, pitch_rad=0.0)
    return Prediction(maps, camera, camera, 1.0)


def test_scores_on_the_masked_pixels_equal_full_image_metrics():
    rng = np.random.default_rng(3)
    shape = (40, 60)
    gt = np.where(rng.random(shape) < 0.1, rng.uniform(2, 70, shape), np.nan).astype(np.float32)
    maps = {name: (gt * rng.uniform(0.7, 1.3, shape)).astype(np.float32) + rng.uniform(0, 1, shape).astype(np.float32)
            for name in ("depth", "depth_focal", "depth_vertical", "sigma_focal", "sigma_vertical")}
    maps["depth_focal"][::3] = np.nan  # NaN predictions count at max depth
    maps["depth_vertical"][:] = np.nan  # a model without this cue
    mask = np.isfinite(gt) & (rng.random(shape) < 0.8)
    board = ScoreBoard(1e-3, 80.0)
    metrics = board.score(_prediction(maps), gt, mask)
    assert set(metrics) == {"fused", "focal"}
    for cue, name in (("fused", "depth"), ("focal", "depth_focal")):
        expected = compute_metrics(maps[name], gt, mask).as_dict()
        assert metrics[cue] == pytest.approx(expected, rel=1e-6)
    bins = board.depth_bins()
    assert sum(b["count"] for b in bins["fused"]) == mask.sum()


def test_boards_pooled_from_parts_equal_one_board_and_the_exact_gate_table():
    from gvdepth_core.metrics import gate_table

    rng = np.random.default_rng(9)
    shape = (30, 50)
    frames = []
    for _ in range(6):
        gt = np.where(rng.random(shape) < 0.3, rng.uniform(2, 70, shape), np.nan).astype(np.float32)
        maps = {n: (np.nan_to_num(gt, nan=10) * rng.uniform(0.6, 1.4, shape)).astype(np.float32)
                for n in ("depth", "depth_focal", "depth_vertical")}
        maps.update({n: rng.uniform(0.1, 8, shape).astype(np.float32) for n in ("sigma_focal", "sigma_vertical")})
        frames.append((_prediction(maps), gt, np.isfinite(gt)))
    whole = ScoreBoard()
    for pred, gt, mask in frames:
        whole.score(pred, gt, mask)
    pooled = ScoreBoard()
    for part in (frames[:1], frames[1:4], frames[4:]):
        board = ScoreBoard()
        for pred, gt, mask in part:
            board.score(pred, gt, mask)
        pooled.add_state(board.state())
    assert pooled.uncertainty() == whole.uncertainty() and pooled.depth_bins() == whole.depth_bins()
    p = np.concatenate([f[0].depth[f[2]] for f in frames]).astype(np.float64)
    g = np.concatenate([f[1][f[2]] for f in frames]).astype(np.float64)
    s = np.concatenate([f[0].sigma[f[2]] for f in frames]).astype(np.float64)
    exact = gate_table(p, g, s / p)
    for row, want in zip(whole.uncertainty()["fused"]["gate"], exact):
        assert row == pytest.approx(want, rel=1e-6)
    bins = whole.depth_bins()["fused"]
    near = (g < 10)
    assert bins[0]["count"] == near.sum() and bins[0]["abs_rel"] == pytest.approx(np.mean(np.abs(p - g)[near] / g[near]))

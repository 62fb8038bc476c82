"""bench/ground_head.py: the seen ground leaves out the LiDAR returns the camera cannot see, and only those."""
from types import SimpleNamespace

import numpy as np

from gvdepth_core.data.base import Sample

from conftest import load_bench, road_with_a_car

def test_the_seen_ground_leaves_out_the_road_seen_over_a_car(monkeypatch):
    camera, depth = road_with_a_car()  # two road returns the LiDAR saw over a car at 10 m
    ground = camera.ground_depth(np.arange(240))
    # the prediction: the analytic ground everywhere (a perfect ground), the car where the camera sees it
    predicted = np.repeat(np.nan_to_num(ground, nan=80.0, posinf=80.0)[:, None], 160, axis=1)
    predicted[160:220, 40:80] = 10.0
    sample = Sample("road", np.zeros((240, 160, 3), np.uint8), camera, depth)
    bench = load_bench("ground_head")
    share = bench.AnalyticShare()
    share(sample, SimpleNamespace(depth=predicted), np.isfinite(depth))
    summary = share.summary()
    # the seen ground is exact (the car's lowest rows, within 0.15 m of the plane, count as ground and are seen)
    assert summary["ground_seen"] < 1e-6
    assert summary["analytic_seen"] < 0.01
    # left out: the two hidden returns, and a few road returns within 4 px beside the car (the window's cost)
    ground_pixels = int(np.isfinite(depth).sum() - np.sum(depth == 10.0))
    assert 2 / ground_pixels <= summary["ground_hidden"] < 0.05
    # without the screen the same pixels carry the car's 10 m against the 14-17 m of the road behind it
    monkeypatch.setattr(bench, "hidden_returns", lambda depth: np.zeros(depth.shape, bool))
    unscreened = bench.AnalyticShare()
    unscreened(sample, SimpleNamespace(depth=predicted), np.isfinite(depth))
    assert unscreened.summary()["ground_hidden"] == 0.0
    assert unscreened.summary()["ground_seen"] > 1e-4  # two pixels 30-40% off, among ~2000

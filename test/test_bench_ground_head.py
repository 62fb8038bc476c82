"""bench/ground_head.py: the seen ground leaves out the LiDAR returns the camera cannot see, and only those."""
import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from gvdepth_core.data.base import Sample
from gvdepth_core.geometry import Camera

REPO = Path(__file__).resolve().parents[1]


def _bench():
    sys.path.insert(0, str(REPO / "bench"))  # it imports real_accuracy's helpers by name
    spec = importlib.util.spec_from_file_location("ground_head_bench", REPO / "bench" / "ground_head.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_seen_ground_leaves_out_the_road_seen_over_a_car():
    # a flat road (camera 1.65 m up, f 720, horizon near row 100: about 1188 m / (row - 100)), a car's rear at
    # 10 m, and two road returns the LiDAR saw over the car, where the camera sees the car
    camera = Camera(fx=720.0, fy=720.0, cx=80.0, cy=100.0, width=160, height=240, height_m=1.65, pitch_rad=0.0)
    ground = camera.ground_depth(np.arange(240))
    depth = np.full((240, 160), np.nan)
    rows = np.arange(104, 240, 2)
    depth[rows, ::3] = ground[rows, None]
    depth[160:220, 40:80] = np.nan
    depth[160:220:2, 40:80:3] = 10.0
    hidden = [(170, 58), (190, 61)]
    for v, u in hidden:
        depth[v, u] = ground[v]
    # the prediction: the analytic ground everywhere (a perfect ground), the car where the camera sees it
    predicted = np.repeat(np.nan_to_num(ground, nan=80.0, posinf=80.0)[:, None], 160, axis=1)
    predicted[160:220, 40:80] = 10.0
    sample = Sample("road", np.zeros((240, 160, 3), np.uint8), camera, depth)
    bench = _bench()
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
    bench.hidden_returns = lambda depth: np.zeros(depth.shape, bool)
    unscreened = bench.AnalyticShare()
    unscreened(sample, SimpleNamespace(depth=predicted), np.isfinite(depth))
    assert unscreened.summary()["ground_hidden"] == 0.0
    assert unscreened.summary()["ground_seen"] > 1e-4  # two pixels 30-40% off, among ~2000

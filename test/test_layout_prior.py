import math

import numpy as np
import pytest

from gvdepth_core.data.base import Sample
from gvdepth_core.geometry.formulas import Camera
from gvdepth_core.inference.layout_prior import LayoutPrior, angle_below_horizon


def _ground_sample(camera: Camera, wall_m: float | None = None) -> Sample:
    """Every pixel below the horizon sees the ground plane; above it, a wall ``wall_m`` ahead (or nothing)."""
    v = np.arange(camera.height, dtype=np.float64)[:, None]
    y = (v - camera.cy) / camera.fy
    g = y * math.cos(camera.pitch_rad) - math.sin(camera.pitch_rad)
    with np.errstate(divide="ignore"):
        depth = np.where(g > 1e-3, camera.height_m / g, np.nan if wall_m is None else wall_m)
    depth = np.repeat(depth, camera.width, axis=1).astype(np.float32)
    return Sample("ground", np.zeros((camera.height, camera.width, 3), np.uint8), camera, depth)


def test_angle_below_horizon_is_zero_on_the_horizon_and_grows_downward():
    camera = Camera(500.0, 500.0, 320.0, 240.0, 640, 480, 1.5, math.radians(2.0))
    horizon = camera.horizon_row
    assert angle_below_horizon(np.array([horizon]), camera)[0] == pytest.approx(0.0, abs=1e-9)
    # θ > 0 puts the horizon below the image centre (the camera looks up): a ray 10° below the optical axis is
    # 8° below the horizon
    row = camera.cy + camera.fy * math.tan(math.radians(10.0))
    assert angle_below_horizon(np.array([row]), camera)[0] == pytest.approx(8.0, abs=1e-6)


def test_a_prior_fitted_on_flat_ground_gives_the_ground_depth_on_another_camera():
    fit_on = [_ground_sample(Camera(700.0, 700.0, 600.0, 180.0, 1200, 370, 1.65, 0.0), wall_m=30.0),
              _ground_sample(Camera(700.0, 700.0, 600.0, 190.0, 1200, 370, 1.65, math.radians(-1.0)), wall_m=30.0)]
    prior = LayoutPrior.fit(fit_on)
    assert prior.frames == 2
    # another camera, height and pitch: the prior is in camera heights per angle, so it transfers
    other = Camera(1000.0, 1000.0, 480.0, 300.0, 960, 600, 2.2, math.radians(1.0))
    rows = np.arange(int(other.horizon_row) + 60, other.height)
    rows = rows[angle_below_horizon(rows, other) < 14.0]  # within the angles the fitting frames saw
    truth = _ground_sample(other).depth[rows, 0]
    rel = np.abs(prior.depth(rows, other) - truth) / truth
    assert np.median(rel) < 0.01 and rel.max() < 0.03  # within the 0.25° bins
    # above the horizon it knows the wall (30 m at 1.65 m = 18.2 heights)
    assert prior.depth(np.array([other.horizon_row - 100]), other)[0] == pytest.approx(30.0 / 1.65 * 2.2, rel=1e-6)
    depth_map = prior.depth_map(other)
    assert depth_map.shape == (other.height, other.width) and np.isfinite(depth_map).all()


def test_the_prior_round_trips_through_a_checkpoint_and_refuses_other_bins(tmp_path):
    from gvdepth_core.inference.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from gvdepth_core.model import build_model

    prior = LayoutPrior.fit([_ground_sample(Camera(700.0, 700.0, 600.0, 180.0, 1200, 370, 1.65, 0.0), wall_m=20.0)])
    again = LayoutPrior.from_dict(prior.to_dict())
    assert np.array_equal(again.depth_over_height, prior.depth_over_height)
    model = build_model(backbone="tiny", encoder_weights=None)
    model.layout_prior = prior
    loaded = load_checkpoint(save_checkpoint(tmp_path / "m.pt", model))
    assert np.allclose(loaded.layout_prior.depth_over_height, prior.depth_over_height)
    model.layout_prior = None
    assert load_checkpoint(save_checkpoint(tmp_path / "none.pt", model)).layout_prior is None
    bad = {**prior.to_dict(), "angle_step_deg": 0.5}
    with pytest.raises(ValueError, match="bins"):
        LayoutPrior.from_dict(bad)
    import torch

    data = torch.load(tmp_path / "m.pt", weights_only=True)
    data["layout_prior"]["depth_over_height"] = data["layout_prior"]["depth_over_height"][:-3]
    torch.save(data, tmp_path / "broken.pt")
    with pytest.raises(CheckpointError, match="layout prior"):
        load_checkpoint(tmp_path / "broken.pt")


def test_no_depth_is_a_clear_error():
    camera = Camera(700.0, 700.0, 600.0, 180.0, 60, 40, 1.65, 0.0)
    empty = Sample("empty", np.zeros((40, 60, 3), np.uint8), camera, np.full((40, 60), np.nan, np.float32))
    with pytest.raises(ValueError, match="no sample with depth"):
        LayoutPrior.fit([empty])

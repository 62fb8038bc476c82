import numpy as np

from gvdepth_core.geometry.formulas import Camera
from gvdepth_core.inference.predictor import Prediction
from gvdepth_core.training.sky import RealSkyCheck, blue_pixels, no_return_sky, sky_candidates


def _frame():
    """A 100 x 200 frame, horizon at row 50: blue sky above row 40, a grey wall in columns 0-59 up to row 10, the
    scan's returns on the ground rows 60-99 and on the wall (rows 30-99); the scan's upper edge is row 30."""
    camera = Camera(100.0, 100.0, 100.0, 50.0, 200, 100, 1.5, 0.0)
    image = np.full((100, 200, 3), 90, np.uint8)
    image[:40] = (110, 160, 230)  # sky blue
    image[10:, :60] = (150, 150, 200)  # a pale, bluish wall, as KITTI's walls look
    depth = np.full((100, 200), np.nan, np.float32)
    depth[60::3, ::2] = 10.0
    depth[30::3, :60:2] = 8.0
    return camera, image, depth


def test_blue_pixels_are_blue_and_not_dark():
    image = np.array([[[110, 160, 230], [40, 40, 70], [200, 200, 200], [90, 120, 100]]], np.uint8)
    assert blue_pixels(image).tolist() == [[True, False, False, False]]


def test_the_label_is_where_the_scan_swept_without_a_return():
    camera, image, depth = _frame()
    label = no_return_sky(image, depth, camera, window=4)
    rows, cols = np.nonzero(label)
    # only between the scan's upper edge (row 30, + 3 margin) and the horizon (row 50) ...
    assert rows.min() == 34 and rows.max() == 49
    # ... and away from every return: the wall's columns (returns up to column 58) are not sky
    assert cols.min() == 63
    # nothing above the scan's edge is labelled, though it is blue
    assert not label[:34].any() and blue_pixels(image)[:34, 100:].all()
    assert not no_return_sky(image, np.full_like(depth, np.nan), camera).any()


def test_the_check_counts_published_sky_in_the_top_of_the_image():
    camera, image, depth = _frame()
    sky = sky_candidates(image, depth, top_fraction=0.3)
    assert sky[:30, 60:].all() and not sky[30:].any()
    assert sky[10:30, :60].all()  # the pale wall above the scan counts too: the check is looser than the label
    maps = {name: np.full((100, 200), 20.0, np.float32) for name in
            ("depth", "depth_focal", "depth_vertical", "sigma_focal", "sigma_vertical")}
    maps["depth"][:15] = np.nan  # the top half of the candidates beyond max_depth
    check = RealSkyCheck()
    check(type("S", (), {"image": image, "depth": depth, "name": "f"})(), Prediction(maps, camera, camera, 1.0), None)
    summary = check.summary()
    assert summary["sky_pixels"] == int(sky.sum())
    assert summary["published_fused"] == np.isfinite(maps["depth"][sky]).mean()
    assert 0 < summary["published_fused"] < 1 and summary["published_focal"] == 1.0
    assert summary["median_published_depth_m"] == 20.0
    # the σ/D gate: Σ_F = Σ_Y = 20 m at 20 m is σ/D 0.5 (fused Σ 10 m); rows 20-24 at Σ 4 m, σ/D 0.1, pass 0.2
    maps["sigma_focal"][20:25] = maps["sigma_vertical"][20:25] = 4.0
    gated = RealSkyCheck(gates=(0.2, 0.6))
    gated(type("S", (), {"image": image, "depth": depth, "name": "f"})(), Prediction(maps, camera, camera, 1.0), None)
    shares = gated.summary()["published_fused_gated"]
    assert shares["0.2"] == sky[20:25].sum() / sky.sum() and shares["0.6"] == summary["published_fused"]


def test_the_unobserved_top_is_above_the_scan_and_the_horizon_and_away_from_returns():
    from gvdepth_core.training.sky import unobserved_top

    camera, image, depth = _frame()  # scan's upper edge row 30 (the wall), horizon row 50
    top = unobserved_top(depth, camera, margin_px=4)
    rows, cols = np.nonzero(top)
    assert rows.max() == 30 - 4 - 1  # above the scan's edge less the margin
    # everything above that, the wall's upper part too: no return says what it is (the scan does not reach it)
    assert top[:26].all() and not top[26:].any()
    assert not unobserved_top(np.full_like(depth, np.nan), camera).any()


def test_sky_replacement_paints_and_labels_the_unobserved_top_of_real_frames_only():
    from dataclasses import replace

    from gvdepth_core.data.base import Sample
    from gvdepth_core.training.sky import replace_sky, unobserved_top

    camera, image, depth = _frame()
    real = Sample("real", image, camera, depth, lidar=np.zeros((1, 3)), lidar_to_camera=np.eye(4))
    rng = np.random.default_rng(0)
    out = replace_sky(real, rng, probability=1.0)
    region = unobserved_top(depth, camera)
    assert np.array_equal(out.sky, region) and region.any()
    labelled = replace_sky(replace(real, sky=np.eye(100, 200, dtype=bool)), rng, probability=1.0)
    assert np.array_equal(labelled.sky, region | np.eye(100, 200, dtype=bool))  # beside the no-return label
    assert (out.image[~region] == image[~region]).all() and not (out.image[region] == image[region]).all()
    assert np.array_equal(out.depth, depth, equal_nan=True)  # GT untouched: no return was there
    assert replace_sky(real, rng, probability=0.0) is real
    synthetic = Sample("synthetic", image, camera, depth, sky=np.zeros((100, 200), bool))
    assert replace_sky(synthetic, rng, probability=1.0) is synthetic  # no scan: the synthetic world knows its sky

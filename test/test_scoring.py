import numpy as np
import pytest

from gvdepth_core.geometry.formulas import Camera
from gvdepth_core.evaluation.metrics import compute_metrics
from gvdepth_core.inference.predictor import Prediction
from gvdepth_core.evaluation.scoring import ScoreBoard, hidden_returns

from conftest import HIDDEN_BEHIND_CAR, road_with_a_car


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
    from gvdepth_core.evaluation.metrics import gate_table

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


def _street():
    """A 1.5 m high, level camera over flat ground, and a wall 10 m ahead standing on it in columns 40-79; GT
    everywhere (dense), so the region of every pixel is known from the construction."""
    from gvdepth_core.geometry.formulas import Camera

    camera = Camera(fx=100.0, fy=100.0, cx=60.0, cy=40.0, width=120, height=80, height_m=1.5, pitch_rad=0.0)
    v = np.arange(80, dtype=np.float64)[:, None].repeat(120, axis=1)
    with np.errstate(divide="ignore"):
        ground = np.where(v > 40.5, 1.5 * 100.0 / (v - 40.0), np.nan)
    gt = ground.copy()
    wall = np.zeros((80, 120), bool)
    wall[:, 40:80] = True
    wall &= ~(ground < 10.0)  # the wall hides the ground beyond 10 m: its own base stands at row 55
    gt[wall] = 10.0
    return camera, gt.astype(np.float32), wall


def test_regions_split_ground_and_obstacles_by_height_above_the_plane_and_score_each():
    from gvdepth_core.inference.layout_prior import LayoutPrior
    from gvdepth_core.evaluation.scoring import RegionSplit, pixel_heights

    camera, gt, wall = _street()
    valid = np.isfinite(gt) & (gt <= 80.0)
    index = np.flatnonzero(valid)
    heights = pixel_heights(index, gt.reshape(-1)[index].astype(np.float64), camera)
    v = index // camera.width
    on_wall = wall.reshape(-1)[index]
    # the wall's pixel at row v stands (55 - v) / 100 * 10 m above the ground; the ground's pixels at 0
    assert np.allclose(heights[on_wall], (55 - v[on_wall]) / 100 * 10.0, atol=1e-6)
    assert np.allclose(heights[~on_wall], 0.0, atol=1e-6)  # float32 GT
    masks = RegionSplit().split(heights, gt.reshape(-1)[index])
    assert masks["obstacles"].sum() == on_wall.sum() - 40 * 3  # rows 53-55 are within 0.3 m of the ground
    assert (masks["near_obstacles"] == masks["obstacles"]).all()  # 10 m: near
    ground_pixels = (~on_wall).sum() + 40 * 2  # the wall's rows 54 and 55 (0.1 m, 0 m) count as ground
    assert masks["ground"].sum() == ground_pixels

    # perfect on the ground, twice too far on the wall; fused σ/D 0.4 on the wall, 0.01 elsewhere (each cue's Σ
    # twice the fused one: Σ_F Σ_Y / (Σ_F + Σ_Y))
    depth = np.where(wall, 2 * gt, gt).astype(np.float32)
    cue_sigma = (2 * np.where(wall, 0.4, 0.01) * depth).astype(np.float32)
    maps = {"depth": depth, "depth_focal": depth, "depth_vertical": gt.copy(),
            "sigma_focal": cue_sigma, "sigma_vertical": cue_sigma.copy()}
    board = ScoreBoard(1e-3, 80.0)
    prior = LayoutPrior(np.full(len(LayoutPrior.edges()) - 1, 10.0 / 1.5), 1, 1)  # 10 m everywhere
    board.score(_prediction(maps), gt, valid, camera=camera, prior=prior)
    table = board.region_table()
    assert table["split"]["obstacle_height_m"] == 0.3 and table["pooled"] == "pixels"
    assert table["obstacles"]["fused"]["abs_rel"] == pytest.approx(1.0)
    assert table["obstacles"]["fused"]["a1"] == 0.0
    assert table["obstacles"]["vertical"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert table["obstacles"]["prior"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)  # the wall is at 10 m
    # the analytic ground depth is exact on the ground, 150/14 m on the wall's row 54 (0.1 m up, 10 m away)
    assert table["ground"]["analytic"]["abs_rel"] == pytest.approx(40 * (150 / 14 - 10) / 10 / ground_pixels, rel=1e-4)
    assert table["ground"]["fused"]["pixels"] == ground_pixels
    assert table["ground"]["fused"]["abs_rel"] == pytest.approx(40 * 2 / ground_pixels * 1.0)  # the wall's base rows
    # what each σ/D gate keeps: the wall from 0.5 on; the ground all but the wall's two base rows from 0.05 on
    kept = {r: {g["max_relative_uncertainty"]: g["kept"] for g in rows} for r, rows in table["gate_kept"].items()}
    assert kept["obstacles"][0.3] == 0.0 and kept["obstacles"][0.5] == 1.0
    assert kept["ground"][0.05] == pytest.approx(1 - 80 / ground_pixels) and kept["ground"][0.5] == 1.0
    # which cue the fusion believes where: equal σ counts as the vertical cue's (the fusion's tie-break)
    assert table["vertical_preferred"] == {"ground": 1.0, "obstacles": 1.0, "near_obstacles": 1.0}
    board = ScoreBoard(1e-3, 80.0)
    board.score(_prediction({**maps, "sigma_vertical": np.where(wall, 2.0, 0.5) * cue_sigma}), gt, valid, camera=camera)
    preferred = board.region_table()["vertical_preferred"]
    assert preferred["obstacles"] == 0.0 and preferred["near_obstacles"] == 0.0
    assert preferred["ground"] == pytest.approx(1 - 80 / ground_pixels)  # all but the wall's two base rows


def test_the_oracle_takes_the_better_cue_per_pixel_so_the_fusions_loss_shows():
    """Constructed maps: on the wall the focal cue is 10% too far and the vertical cue 50% too near; on the ground the
    vertical cue is exact and the focal cue 30% too far. The fusion (their mean here) loses to the oracle, which is
    exactly the better cue in each region."""
    from gvdepth_core.evaluation.scoring import oracle_cue

    camera, gt, wall = _street()
    valid = np.isfinite(gt) & (gt <= 80.0)
    focal = np.where(wall, 1.1 * gt, 1.3 * gt).astype(np.float32)
    vertical = np.where(wall, 0.5 * gt, gt).astype(np.float32)
    sigma = np.full(gt.shape, 1.0, np.float32)
    maps = {"depth": (focal + vertical) / 2, "depth_focal": focal, "depth_vertical": vertical,
            "sigma_focal": sigma, "sigma_vertical": sigma}
    board = ScoreBoard(1e-3, 80.0)
    board.score(_prediction(maps), gt, valid, camera=camera)
    table = board.region_table()
    assert table["obstacles"]["oracle"]["abs_rel"] == pytest.approx(0.1, rel=1e-4)
    assert table["obstacles"]["fused"]["abs_rel"] == pytest.approx(0.2, rel=1e-4)
    ground = table["ground"]
    assert ground["oracle"]["abs_rel"] <= min(ground["focal"]["abs_rel"], ground["vertical"]["abs_rel"]) + 1e-9
    assert ground["oracle"]["pixels"] == ground["fused"]["pixels"]
    from gvdepth_core.evaluation.scoring import format_report

    report = format_report({"frames_total": 1, "frames_scored": 1, "metrics": {}, "regions": table}, "t")
    assert "oracle A.Rel" in report and "the better cue" in report
    # a NaN cue never wins, and ties go to the focal cue
    picked = oracle_cue(np.array([np.nan, 2.0, 3.0]), np.array([1.0, np.nan, 3.0]), np.array([1.5, 1.5, 3.0]))
    assert picked.tolist() == [1.0, 2.0, 3.0]


def test_region_pools_merge_like_one_board_and_appear_in_the_report():
    from gvdepth_core.evaluation.scoring import format_report

    camera, gt, wall = _street()
    rng = np.random.default_rng(1)
    frames = []
    for _ in range(4):
        depth = (gt * rng.uniform(0.8, 1.2, gt.shape)).astype(np.float32)
        maps = {"depth": depth, "depth_focal": depth, "depth_vertical": depth,
                "sigma_focal": np.ones_like(gt), "sigma_vertical": np.ones_like(gt)}
        frames.append(_prediction(maps))
    whole, parts = ScoreBoard(), [ScoreBoard(), ScoreBoard()]
    for i, pred in enumerate(frames):
        whole.score(pred, gt, np.isfinite(gt), camera=camera)
        parts[i % 2].score(pred, gt, np.isfinite(gt), camera=camera)
    merged = ScoreBoard()
    for part in parts:
        merged.add_state(part.state())
    assert merged.region_table() == whole.region_table()
    assert "prior" not in whole.region_table()["obstacles"]  # none given
    report = format_report({"frames_total": 4, "frames_scored": 4, "metrics": {}, "regions": whole.region_table()})
    assert "| obstacles |" in report and "| near_obstacles |" in report and "0.3 m above it" in report
    assert "believes the vertical cue more" in report and "ground 100%" in report
    assert "What each σ/D gate keeps per region" in report


def test_region_thresholds_are_validated():
    from gvdepth_core.evaluation.scoring import RegionSplit

    with pytest.raises(ValueError, match="ground_band_m"):
        RegionSplit(ground_band_m=0.5, obstacle_height_m=0.3)
    with pytest.raises(ValueError, match="near_depth_m"):
        RegionSplit(near_depth_m=50.0, obstacle_max_depth_m=40.0)


def test_hidden_returns_are_the_road_seen_over_a_car():
    depth = road_with_a_car()[1]
    hidden = hidden_returns(depth)
    assert all(hidden[v, u] for v, u in HIDDEN_BEHIND_CAR)
    car = np.zeros(depth.shape, bool)
    car[160:220, 40:80] = True
    assert not hidden[car & (depth == 10.0)].any()  # the car itself
    # the open road, farther than 4 px from the car, is seen, though beside the car it is farther than the car
    away = np.ones(depth.shape, bool)
    away[150:230, 36:84] = False
    assert np.isfinite(depth[away]).sum() > 1000 and not hidden[away].any()
    # the window's cost: road returns within 4 px beside the car, on rows where it is 15% nearer than them
    assert hidden[170, 39] and not hidden[210, 39]  # row 210: the road is 10.8 m, the car 10 m


def test_the_road_below_a_nearer_row_is_not_hidden():
    """Only rows at or above a pixel count: the road below it is nearer on a flat road, and must not hide it."""
    depth = road_with_a_car()[1]
    depth[160:220, 40:80] = np.nan  # no car
    assert not hidden_returns(depth).any()
    # where the test looked below too, the far road would be hidden: 4 rows below row 104 the road is 50% nearer
    assert np.nanmin(depth[106:109]) < 0.85 * np.nanmin(depth[104])


@pytest.mark.parametrize("kwargs", [{"window_px": 0}, {"nearer": 1.0}, {"nearer": 0.0}, {"rows_above_px": -1}])
def test_hidden_returns_refuses_bad_settings(kwargs):
    with pytest.raises(ValueError, match="hidden_returns"):
        hidden_returns(road_with_a_car()[1], **kwargs)


def test_hidden_returns_needs_a_map():
    with pytest.raises(ValueError, match="depth map"):
        hidden_returns(np.ones((2, 3, 4)))

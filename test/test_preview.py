import cv2
import numpy as np

from gvdepth_core.evaluation.preview import side_by_side
from gvdepth_core.inference.colour import colorize_depth

TURBO = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0]


def test_invalid_pixels_are_black_and_the_ends_of_the_range_take_the_ends_of_the_colour_map():
    depth = np.array([[np.nan, 0.0, -3.0, np.inf], [1.0, 0.5, 80.0, 500.0]], np.float32)
    colour = colorize_depth(depth, min_depth=1.0, max_depth=80.0)
    assert colour.shape == (2, 4, 3) and colour.dtype == np.uint8
    assert (colour[0, :3] == 0).all()
    assert (colour[0, 3] == TURBO[0]).all()  # infinitely far: clipped to the far end
    assert (colour[1, 0] == TURBO[255]).all() and (colour[1, 1] == TURBO[255]).all()  # near end, and nearer
    assert (colour[1, 2] == TURBO[0]).all() and (colour[1, 3] == TURBO[0]).all()  # far end, and farther


def test_colours_follow_inverse_depth():
    depth = np.array([[1.0, 2.0, 4.0, 8.0]], np.float32)
    colour = colorize_depth(depth, min_depth=1.0, max_depth=80.0)
    index = [int(np.argmin(np.abs(TURBO.astype(int) - c).sum(1))) for c in colour[0]]
    expected = [round((1 / d - 1 / 80) / (1 - 1 / 80) * 255) for d in depth[0]]
    assert index == expected


def test_side_by_side_resizes_to_the_first_width():
    a, b = np.zeros((10, 20, 3), np.uint8), np.full((5, 40, 3), 255, np.uint8)
    stacked = side_by_side(a, b)
    assert stacked.shape == (12, 20, 3)  # 5 x 40 -> 2 x 20 (round(2.5) = 2)
    assert (stacked[:10] == 0).all() and (stacked[10:] == 255).all()


def test_the_colour_range_follows_the_lidar_of_the_image_and_log_colours_span_it():
    from gvdepth_core.evaluation.preview import colorize_log, depth_range

    gt = np.full((10, 100), np.nan, np.float32)
    gt[5] = np.linspace(4.0, 40.0, 100)
    lo, hi = depth_range(gt, np.full((10, 100), 70.0, np.float32))
    assert lo == np.percentile(gt[5], 2) and hi == np.percentile(gt[5], 98)
    assert depth_range(np.full((2, 2), np.nan), np.array([[10.0, 20.0]])) == (np.percentile([10, 20], 2), np.percentile([10, 20], 98))
    assert depth_range(np.full((2, 2), np.nan)) == (1.0, 80.0)
    colour = colorize_log(np.array([[lo, hi, np.sqrt(lo * hi), np.nan]], np.float32), lo, hi)
    assert (colour[0, 0] == TURBO[255]).all() and (colour[0, 1] == TURBO[0]).all()  # near red, far blue
    assert (colour[0, 2] == TURBO[128]).all() or (colour[0, 2] == TURBO[127]).all()  # log scale: the middle
    assert (colour[0, 3] == 0).all()


def test_the_depth_panel_stacks_image_lidar_depth_error_bars_and_sigma(tmp_path):
    from gvdepth_core.evaluation.plots import preview_strip
    from gvdepth_core.evaluation.preview import depth_panel

    rgb = np.zeros((50, 200, 3), np.uint8)
    gt = np.full((50, 200), np.nan, np.float32)
    gt[30:, ::4] = 10.0
    depth = np.full((50, 200), 12.0, np.float32)
    panel = depth_panel(rgb, gt, depth, np.full((50, 200), 0.1, np.float32), width=400)
    assert panel.shape == (5 * 100 + 3 * 30, 400, 3)
    lidar_tile = panel[100:200].astype(int)
    coloured = lidar_tile.max(axis=2) - lidar_tile.min(axis=2) > 30  # the image is black, the label white
    assert coloured[60:].any() and not coloured[:55].any()  # points only where the LiDAR has them (rows 30-49)
    assert depth_panel(rgb, gt, depth, width=400).shape == (4 * 100 + 2 * 30, 400, 3)  # without σ
    path = preview_strip([(rgb, depth, gt, np.full((50, 200), 0.1, np.float32)), (rgb, depth, gt)], tmp_path / "p.png",
                         tile_width=200)
    image = cv2.imread(str(path))
    assert image.shape[1] == 2 * 204 and image.shape[0] == 5 * 50 + 3 * 30


def test_the_error_tile_is_red_where_too_far_blue_where_too_near_and_white_where_right():
    from gvdepth_core.evaluation.preview import depth_panel

    rgb = np.zeros((40, 120, 3), np.uint8)
    gt = np.full((40, 120), np.nan, np.float32)
    gt[20:, ::3] = 10.0
    depth = np.full((40, 120), 10.0, np.float32)
    depth[:, :40] = 20.0  # twice the LiDAR's: too far
    depth[:, 40:80] = 5.0  # half: too near
    depth[:, 100:] = np.nan  # no depth where the LiDAR has a return: too far as well
    panel = depth_panel(rgb, gt, depth, width=120)  # at the frame's own size: no resampling
    error = panel[3 * 40 + 30: 4 * 40 + 30, :, :].astype(int)  # BGR
    rows = slice(25, 40)
    assert (error[rows, 3:37:3, 2] > 200).all() and (error[rows, 3:37:3, 0] < 60).all()  # red
    assert (error[rows, 42:78:3, 0] > 200).all() and (error[rows, 42:78:3, 2] < 60).all()  # blue
    right = error[rows, 81:99:3]
    assert (right > 200).all()  # white
    assert (error[rows, 102:120:3, 2] > 200).all() and (error[rows, 102:120:3, 0] < 60).all()


def test_grown_points_keep_their_own_value_and_sign():
    from gvdepth_core.evaluation.preview import grow_points

    values = np.full((5, 7), np.nan, np.float32)
    values[2, 2], values[2, 4] = 0.5, 2.0
    grown = grow_points(values, radius_px=1.0)
    assert grown[2, 1] == 0.5 and grown[1, 2] == 0.5 and grown[2, 5] == 2.0 and grown[3, 4] == 2.0
    assert np.isnan(grown[0, 0]) and np.isnan(grown[2, 0])  # beyond the radius: nothing
    assert grown[2, 3] in (0.5, 2.0)  # between the two: one of them
    side_by_side_points = np.full((3, 4), np.nan, np.float32)
    side_by_side_points[1, 1], side_by_side_points[1, 2] = 0.5, 2.0
    grown = grow_points(side_by_side_points)
    assert grown[1, 1] == 0.5 and grown[1, 2] == 2.0  # neighbours do not overwrite a point (a max filter would)
    assert np.isnan(grow_points(np.full((3, 3), np.nan, np.float32))).all()


def test_the_depth_panel_refuses_an_error_scale_without_a_range():
    import pytest

    from gvdepth_core.evaluation.preview import depth_panel

    with pytest.raises(ValueError, match="error_limit"):
        depth_panel(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), np.ones((4, 4), np.float32),
                    error_limit=1.0)

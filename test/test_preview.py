import cv2
import numpy as np

from gvdepth_core.preview import colorize_depth, side_by_side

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

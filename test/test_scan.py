"""gvdepth_core.inference.scan: the obstacle scan of a constructed depth image with a known answer."""
import math

import numpy as np
import pytest
import torch

from gvdepth_core.geometry.formulas import Camera, ground_depth_map
from gvdepth_core.inference.scan import ScanConfig, bearing_limits, ground_from_optical, obstacle_scan, score_scan


def ground_image(camera):
    depth = ground_depth_map(camera.tensor(torch.float64)[None], camera.height, camera.width)[0, 0].numpy()
    return np.where(np.isfinite(depth) & (depth < 200), depth, np.nan)


def add_wall(depth, camera, columns, distance_m, top_m, bottom_m=0.0):
    """A wall facing the camera (pitch 0) at ``distance_m``, between heights ``bottom_m`` and ``top_m``."""
    v = np.arange(camera.height)[:, None]
    y = (v - camera.cy) / camera.fy * distance_m  # optical y of the wall's point on each row (down)
    height = camera.height_m - y
    rows = (height >= bottom_m) & (height <= top_m)
    depth[:, columns] = np.where(rows, distance_m, depth[:, columns])
    return depth


CAMERA = Camera(200.0, 200.0, 199.5, 59.5, 400, 120, 1.5, 0.0)


def test_a_wall_in_the_band_is_the_nearest_range_in_its_bearings_and_the_ground_is_free_space():
    depth = add_wall(ground_image(CAMERA), CAMERA, slice(190, 210), 8.0, 1.0)
    depth = add_wall(depth, CAMERA, slice(300, 320), 6.0, 4.0, bottom_m=2.5)  # an overhang above the band
    depth[:, 50:60] = np.nan  # no valid depth in these columns
    scan = obstacle_scan(depth, CAMERA)
    right, left = bearing_limits(CAMERA)
    assert scan.angle_min == pytest.approx(right + scan.angle_increment / 2)
    assert left - scan.angle_increment <= scan.angle_max <= left
    bearing = np.arctan2(-(np.arange(400) - CAMERA.cx) / CAMERA.fx, 1.0)  # each column's bearing (pitch 0)

    def at(column):
        return scan.ranges[int(np.argmin(np.abs(scan.angles - bearing[column])))]
    centre = at(200)
    assert centre == pytest.approx(8.0, rel=1e-3)  # straight ahead: the horizontal range is the depth
    edge_of_wall = at(192)
    assert edge_of_wall == pytest.approx(math.hypot(8.0, 8.0 * (192 - CAMERA.cx) / CAMERA.fx), rel=1e-2)
    assert np.isposinf(at(100)) and np.isposinf(at(310))  # ground only; the overhang is above max_height
    assert np.isnan(at(55))
    high = obstacle_scan(depth, CAMERA, ScanConfig(min_height_m=2.0, max_height_m=3.0))
    assert high.ranges[int(np.argmin(np.abs(high.angles - bearing[310])))] == pytest.approx(
        math.hypot(6.0, 6.0 * (310 - CAMERA.cx) / CAMERA.fx), rel=1e-2)
    near = obstacle_scan(add_wall(ground_image(CAMERA), CAMERA, slice(195, 205), 0.25, 2.0), CAMERA)
    assert np.isneginf(near.ranges[int(np.argmin(np.abs(near.angles)))])  # closer than range_min (REP-117)
    strided = obstacle_scan(depth, CAMERA, stride=2)  # every other row and column: the same wall
    assert strided.ranges[int(np.argmin(np.abs(strided.angles - bearing[200])))] == pytest.approx(8.0, rel=1e-3)


def test_on_a_pitched_camera_the_ground_stays_out_of_the_scan_and_the_frame_is_level():
    pitched = Camera(200.0, 200.0, 199.5, 59.5, 400, 120, 1.5, math.radians(-4.0))
    depth = ground_image(pitched)
    scan = obstacle_scan(depth, pitched)
    described = ~np.isnan(scan.ranges)
    assert described.mean() > 0.95 and np.all(np.isposinf(scan.ranges[described]))  # free space, no phantom
    transform = ground_from_optical(pitched)
    assert np.allclose(transform @ [0, 0, 0, 1], [0, 0, 1.5, 1])  # the camera, 1.5 m above the origin
    v = 100.0
    d = depth[int(v), 200]
    point = np.array([(200 - pitched.cx) / pitched.fx * d, (v - pitched.cy) / pitched.fy * d, d, 1.0])
    assert (transform @ point)[2] == pytest.approx(0.0, abs=1e-6)  # a ground point is at z = 0
    assert (transform @ point)[0] > 0 and abs((transform @ point)[1]) < 0.05  # ahead, on the axis
    assert np.allclose(transform[:3, :3] @ transform[:3, :3].T, np.eye(3))


def test_scoring_a_scan_counts_misses_and_phantoms():
    from gvdepth_core.inference.scan import Scan

    reference = Scan(np.array([5.0, 10.0, 15.0, np.inf, np.nan, 8.0], np.float32), -0.1, 0.1, 0.04, 0.3, 40)
    predicted = Scan(np.array([5.5, 20.0, np.inf, 3.0, 4.0, 3.0], np.float32), -0.1, 0.1, 0.04, 0.3, 40)
    score = score_scan(predicted, reference)
    assert score.bearings == 4  # the near obstacles: 5, 10, 15, 8
    assert score.missed == 2 and score.missed_share == 0.5  # 20 > 1.5 x 10; inf for 15
    assert score.abs_rel == pytest.approx(np.mean([0.1, 1.0, 5.0 / 8.0]))
    assert score.phantoms == 2  # 3 m where the reference saw free space; 3 m against 8 m
    with pytest.raises(ValueError, match="bearings"):
        score_scan(Scan(np.zeros(3, np.float32), 0, 0.1, 0.05, 0.3, 40), reference)


def test_bad_scan_settings_and_inputs_are_refused():
    with pytest.raises(ValueError, match="heights"):
        ScanConfig(min_height_m=2.0, max_height_m=1.0)
    with pytest.raises(ValueError, match="increment"):
        ScanConfig(angle_increment_rad=0.0)
    with pytest.raises(ValueError, match="ranges"):
        ScanConfig(range_min_m=5.0, range_max_m=1.0)
    with pytest.raises(ValueError, match="does not match"):
        obstacle_scan(np.zeros((10, 10), np.float32), CAMERA)
    with pytest.raises(ValueError, match="stride"):
        obstacle_scan(ground_image(CAMERA), CAMERA, stride=0)

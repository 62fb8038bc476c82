import numpy as np
import pytest

from conftest import SHARED_DATA, require_shared
from gvdepth_core.data.ddad import DDADScene
from gvdepth_core.data.kitti import KittiObject
from gvdepth_core.geometry import project_points

DDAD_SCENE = SHARED_DATA / "ddad_format" / "test_scene" / "scene_01"


def test_kitti_object_reader_projects_lidar_into_every_frame(kitti_object):
    data = KittiObject(kitti_object.parent)  # the parent of training/ works too
    assert len(data) == 12
    sample = data[0]
    assert sample.image.shape == (370, 1224, 3) and sample.image.dtype == np.uint8
    assert (sample.camera.width, sample.camera.height) == (1224, 370)
    valid = sample.valid
    assert 10_000 < valid.sum() < 25_000
    assert 1.0 < np.nanmin(sample.depth) and np.nanmax(sample.depth) < 90.0
    # the depth image holds each projected return at its pixel
    u, v, z = project_points(sample.lidar_in_camera(), sample.camera)
    inside = (z > 0) & (u > -0.5) & (u < 1223.5) & (v > -0.5) & (v < 369.5)
    rows, cols = np.rint(v[inside]).astype(int), np.rint(u[inside]).astype(int)
    assert (sample.depth[rows, cols] <= z[inside] + 1e-4).all(), "nearest return per pixel"


def test_ddad_reader_reads_the_front_camera_with_its_extrinsics():
    data = DDADScene(require_shared(DDAD_SCENE))
    assert len(data) == 3
    sample = data[0]
    assert sample.image.shape == (1216, 1936, 3)
    assert sample.camera.fx == pytest.approx(2167.69, abs=0.01)
    assert sample.valid.sum() > 3000
    camera_in_vehicle = data.extrinsics(data._frames[sample.name][2])["CAMERA_01"]
    assert camera_in_vehicle[2, 3] == pytest.approx(1.355, abs=0.001)
    # the optical axis points forward along the vehicle's x axis
    assert camera_in_vehicle[:3, 2] @ np.array([1.0, 0, 0]) > 0.99


def test_readers_reject_folders_of_another_layout(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a KITTI object folder"):
        KittiObject(tmp_path)
    with pytest.raises(FileNotFoundError, match="no scene_"):
        DDADScene(tmp_path)

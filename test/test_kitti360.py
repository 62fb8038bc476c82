import math

import cv2
import numpy as np
import pytest

from conftest import SHARED_DATA, require_shared
from gvdepth_core.data import open_format, recognise_folder
from gvdepth_core.data.kitti360 import Kitti360

KITTI360 = SHARED_DATA / "kitti360"
DRIVE = "2013_05_28_drive_0000_sync"
FX, CX, CY = 552.554261, 682.049453, 238.769549
#: a rectification and a camera-to-Velodyne transform far from identity, so a wrong chain shows
RECT = cv2.Rodrigues(np.array([0.01, -0.02, 0.015]))[0]
CAM_TO_VELO = np.eye(4)
CAM_TO_VELO[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]) @ cv2.Rodrigues(np.array([0.03, 0.0, -0.04]))[0]
CAM_TO_VELO[:3, 3] = (0.8, 0.3, -0.18)


def velodyne_from_rectified(points: np.ndarray) -> np.ndarray:
    """Points in the rectified camera-00 frame to the Velodyne: inverse of the devkit's R_rect · inv(T_cam_to_velo)."""
    rect = np.eye(4)
    rect[:3, :3] = RECT
    velo_to_cam = rect @ np.linalg.inv(CAM_TO_VELO)
    hom = np.c_[points, np.ones(len(points))] @ np.linalg.inv(velo_to_cam).T
    return hom[:, :3]


def ground_points(height_m: float, pitch_rad: float) -> np.ndarray:
    """Points of a flat road ``height_m`` below a camera pitched ``pitch_rad`` (> 0: up), in its optical frame."""
    x, z = np.meshgrid(np.linspace(-6, 6, 25), np.linspace(4, 18, 30))
    x, z = x.ravel(), z.ravel()
    y = (height_m + math.sin(pitch_rad) * z) / math.cos(pitch_rad)  # the plane (0, -cos θ, sin θ)·p + h = 0
    return np.c_[x, y, z]


def write_drive(root, frames: dict[str, np.ndarray]) -> None:
    """A KITTI-360 folder: calibration, one drive, and a 1408x376 image and a scan (rectified-camera points) per frame."""
    (root / "calibration").mkdir(parents=True)
    values = lambda a: " ".join(f"{v:.9f}" for v in np.ravel(a))
    P = np.array([[FX, 0, CX, 0], [0, FX, CY, 0], [0, 0, 1, 0]])
    (root / "calibration" / "perspective.txt").write_text(
        f"calib_time: 17-Feb-2016 14:23:48\nS_rect_00: 1408 376\nR_rect_00: {values(RECT)}\nP_rect_00: {values(P)}\n")
    (root / "calibration" / "calib_cam_to_velo.txt").write_text(values(CAM_TO_VELO[:3]) + "\n")
    images = root / "data_2d_raw" / DRIVE / "image_00" / "data_rect"
    scans = root / "data_3d_raw" / DRIVE / "velodyne_points" / "data"
    images.mkdir(parents=True)
    scans.mkdir(parents=True)
    for name, points in frames.items():
        cv2.imwrite(str(images / f"{name}.jpg"), np.full((376, 1408, 3), 120, np.uint8))
        velo = velodyne_from_rectified(points)
        np.c_[velo, np.zeros(len(velo))].astype(np.float32).tofile(scans / f"{name}.bin")


def test_a_lidar_point_lands_at_its_pixel_and_depth_through_the_devkit_chain(tmp_path):
    point = np.array([[2.0, -0.5, 12.0]])  # in the rectified camera 00 frame
    write_drive(tmp_path, {"0000000250": np.r_[point, ground_points(1.55, math.radians(-6.0))]})
    data = Kitti360(tmp_path)
    assert data.names == ["0000000250"] and data.format_name == "kitti-360"
    sample = data[0]
    u, v = FX * 2.0 / 12.0 + CX, FX * -0.5 / 12.0 + CY
    assert sample.depth[round(v), round(u)] == pytest.approx(12.0, abs=1e-3)
    assert (sample.camera.fx, sample.camera.cx, sample.camera.cy) == pytest.approx((FX, CX, CY))
    assert sample.image.shape == (376, 1408, 3) and sample.stamp_ns == 250 * 100_000_000


def test_each_frame_gets_the_mounting_of_its_own_ground(tmp_path):
    write_drive(tmp_path, {"0000000100": ground_points(1.52, math.radians(-5.0)),
                           "0000000200": ground_points(1.61, math.radians(-7.0)),
                           "0000000300": np.array([[0.0, -1.0, 10.0]] * 20)})  # no road: the drive's median
    data = Kitti360(tmp_path)
    first, second, no_road = (data.load(n).camera for n in data.names)
    assert (first.height_m, math.degrees(first.pitch_rad)) == pytest.approx((1.52, -5.0), abs=0.01)
    assert (second.height_m, math.degrees(second.pitch_rad)) == pytest.approx((1.61, -7.0), abs=0.01)
    assert (no_road.height_m, math.degrees(no_road.pitch_rad)) == pytest.approx((1.556, -5.9))
    fixed = Kitti360(tmp_path, mounting="fixed", height_m=1.5, pitch_rad=0.0).load("0000000100").camera
    assert (fixed.height_m, fixed.pitch_rad) == (1.5, 0.0)


def test_the_registry_and_folder_recognition_know_the_reader(tmp_path):
    write_drive(tmp_path, {"0000000100": ground_points(1.5, 0.0)})
    assert isinstance(open_format("kitti-360", tmp_path), Kitti360)
    reader, root = recognise_folder(tmp_path)
    assert reader is Kitti360 and root == tmp_path


def test_bad_folders_say_what_is_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="calibration/"):
        Kitti360(tmp_path)
    write_drive(tmp_path, {"0000000100": ground_points(1.5, 0.0)})
    with pytest.raises(FileNotFoundError, match="no drive 'other'"):
        Kitti360(tmp_path, drive="other")
    with pytest.raises(ValueError, match="mounting"):
        Kitti360(tmp_path, mounting="tf")
    (tmp_path / "calibration" / "calib_cam_to_velo.txt").write_text("1 0 0\n")
    with pytest.raises(ValueError, match="3x4"):
        Kitti360(tmp_path)


def test_the_shared_drive_matches_its_readme():
    data = Kitti360(require_shared(KITTI360))
    assert len(data) == 20 and data.names[0] == "0000000100"
    sample = data.load("0000000570")
    assert 25_000 <= sample.valid.sum() <= 28_100  # the README's LiDAR pixels a frame
    # the README's RANSAC plane for this frame: 1.612 m, -6.2°
    assert sample.camera.height_m == pytest.approx(1.612, abs=0.02)
    assert math.degrees(sample.camera.pitch_rad) == pytest.approx(-6.2, abs=0.3)
    pose = data.world_from_camera("0000000570")
    assert pose is not None and pose[3].tolist() == [0, 0, 0, 1] and data.world_from_camera("0000000100") is None

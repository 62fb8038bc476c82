import math

import numpy as np
import pytest

from conftest import SHARED_DATA, require_shared
from gvdepth_core.calibrate import calibrate, fit_ground_plane
from gvdepth_core.data.ddad import DDADScene
from gvdepth_core.data.kitti import KittiObject
from gvdepth_core.geometry.formulas import transform_points


def synthetic_scan(height_m, pitch_rad, seed=0):
    """Ground points for a camera at height h, pitched by θ, plus clutter above the ground."""
    rng = np.random.default_rng(seed)
    n = 3000
    ego = np.stack([rng.uniform(-8, 8, n), rng.uniform(2, 25, n), rng.normal(0, 0.01, n)], 1)
    clutter = np.stack([rng.uniform(-8, 8, 800), rng.uniform(2, 25, 800), rng.uniform(0.2, 2.5, 800)], 1)
    s, c = math.sin(pitch_rad), math.cos(pitch_rad)
    R = np.array([[1, 0, 0], [0, s, -c], [0, c, s]])
    return (np.vstack([ego, clutter]) - [0, 0, height_m]) @ R.T


@pytest.mark.parametrize("height_m, pitch_deg", [(1.65, 0.0), (0.4, -1.0), (2.2, 1.5), (1.5, -3.0)])
def test_plane_fit_recovers_height_and_pitch_with_the_node_sign(height_m, pitch_deg):
    fit = fit_ground_plane(synthetic_scan(height_m, math.radians(pitch_deg)), min_below_m=0.1)
    assert fit.ok
    assert fit.height_m == pytest.approx(height_m, abs=0.005)
    assert math.degrees(fit.pitch_rad) == pytest.approx(pitch_deg, abs=0.05)


def test_no_ground_gives_a_reason_not_a_number():
    fit = fit_ground_plane(np.zeros((10, 3)))
    assert not fit.ok and "candidate points" in fit.status
    with pytest.raises(ValueError, match="no frame gave a ground plane"):
        calibrate([("empty", np.zeros((10, 3)))])


def test_kitti_height_within_2cm_of_the_documented_1_65m(kitti_object, tmp_path):
    result = calibrate((s.name, s.lidar_in_camera()) for s in KittiObject(kitti_object))
    assert sum(f.ok for f in result.frames) == 12
    assert result.height_m == pytest.approx(1.65, abs=0.02)
    assert abs(result.pitch_deg) < 1.0
    report = result.to_json()
    assert {"height_m", "pitch_rad", "pitch_deg", "per_frame"} <= set(report)
    assert result.histogram(tmp_path / "hist.png").stat().st_size > 1000


def ddad_extrinsic_height(data):
    """Camera height from the calibration file: the height of CAMERA_01's origin (its vehicle-frame extrinsics)
    above the ground right under the car, a plane fitted in the vehicle frame. Returns that and the height of
    the vehicle frame's origin above the same plane (it is not on the ground)."""
    sample = data[0]
    poses = data.extrinsics(data._frames[sample.name][2])
    vehicle = transform_points(poses["LIDAR"], sample.lidar)
    near = (vehicle[:, 0] > -3) & (vehicle[:, 0] < 8) & (np.abs(vehicle[:, 1]) < 4) & (vehicle[:, 2] < 0.5)

    def behind(p):  # vehicle (x fwd, y left, z up) -> the optical frame of a viewer 3.5 m behind the origin
        return np.stack([-p[..., 1], -p[..., 2], p[..., 0] + 3.5], -1)

    plane = fit_ground_plane(behind(vehicle[near]), min_below_m=-1.0, max_depth_m=12.0)
    assert plane.ok, plane.status
    return plane.height_at(behind(poses["CAMERA_01"][:3, 3])), plane.height_at(behind(np.zeros(3)))


def test_plane_fit_height_at_a_point():
    fit = fit_ground_plane(synthetic_scan(1.5, math.radians(-2.0)), min_below_m=0.1)
    assert fit.height_at(np.zeros(3)) == pytest.approx(fit.height_m)
    s, c = math.sin(math.radians(-2.0)), math.cos(math.radians(-2.0))
    # 10 m along the optical axis of a camera pitched down by 2°: 10 sin 2° nearer the ground
    assert fit.height_at(np.array([0.0, 0.0, 10.0])) == pytest.approx(1.5 + 10 * s, abs=0.01)
    assert fit.height_at(np.array([0.0, 1.5 * c, 1.5 * -s])) == pytest.approx(0.0, abs=0.01)  # the foot below the camera


def test_ddad_height_against_its_own_extrinsics():
    data = DDADScene(require_shared(SHARED_DATA / "ddad_format" / "test_scene" / "scene_01"))
    expected, origin_above_ground = ddad_extrinsic_height(data)
    assert 0.08 < origin_above_ground < 0.2, "the vehicle frame's origin sits about 0.13 m above the ground"
    assert expected == pytest.approx(1.486, abs=0.01)


def test_ddad_height_within_5cm_of_its_extrinsics():
    data = DDADScene(require_shared(SHARED_DATA / "ddad_format" / "test_scene" / "scene_01"))
    expected, _ = ddad_extrinsic_height(data)
    result = calibrate((s.name, s.lidar_in_camera()) for s in data)
    assert sum(f.ok for f in result.frames) == 3
    assert result.height_m == pytest.approx(expected, abs=0.05)
    # the pitch agrees with the camera's mounting pitch against the vehicle frame (-0.64°), which is level
    # with the ground under the car
    camera_to_vehicle = data.extrinsics(data._frames[data.names[0]][2])["CAMERA_01"]
    mounting = math.degrees(math.asin((camera_to_vehicle[:3, :3] @ [0, 0, 1])[2]))  # optical axis vs level
    assert result.pitch_deg == pytest.approx(mounting, abs=0.3)


# ---- without a LiDAR: the ground plane from the camera's motion ------------------------------------------------------
def ground_video(height_m: float, pitch_rad: float, frames: int = 6, step_m: float = 0.4, width: int = 640,
                 rows: int = 200, yaw_per_frame_deg: float = 0.2):
    """A camera at ``height_m``, pitched ``pitch_rad``, driving forward ``step_m`` a frame (turning slightly) over a
    textured ground plane with a textured wall 40 m ahead: RGB frames (Samples) and world_from_camera poses."""
    from gvdepth_core.geometry.camera import Camera
    from gvdepth_core.data.base import Sample

    camera = Camera(400.0, 400.0, width / 2 - 0.5, rows * 0.4, width, rows, height_m, pitch_rad)
    s, c = math.sin(pitch_rad), math.cos(pitch_rad)
    # camera axes in the world (x right, y forward, z up at the camera's start on the ground): optical x, y, z
    optical = np.array([[1.0, 0, 0], [0, s, -c], [0, c, s]]).T  # columns: right, down, forward

    import cv2

    rng = np.random.default_rng(0)  # a fixed random surface pattern, 5 cm a texel: what optical flow follows on asphalt
    noise = cv2.GaussianBlur(rng.uniform(-1, 1, (1024, 1024)).astype(np.float32), (0, 0), 1.2)
    noise = noise / noise.std()

    def texture(a, b):
        return cv2.remap(noise, (a / 0.05 + 512).astype(np.float32), (b / 0.05 % 1000).astype(np.float32),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    # rendered at 3x and averaged down: an aliased texture would give optical flow (and the test) a noise of its own
    u, v = np.meshgrid((np.arange(3 * width) - 1.0) / 3, (np.arange(3 * rows) - 1.0) / 3)
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    samples, poses = [], []
    for i in range(frames):
        yaw = math.radians(yaw_per_frame_deg * i)
        turn = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        R = turn @ optical
        position = np.array([-math.sin(yaw) * step_m * i, math.cos(yaw) * step_m * i, height_m])
        world = rays @ R.T
        to_ground = np.where(world[..., 2] < -1e-6, -height_m / np.minimum(world[..., 2], -1e-6), np.inf)
        to_wall = np.where(world[..., 1] > 1e-6, (40.0 - position[1]) / np.maximum(world[..., 1], 1e-6), np.inf)
        distance = np.minimum(to_ground, to_wall)
        hit = position + world * np.where(np.isfinite(distance), distance, 0.0)[..., None]
        on_ground = to_ground < to_wall
        value = np.where(on_ground, texture(hit[..., 0], hit[..., 1]), texture(hit[..., 0], hit[..., 2]) * 0.7)
        grey = cv2.resize(np.clip(128 + 25 * value, 0, 255).astype(np.float32), (width, rows),
                          interpolation=cv2.INTER_AREA).round().astype(np.uint8)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = R, position
        stamp = (i + 1) * 100_000_000
        samples.append(Sample(f"{i:03d}", np.repeat(grey[..., None], 3, -1), camera, np.full(grey.shape, np.nan),
                              stamp))
        poses.append(pose)
    return samples, poses


@pytest.mark.parametrize("height_m, pitch_deg", [(1.65, 0.0), (1.2, -2.0), (2.0, 1.0)])
def test_the_ground_plane_from_motion_recovers_height_and_pitch_without_a_lidar(height_m, pitch_deg):
    from gvdepth_core.calibrate import calibrate_from_motion
    from gvdepth_core.geometry.poses import PoseTrack

    samples, poses = ground_video(height_m, math.radians(pitch_deg))
    track = PoseTrack(tuple(s.stamp_ns for s in samples), tuple(poses))
    result = calibrate_from_motion(samples, track.at)
    assert sum(f.ok for f in result.frames) >= 3
    assert result.height_m == pytest.approx(height_m, abs=0.05)  # the target for a real drive: 5 cm, 0.5°
    assert math.degrees(result.pitch_rad) == pytest.approx(pitch_deg, abs=0.5)


def test_without_enough_motion_every_frame_says_why():
    from gvdepth_core.calibrate import calibrate_from_motion
    from gvdepth_core.geometry.poses import PoseTrack

    samples, poses = ground_video(1.5, 0.0, frames=4, step_m=0.01)
    track = PoseTrack(tuple(s.stamp_ns for s in samples), tuple(poses))
    with pytest.raises(ValueError, match="no frame gave a ground plane"):
        calibrate_from_motion(samples, track.at)

"""gvdepth_core.data.egomotion: OXTS records to camera poses, pose tracks and the video frames built on them."""
import math

import numpy as np
import pytest

from gvdepth_core.data.base import VideoFrames
from gvdepth_core.data.egomotion import EARTH_RADIUS_M, oxts_camera_track, oxts_imu_poses, read_kitti_transform, read_oxts
from gvdepth_core.geometry.poses import EgoMotionError, PoseTrack, relative_motion
from gvdepth_core.geometry.formulas import rigid_transform


def _record(lat, lon, alt=100.0, roll=0.0, pitch=0.0, yaw=0.0):
    return np.array([lat, lon, alt, roll, pitch, yaw] + [0.0] * 24)


def test_oxts_poses_follow_a_drive_east_and_a_turn():
    lat, metres_per_degree = 49.0, math.radians(1.0) * EARTH_RADIUS_M * math.cos(math.radians(49.0))
    records = [_record(lat, 8.0), _record(lat, 8.0 + 1.0 / metres_per_degree, 100.5, yaw=0.0),
               _record(lat, 8.0 + 2.0 / metres_per_degree, 100.5, yaw=math.radians(30))]
    poses = oxts_imu_poses(records)
    assert np.allclose(poses[0], np.eye(4))
    assert np.allclose(poses[1][:3, 3], [1.0, 0.0, 0.5], atol=1e-6)  # 1 m east (x), 0.5 m up (z)
    assert np.allclose(poses[2][:3, 3], [2.0, 0.0, 0.5], atol=1e-6)
    assert math.degrees(math.atan2(poses[2][1, 0], poses[2][0, 0])) == pytest.approx(30.0)


def test_a_camera_track_moves_the_imu_poses_into_the_camera(tmp_path):
    metres = math.radians(1.0) * EARTH_RADIUS_M * math.cos(math.radians(49.0))
    folder = tmp_path / "oxts"
    folder.mkdir()
    for i in range(3):  # 0.5 m forward (IMU x) a frame
        (folder / f"{i:010d}.txt").write_text(" ".join(str(v) for v in _record(49.0, 8.0 + 0.5 * i / metres)))
    # a camera looking along the IMU's x axis (optical z forward, x right = -y_imu, y down = -z_imu)
    camera_from_imu = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)
    track = oxts_camera_track(folder, camera_from_imu, [0, 100_000_000, 200_000_000])
    motion = track.motion(200_000_000, 100_000_000)  # target frame 2 into source frame 1, which is behind it
    assert np.allclose(motion[:3, 3], [0, 0, 0.5], atol=1e-6) and np.allclose(motion[:3, :3], np.eye(3), atol=1e-9)
    assert np.allclose(track.at(50_000_000)[:3, 3], track.at(0)[:3, 3] + [0.0, 0.0, 0.25] @ track.at(0)[:3, :3].T)
    with pytest.raises(EgoMotionError, match="OXTS records for 2 frame stamps"):
        oxts_camera_track(folder, camera_from_imu, [0, 1])
    (folder / "0000000003.txt").write_text("49.0 8.0 x")
    with pytest.raises(EgoMotionError, match="30 values"):
        read_oxts(folder / "0000000003.txt")


def test_a_pose_track_interpolates_and_refuses_to_extrapolate_or_bridge_a_gap():
    a, b = np.eye(4), rigid_transform([1.0, 0, 0], [0, 0, 0, 1])
    track = PoseTrack((0, 100), (a, b), "test", max_gap_ns=200)
    assert np.allclose(track.at(25)[:3, 3], [0.25, 0, 0])
    assert np.allclose(relative_motion(a, b), np.linalg.inv(b))
    with pytest.raises(EgoMotionError, match="outside the track"):
        track.at(1000)
    with pytest.raises(EgoMotionError, match="no pose within"):
        PoseTrack((0, 1000), (a, b), "test", max_gap_ns=200).at(500)
    with pytest.raises(EgoMotionError, match="increase"):
        PoseTrack((5, 5), (a, b))


def test_kitti_transforms_need_r_and_t(tmp_path):
    path = tmp_path / "calib_imu_to_velo.txt"
    path.write_text("calib_time: x\nR: 1 0 0 0 1 0 0 0 1\nT: 0.5 0 -1\n")
    assert np.allclose(read_kitti_transform(path)[:3, 3], [0.5, 0, -1])
    path.write_text("R: 1 0 0\n")
    with pytest.raises(EgoMotionError, match="R \\(9 values\\)"):
        read_kitti_transform(path)


def test_video_frames_need_ego_motion_and_stay_in_their_range(kitti_city_drive):
    from gvdepth_core.data.base import FrameRange
    from gvdepth_core.data.kitti import KittiRaw

    drive = KittiRaw(kitti_city_drive)
    video = VideoFrames(FrameRange(drive, 0, 9), (-1, 1))
    first, middle, last = video[0], video[5], video[9]
    assert [s.offset for s in first.sources] == [1] and [s.offset for s in last.sources] == [-1]  # frame 10 unused
    back, ahead = middle.sources
    # the car drives forward about 0.45 m a frame: the previous camera sees the scene farther away
    assert 0.2 < back.source_from_target[2, 3] < 0.8 and -0.8 < ahead.source_from_target[2, 3] < -0.2
    assert np.allclose(back.source_from_target @ np.linalg.inv(back.source_from_target), np.eye(4))
    with pytest.raises(ValueError, match="no ego-motion"):
        VideoFrames(FrameRange(KittiRaw(kitti_city_drive.parent / "2011_09_26_drive_sfnd_sync"), 0, 3))
    with pytest.raises(ValueError, match="non-zero"):
        VideoFrames(drive, (0, 1))


def test_oxts_motion_warps_the_lidar_depth_onto_the_next_frame(kitti_city_drive):
    """Real data: the LiDAR depth of a frame, warped with the OXTS motion, explains the next frame's image better
    than no motion and better than the motion reversed; the error is least near the recorded scale."""
    import torch

    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.training.warp import synthesize

    video = VideoFrames(KittiRaw(kitti_city_drive), (1,))
    sample = video[40]
    target = torch.from_numpy(sample.image.transpose(2, 0, 1)[None].astype(np.float32) / 255)
    source = sample.sources[0]
    image = torch.from_numpy(source.image.transpose(2, 0, 1)[None].astype(np.float32) / 255)
    depth = torch.from_numpy(sample.depth)[None, None]
    cam = sample.camera.tensor()[None]

    def error(motion):
        warped, valid = synthesize(image, depth, cam, torch.from_numpy(motion).float()[None], source.camera.tensor()[None])
        ok = valid & torch.isfinite(depth)
        return float((warped - target).abs().mean(1, keepdim=True)[ok].median())

    recorded = error(source.source_from_target)
    assert recorded < 0.8 * error(np.eye(4)) and recorded < 0.8 * error(np.linalg.inv(source.source_from_target))
    scaled = {k: error(np.vstack([np.hstack([source.source_from_target[:3, :3], k * source.source_from_target[:3, 3:]]),
                                  [[0, 0, 0, 1]]])) for k in (0.5, 0.75, 1.0, 1.5)}
    assert min(scaled, key=scaled.get) in (0.75, 1.0), scaled


def _short_drive(drive, frames):
    """A KITTI raw drive of a few of ``drive``'s frames (links), timestamps kept."""
    import tempfile
    from pathlib import Path

    root = Path(tempfile.mkdtemp()) / drive.name
    for sub, ext in (("image_02/data", "png"), ("velodyne_points/data", "bin")):
        (root / sub).mkdir(parents=True)
        for i in frames:
            (root / sub / f"{i:010d}.{ext}").symlink_to(drive / sub / f"{i:010d}.{ext}")
    (root / "image_02" / "timestamps.txt").symlink_to(drive / "image_02" / "timestamps.txt")
    return root


def test_lidar_scan_registration_agrees_with_oxts_on_the_city_drive(kitti_city_drive):
    """Point-to-plane ICP of consecutive scans, for drives without OXTS: within 6 cm and 0.2° of the OXTS motion a
    frame (the car moves ~0.4 m), and the track it builds warps like the OXTS one."""
    from gvdepth_core.data.base import FrameRange
    from gvdepth_core.data.egomotion import register_scans
    from gvdepth_core.data.kitti import KittiRaw, read_velodyne

    drive = KittiRaw(kitti_city_drive)
    oxts = drive.ego_motion()
    camera_from_lidar = drive.calib.velo_to_camera()
    for i in (20, 70):
        previous, current = (read_velodyne(drive.scans / f"{drive.names[j]}.bin") for j in (i, i + 1))
        lidar_motion, residual = register_scans(current, previous)
        motion = camera_from_lidar @ lidar_motion @ np.linalg.inv(camera_from_lidar)
        expected = oxts.motion(drive._stamp(drive.names[i + 1]), drive._stamp(drive.names[i]))
        assert np.linalg.norm(motion[:3, 3] - expected[:3, 3]) < 0.06 and residual < 0.05
        cos = (np.trace(motion[:3, :3].T @ expected[:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 0.2
    short = _short_drive(kitti_city_drive, range(40, 43))  # a whole drive registers ~3 s a pair
    registered = KittiRaw(short, ego_motion="lidar", calib_dir=kitti_city_drive.parent)
    video = VideoFrames(registered, (1,))
    assert "ICP" in video.track.source and len(video[0].sources) == 1
    np.testing.assert_allclose(video[0].sources[0].source_from_target[:3, 3],
                               oxts.motion(drive._stamp("0000000040"), drive._stamp("0000000041"))[:3, 3], atol=0.06)
    with pytest.raises(ValueError, match="ego_motion"):
        KittiRaw(kitti_city_drive, ego_motion="gps")

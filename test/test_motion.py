"""gvdepth_ros.motion and odometry.PoseHistory: the camera's pose for the temporal filter from /tf or odometry."""
import numpy as np
import pytest

from gvdepth_core.geometry.camera import Camera
from gvdepth_core.inference.predictor import InputError
from gvdepth_core.inference.scan import ground_from_optical
from gvdepth_ros.motion import camera_pose
from gvdepth_ros.odometry import PoseHistory
from gvdepth_ros.tf import TransformBuffer

from test_tf import OPTICAL, tf_message

pytest.importorskip("nav_msgs", reason="nav_msgs (ros-jazzy-common-interfaces wheels) not installed")
from harness import odometry_message  # noqa: E402

CAMERA = Camera(fx=200.0, fy=200.0, cx=159.5, cy=59.5, width=320, height=120, height_m=1.5, pitch_rad=-0.02)
MS = 1_000_000


def driving(poses: PoseHistory, frames: int = 3) -> None:
    for k in range(frames):  # base_link 1 m along odom's x every 100 ms
        body = np.eye(4)
        body[0, 3] = float(k)
        poses.add(odometry_message(0.0, k * 100 * MS, pose=body))


def test_odometry_poses_interpolate_at_an_image_stamp_and_bad_ones_are_refused():
    poses = PoseHistory()
    driving(poses)
    assert poses.child_frame == "base_link"
    np.testing.assert_allclose(poses.at(150 * MS, 0.5)[:3, 3], [1.5, 0.0, 0.0], atol=1e-9)
    assert poses.at(900 * MS, 0.5) is None  # beyond the last message by more than the track allows
    with pytest.raises(InputError, match="not after"):
        poses.add(odometry_message(0.0, 100 * MS, pose=np.eye(4)))
    bad = odometry_message(0.0, 500 * MS, pose=np.eye(4))
    bad.pose.pose.position.x = float("nan")
    with pytest.raises(InputError, match="not a pose"):
        poses.add(bad)


def test_odometry_with_the_parameters_mounting_gives_the_cameras_motion():
    poses = PoseHistory()
    driving(poses)
    pose, source, why = camera_pose("odom", "camera_optical", 100 * MS, CAMERA, None, poses)
    assert (source, why) == ("odom", "")
    # the camera looks along base_link's x, 1.5 m above the ground frame under it
    np.testing.assert_allclose(pose, poses.at(100 * MS, 0.5) @ ground_from_optical(CAMERA), atol=1e-12)
    one, two = (camera_pose("odom", "camera_optical", t * MS, CAMERA, None, poses)[0] for t in (0, 100))
    moved = np.linalg.inv(two) @ one  # the first camera's points in the second camera
    # 1 m behind along the ground: above the optical axis of a camera that looks down (y down)
    np.testing.assert_allclose(moved[:3, 3], [0.0, -np.sin(CAMERA.pitch_rad), -np.cos(CAMERA.pitch_rad)], atol=1e-9)


def test_tf_comes_first_then_odometry_with_tf_statics_mount_and_each_absence_is_named():
    transforms, poses = TransformBuffer(), PoseHistory()
    transforms.add_static(tf_message(("base_link", "camera_optical", (0.5, 0.0, 1.5), OPTICAL)))
    driving(poses)
    pose, source, _ = camera_pose("auto", "camera_optical", 100 * MS, CAMERA, transforms, poses)
    assert source == "odom"  # no /tf edge moves yet: odometry, mounted by /tf_static
    np.testing.assert_allclose(pose[:3, 3], [1.5, 0.0, 1.5], atol=1e-9)
    transforms.add_dynamic(tf_message(("odom", "base_link", (5.0, 0.0, 0.0), (0, 0, 0, 1)), stamp_ns=100 * MS))
    assert camera_pose("auto", "camera_optical", 100 * MS, CAMERA, transforms, poses)[1] == "tf"
    pose, source, why = camera_pose("tf", "camera_optical", 100 * MS, CAMERA, None, poses)
    assert pose is None and source == "none" and "tf2_msgs" in why
    pose, _, why = camera_pose("odom", "camera_optical", 5_000 * MS, CAMERA, transforms, poses)
    assert pose is None and "odometry_timeout" in why
    assert camera_pose("visual", "camera_optical", 100 * MS, CAMERA, transforms, poses)[0] is None

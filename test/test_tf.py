import math

import numpy as np
import pytest

from gvdepth_core.geometry.formulas import rigid_transform, transform_points
from gvdepth_ros.tf import StaticTfTree, TfError


def tf_message(*edges, stamp_ns: int = 0):
    """A rosbags-typed tf2_msgs/TFMessage with (parent, child, translation, quaternion) edges, stamped ``stamp_ns``."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    transforms = [T["geometry_msgs/msg/TransformStamped"](
        header=Header(stamp=Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000), frame_id=parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
                                                   rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))
        for parent, child, t, q in edges]
    return T["tf2_msgs/msg/TFMessage"](transforms=transforms)


# base_link -> lidar (1.7 m up), base_link -> camera (optical: z forward = base x)
OPTICAL = (-0.5, 0.5, -0.5, 0.5)  # rotates base (x fwd, y left, z up) into optical (x right, y down, z fwd)


def test_a_three_frame_chain_resolves_in_both_directions():
    tree = StaticTfTree()
    assert tree.add_message(tf_message(("base_link", "lidar", (0.0, 0.0, 1.7), (0, 0, 0, 1)),
                                       ("base_link", "camera_optical", (0.5, 0.0, 1.5), OPTICAL))) == 2
    camera_from_lidar = tree.lookup("camera_optical", "lidar")
    # a point 10 m ahead of the LiDAR at its height: 9.5 m ahead of the camera, 0.2 m above it (y up = -y)
    p = transform_points(camera_from_lidar, np.array([[10.0, 0.0, 0.0]]))
    np.testing.assert_allclose(p, [[0.0, -0.2, 9.5]], atol=1e-12)
    np.testing.assert_allclose(tree.lookup("lidar", "camera_optical") @ camera_from_lidar, np.eye(4), atol=1e-12)


def test_missing_or_disconnected_frames_name_the_frames():
    tree = StaticTfTree()
    tree.add("base_link", "lidar", rigid_transform((0, 0, 1.7), (0, 0, 0, 1)))
    tree.add("map", "camera", np.eye(4))
    with pytest.raises(TfError, match="frame\\(s\\) 'velodyne'.*known frames: base_link, camera, lidar, map"):
        tree.lookup("camera", "velodyne")
    with pytest.raises(TfError, match="'camera' and 'lidar' are not connected.*'camera' reaches: camera, map"):
        tree.lookup("camera", "lidar")


def test_leading_slashes_are_ignored():
    tree = StaticTfTree()
    tree.add("/base", "cam", rigid_transform((1, 0, 0), (0, 0, math.sin(0.1), math.cos(0.1))))
    assert np.allclose(tree.lookup("base", "/cam"), tree.lookup("/base", "cam"))


# ---- the camera's mounting (h, θ, roll) from a robot's TF tree -------------------------------------------------------
def rotation(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def pose(R=np.eye(3), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, t
    return out


#: camera_link (x forward, y left, z up) -> its optical frame (x right, y down, z forward)
LINK_FROM_OPTICAL = pose(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]))


def robot_tree(height_m: float, pitch_rad: float, roll_rad: float, body_pitch: float = 0.0):
    """base_footprint -> base_link -> camera_link -> camera_optical_frame, with the camera mounted at ``height_m``
    above the ground looking ``pitch_rad`` (negative: down) and rolled ``roll_rad`` (REP-103, about forward)."""
    from gvdepth_core.geometry.transforms import quaternion_from_matrix

    ground_from_link = pose(rotation("y", -pitch_rad) @ rotation("x", roll_rad), (1.2, 0.1, height_m))
    ground_from_base = pose(rotation("y", body_pitch) @ rotation("z", 0.3), (0.05, -0.02, 0.35))  # any body pose
    base_from_link = np.linalg.inv(ground_from_base) @ ground_from_link
    edges = [("base_footprint", "base_link", ground_from_base), ("base_link", "camera_link", base_from_link),
             ("camera_link", "camera_optical_frame", LINK_FROM_OPTICAL)]
    tree = StaticTfTree()
    tree.add_message(tf_message(*[(p, c, T[:3, 3], quaternion_from_matrix(T[:3, :3])) for p, c, T in edges]))
    return tree


@pytest.mark.parametrize("height_m, pitch_deg, roll_deg", [(1.65, 0.0, 0.0), (1.5, -3.0, 2.0), (0.4, 5.0, -1.5)])
def test_h_and_theta_from_a_tf_tree_equal_the_params_they_encode(height_m, pitch_deg, roll_deg):
    from gvdepth_core.geometry.transforms import mounting_from_transform

    tree = robot_tree(height_m, math.radians(pitch_deg), math.radians(roll_deg))
    h, pitch, roll = mounting_from_transform(tree.lookup("base_footprint", "camera_optical_frame"))
    assert h == pytest.approx(height_m, abs=1e-9)
    assert math.degrees(pitch) == pytest.approx(pitch_deg, abs=1e-9)
    assert math.degrees(roll) == pytest.approx(roll_deg, abs=1e-9)


def test_the_tf_pitch_puts_the_ground_where_the_camera_model_does():
    """Ground points of the TF tree's ground frame, seen by the camera, have the analytic ground depth of their row
    at the TF's h and θ: the sign of the pitch is the node's."""
    from gvdepth_core.geometry.camera import Camera
    from gvdepth_core.geometry.transforms import mounting_from_transform

    tree = robot_tree(1.4, math.radians(-4.0), 0.0)
    optical_from_ground = tree.lookup("camera_optical_frame", "base_footprint")
    h, pitch, _ = mounting_from_transform(np.linalg.inv(optical_from_ground))
    camera = Camera(700.0, 700.0, 600.0, 180.0, 1200, 360, h, pitch)
    x, y = np.meshgrid(np.linspace(5, 40, 8), np.linspace(-4, 4, 5))
    points = transform_points(optical_from_ground, np.stack([x.ravel() + 1.2, y.ravel(), np.zeros(x.size)], 1))
    rows = camera.fy * points[:, 1] / points[:, 2] + camera.cy
    analytic = camera.fy * h / ((rows - camera.cy) * math.cos(pitch) - camera.fy * math.sin(pitch))
    np.testing.assert_allclose(points[:, 2], analytic, rtol=1e-9)


def test_the_transform_buffer_takes_the_newest_dynamic_edge_over_the_static_chain():
    from gvdepth_core.geometry.transforms import mounting_from_transform, quaternion_from_matrix
    from gvdepth_ros.tf import TransformBuffer

    buffer = TransformBuffer()
    link_from_optical = LINK_FROM_OPTICAL
    buffer.add_static(tf_message(("base_footprint", "base_link", (0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0)),
                                 ("camera_link", "camera_optical_frame", link_from_optical[:3, 3],
                                  quaternion_from_matrix(link_from_optical[:3, :3]))))
    with pytest.raises(TfError):  # the pan-tilt has not spoken yet
        buffer.lookup("base_footprint", "camera_optical_frame")
    for tilt in (-2.0, -6.0):  # a pan-tilt on /tf: base_link -> camera_link
        R = rotation("y", math.radians(-tilt))
        buffer.add_dynamic(tf_message(("base_link", "camera_link", (0.2, 0.0, 1.0), quaternion_from_matrix(R))))
    h, pitch, _ = mounting_from_transform(buffer.lookup("base_footprint", "camera_optical_frame"))
    assert h == pytest.approx(1.3) and math.degrees(pitch) == pytest.approx(-6.0)


def test_the_buffer_gives_the_cameras_pose_at_a_stamp_between_tf_messages_up_to_the_world_frame():
    from gvdepth_core.geometry.poses import EgoMotionError
    from gvdepth_ros.tf import TransformBuffer

    buffer = TransformBuffer()
    buffer.add_static(tf_message(("base_link", "camera_optical", (0.5, 0.0, 1.5), OPTICAL)))
    for k in range(3):  # odom -> base_link 1 m along x every 0.1 s; map -> odom a localiser's fixed correction
        buffer.add_dynamic(tf_message(("odom", "base_link", (1.0 * k, 0.0, 0.0), (0, 0, 0, 1)),
                                      ("map", "odom", (100.0, 0.0, 0.0), (0, 0, 0, 1)), stamp_ns=k * 100_000_000))
    pose = buffer.camera_pose("camera_optical", 150_000_000, "odom")  # halfway between the 2nd and 3rd messages
    np.testing.assert_allclose(pose[:3, 3], [2.0, 0.0, 1.5], atol=1e-9)
    assert buffer.camera_pose("camera_optical", 150_000_000)[0, 3] == pytest.approx(102.0)  # the chain's root: map
    with pytest.raises(EgoMotionError, match="outside"):
        buffer.camera_pose("camera_optical", 2_000_000_000, "odom")
    with pytest.raises(EgoMotionError, match="moves no frame"):
        buffer.camera_pose("other_optical", 150_000_000, "odom")

import math

import numpy as np
import pytest

from gvdepth_core.geometry import rigid_transform, transform_points
from gvdepth_ros.bags.tf import StaticTfTree, TfError


def tf_message(*edges):
    """A rosbags-typed tf2_msgs/TFMessage with (parent, child, translation, quaternion) edges."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    transforms = [T["geometry_msgs/msg/TransformStamped"](
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id=parent), child_frame_id=child,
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

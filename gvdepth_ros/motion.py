"""The camera's pose for the temporal filter, from what the robot publishes (no rclpy import): ``/tf`` (the dynamic
chain above the camera, up to ``temporal_world_frame``), else a nav_msgs/Odometry pose composed with the camera's
mounting, else nothing (the camera's own images then, in :class:`~gvdepth_core.temporal.temporal_depth.TemporalDepth`).

The mounting under odometry is ``/tf_static``'s from the odometry's child frame to the camera where it has one;
without it, the h/θ mounting of the parameters (a frame on the ground under the camera, x forward). The latter
misses the lever arm between base_link and the camera: under rotation the camera's motion is off by the
arm times the angle (a 1.5 m arm in a 10°/s turn at 10 Hz: 2.6 cm a frame), a few percent of a keyframe baseline.
"""
from __future__ import annotations

import numpy as np

from gvdepth_core.geometry.poses import EgoMotionError
from gvdepth_core.geometry.camera import Camera
from gvdepth_core.inference.scan import ground_from_optical

from .odometry import PoseHistory
from .tf import TfError, TransformBuffer


def camera_pose(ego_motion: str, frame_id: str, stamp_ns: int, camera: Camera, transforms: TransformBuffer | None,
                poses: PoseHistory | None, world_frame: str = "odom", odometry_timeout_s: float = 0.5
                ) -> tuple[np.ndarray | None, str, str]:
    """(world_from_camera or None, its source "tf" / "odom" / "none", why there is none: "" where there is one).

    ``transforms`` None: the node has no /tf (PyPI's rclpy lacks tf2_msgs); ``poses`` None: no odometry
    subscription. ``ego_motion``: auto (tf, then odometry), tf, odom, or visual (none here: the images give it)."""
    why = []
    if ego_motion in ("auto", "tf"):
        if transforms is None:
            why.append("no /tf (tf2_msgs is not installed)")
        else:
            try:
                return transforms.camera_pose(frame_id, stamp_ns, world_frame), "tf", ""
            except (EgoMotionError, TfError) as err:
                why.append(f"/tf: {err}")
    if ego_motion in ("auto", "odom"):
        body = poses.at(stamp_ns, odometry_timeout_s) if poses is not None else None
        if body is None:
            why.append("no odometry within odometry_timeout" if poses is not None else "no odometry subscription")
        else:
            mount = None
            if transforms is not None and poses.child_frame:
                try:
                    mount = transforms.static.lookup(poses.child_frame, frame_id)
                except TfError:
                    mount = None
            if mount is None:  # the parameters' mounting: the camera above a ground frame, x forward
                mount = ground_from_optical(camera)
            return body @ mount, "odom", ""
    if ego_motion == "visual":
        return None, "none", "ego_motion is visual"
    return None, "none", "; ".join(why)

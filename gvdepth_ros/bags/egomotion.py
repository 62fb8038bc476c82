"""A bag's ego-motion as the camera's pose track (:class:`gvdepth_core.geometry.poses.PoseTrack`), from ``/tf`` (the
dynamic chain above the camera, e.g. odom -> base_link, composed with ``/tf_static`` down to the optical frame) or
from an odometry topic (nav_msgs/Odometry: the child frame's pose, then ``/tf_static`` to the camera).
"""
from __future__ import annotations

import numpy as np

from gvdepth_core.geometry.poses import EgoMotionError, PoseTrack
from gvdepth_core.geometry.formulas import rigid_transform

from ..sync import stamp_to_ns
from .io import BagReader
from ..tf import StaticTfTree, TfError

#: the dynamic transforms topic
TF_TOPIC = "/tf"


def _pose(position, orientation) -> np.ndarray:
    return rigid_transform((position.x, position.y, position.z), (orientation.x, orientation.y, orientation.z, orientation.w))


def read_dynamic_tf(reader: BagReader, topic: str = TF_TOPIC) -> dict[tuple[str, str], PoseTrack]:
    """Every dynamic edge (parent, child) of a bag's ``/tf`` as a track of ``T_parent_child`` by header stamp."""
    edges: dict[tuple[str, str], dict[int, np.ndarray]] = {}
    for item in reader.messages([topic]):
        if item.message is None:
            continue
        for stamped in item.message.transforms:
            t = stamped.transform
            key = (stamped.header.frame_id.lstrip("/"), stamped.child_frame_id.lstrip("/"))
            edges.setdefault(key, {})[stamp_to_ns(stamped.header.stamp)] = _pose(t.translation, t.rotation)
    return {key: PoseTrack(tuple(sorted(poses)), tuple(poses[s] for s in sorted(poses)), f"{topic} {key[0]} -> {key[1]}")
            for key, poses in edges.items()}


def odometry_camera_track(reader: BagReader, topic: str, static: StaticTfTree, camera_frame: str) -> PoseTrack:
    """``world_from_camera`` from nav_msgs/Odometry on ``topic``: its pose of ``child_frame_id`` in its header frame,
    times the static mount of the camera on that child frame."""
    stamps, poses, child = [], [], None
    for item in reader.messages([topic]):
        if item.message is None:
            continue
        msg = item.message
        child = child or msg.child_frame_id.lstrip("/")
        stamps.append(stamp_to_ns(msg.header.stamp))
        poses.append(_pose(msg.pose.pose.position, msg.pose.pose.orientation))
    if not stamps:
        raise EgoMotionError(f"{topic}: no readable odometry message")
    try:
        mount = static.lookup(child, camera_frame) if child else np.eye(4)
    except TfError as err:
        raise EgoMotionError(f"{topic} gives the pose of {child!r}, but {err}") from err
    order = np.argsort(stamps, kind="stable")
    unique = [i for k, i in enumerate(order) if k == 0 or stamps[i] != stamps[order[k - 1]]]
    return PoseTrack(tuple(stamps[i] for i in unique), tuple(poses[i] @ mount for i in unique), f"odometry {topic}")


class GroundMounting:
    """The camera's height, pitch and roll over a ground frame (``base_footprint``: on the ground, z up) from a bag's
    TF, at each image stamp: ``/tf_static``, and ``/tf`` where it moves a frame of the chain (a pan-tilt, a body on
    its suspension). What ``--ground-frame`` gives replay, evaluate, calibrate and adapt, as ``ground_frame`` gives
    the node."""

    def __init__(self, reader: BagReader, ground_frame: str, static: StaticTfTree | None = None):
        self.ground_frame = ground_frame.lstrip("/")
        if static is None:
            static = StaticTfTree()
            if "/tf_static" in reader.topics:
                for item in reader.messages(["/tf_static"]):
                    if item.message is not None:
                        static.add_message(item.message)
        self.static = static
        self.dynamic = read_dynamic_tf(reader) if TF_TOPIC in reader.topics else {}

    def transform(self, camera_frame: str, stamp_ns: int) -> np.ndarray:
        """``T_ground_camera`` at ``stamp_ns`` (TfError, naming the ground frame, where the frames do not connect)."""
        tree = self.static
        if self.dynamic:
            tree = StaticTfTree()
            for parent, child, transform in self.static.transforms():
                tree.add(parent, child, transform)
            for (parent, child), track in self.dynamic.items():
                try:
                    tree.add(parent, child, track.at(stamp_ns))
                except EgoMotionError:  # this edge has no pose near the stamp: it cannot take part
                    continue
        try:
            return tree.lookup(self.ground_frame, camera_frame)
        except TfError as err:
            raise TfError(f"--ground-frame {self.ground_frame}: {err}") from err

    def at(self, camera_frame: str, stamp_ns: int) -> tuple[float, float, float]:
        """(height m, pitch rad, roll rad) of ``camera_frame`` at ``stamp_ns``."""
        from gvdepth_core.geometry.transforms import mounting_from_transform

        return mounting_from_transform(self.transform(camera_frame, stamp_ns))

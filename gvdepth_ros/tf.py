"""TF without tf2: static chains (/tf_static in bags) and the buffer the node looks its camera's mounting up in."""
from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from gvdepth_core.geometry.poses import EgoMotionError, PoseTrack
from gvdepth_core.geometry.transforms import rigid_transform


class TfError(LookupError):
    """No chain of static transforms connects the two frames."""


class StaticTfTree:
    """Static transforms between frames; looks up the composed transform between any two connected frames.

    An edge parent -> child stores ``T_parent_child`` (it maps child-frame points into the parent frame), as
    geometry_msgs/TransformStamped does with header.frame_id = parent and child_frame_id = child.
    """

    def __init__(self) -> None:
        self._edges: dict[str, dict[str, np.ndarray]] = {}
        self._given: dict[tuple[str, str], np.ndarray] = {}  # as added (parent, child), for writing them out again

    def add(self, parent: str, child: str, transform: np.ndarray) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        self._given[(parent, child)] = transform
        self._edges.setdefault(parent, {})[child] = transform
        self._edges.setdefault(child, {})[parent] = np.linalg.inv(transform)

    def add_message(self, msg: Any) -> int:
        """Add every transform of a tf2_msgs/TFMessage (rclpy or rosbags); returns how many."""
        for stamped in msg.transforms:
            t, q = stamped.transform.translation, stamped.transform.rotation
            self.add(stamped.header.frame_id, stamped.child_frame_id,
                     rigid_transform((t.x, t.y, t.z), (q.x, q.y, q.z, q.w)))
        return len(msg.transforms)

    def transforms(self) -> list[tuple[str, str, np.ndarray]]:
        """(parent, child, T_parent_child) as they were added (the last of each pair)."""
        return [(parent, child, transform) for (parent, child), transform in self._given.items()]

    @property
    def frames(self) -> list[str]:
        return sorted(self._edges)

    def lookup(self, target: str, source: str) -> np.ndarray:
        """4x4 ``T_target_source``: maps points in ``source`` into ``target`` (tf2's lookupTransform order)."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        missing = [f for f in (target, source) if f not in self._edges]
        if missing:
            raise TfError(f"no static transform mentions frame(s) {', '.join(repr(m) for m in missing)}; "
                          f"known frames: {', '.join(self.frames) or 'none'}")
        # breadth-first search from target; each step composes T_target_frame @ T_frame_next
        chains = {target: np.eye(4)}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            for neighbour, transform in self._edges[frame].items():
                if neighbour not in chains:
                    chains[neighbour] = chains[frame] @ transform
                    if neighbour == source:
                        return chains[neighbour]
                    queue.append(neighbour)
        raise TfError(f"frames {target!r} and {source!r} are not connected by static transforms; "
                      f"{target!r} reaches: {', '.join(sorted(chains))}")


class TransformBuffer:
    """/tf_static with the newest /tf of each edge above it: what the node and the bag tools look up the camera's
    mounting in (``ground_frame``). Static edges stay; a dynamic edge (a pan-tilt, a body that pitches on its
    suspension) is replaced by its newest message. The recent messages of each dynamic edge are kept by stamp
    too (``history`` of them), for the camera's pose at an image's stamp (:meth:`camera_pose`)."""

    def __init__(self, history: int = 100) -> None:
        self.static = StaticTfTree()
        self._dynamic: dict[tuple[str, str], np.ndarray] = {}
        self._history: dict[tuple[str, str], deque[tuple[int, np.ndarray]]] = {}
        self._history_size = history

    def add_static(self, msg: Any) -> int:
        return self.static.add_message(msg)

    def add_dynamic(self, msg: Any) -> int:
        from .sync import stamp_to_ns

        for stamped in msg.transforms:
            t, q = stamped.transform.translation, stamped.transform.rotation
            key = (stamped.header.frame_id.lstrip("/"), stamped.child_frame_id.lstrip("/"))
            transform = rigid_transform((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
            self._dynamic[key] = transform
            edge = self._history.setdefault(key, deque(maxlen=self._history_size))
            stamp = stamp_to_ns(stamped.header.stamp)
            if edge and stamp <= edge[-1][0]:  # out of order or repeated: keep the track's stamps increasing
                continue
            edge.append((stamp, transform))
        return len(msg.transforms)

    def camera_pose(self, camera_frame: str, stamp_ns: int, world_frame: str = "") -> np.ndarray:
        """``world_from_camera`` at ``stamp_ns`` (the dynamic chain above the camera, interpolated between its
        messages, up to ``world_frame`` or the chain's root); EgoMotionError where /tf does not cover the stamp
        or does not reach the camera."""
        tracks = {key: PoseTrack(tuple(s for s, _ in edge), tuple(t for _, t in edge), f"/tf {key[0]} -> {key[1]}")
                  for key, edge in self._history.items() if edge}
        return tf_camera_track(tracks, self.static, camera_frame, [stamp_ns], world_frame).at(stamp_ns)

    def lookup(self, target: str, source: str) -> np.ndarray:
        """4x4 ``T_target_source`` over static and the newest dynamic edges (TfError where they do not connect)."""
        if not self._dynamic:
            return self.static.lookup(target, source)
        tree = StaticTfTree()
        for parent, child, transform in self.static.transforms():
            tree.add(parent, child, transform)
        for (parent, child), transform in self._dynamic.items():
            tree.add(parent, child, transform)
        return tree.lookup(target, source)


def tf_camera_track(dynamic: dict[tuple[str, str], PoseTrack], static: StaticTfTree, camera_frame: str,
                    stamps_ns: Sequence[int], world_frame: str = "") -> PoseTrack:
    """``world_from_camera`` at each image stamp: from the camera up through the static transforms to the first
    frame a dynamic edge moves, then up the dynamic chain to ``world_frame`` (empty, or not on the chain: its root,
    the world: odom, map, ...). Stopping at odom keeps a localiser's map -> odom corrections out of the motion."""
    camera_frame = camera_frame.lstrip("/")
    parent_of = {child: (parent, track) for (parent, child), track in dynamic.items()}
    moved, mount = (camera_frame, np.eye(4)) if camera_frame in parent_of else (None, None)
    for frame in (f for f in static.frames if f in parent_of and moved is None):
        try:
            moved, mount = frame, static.lookup(frame, camera_frame)  # T_moved_camera
        except TfError:
            continue
    if moved is None:
        raise EgoMotionError(f"/tf moves no frame that /tf_static connects to {camera_frame!r} (it moves: "
                             f"{', '.join(sorted(parent_of)) or 'nothing'})")
    poses = []
    for stamp in stamps_ns:
        pose, frame, seen = mount, moved, set()
        while frame in parent_of and frame not in seen and frame != world_frame:
            seen.add(frame)
            parent, track = parent_of[frame]
            pose = track.at(stamp) @ pose
            frame = parent
        poses.append(pose)
    return PoseTrack(tuple(int(s) for s in stamps_ns), tuple(poses), f"/tf ({frame} -> {camera_frame})")

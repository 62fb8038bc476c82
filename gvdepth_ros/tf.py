"""TF without tf2: static chains (/tf_static in bags) and the buffer the node looks its camera's mounting up in."""
from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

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
    suspension) is replaced by its newest message."""

    def __init__(self) -> None:
        self.static = StaticTfTree()
        self._dynamic: dict[tuple[str, str], np.ndarray] = {}

    def add_static(self, msg: Any) -> int:
        return self.static.add_message(msg)

    def add_dynamic(self, msg: Any) -> int:
        for stamped in msg.transforms:
            t, q = stamped.transform.translation, stamped.transform.rotation
            key = (stamped.header.frame_id.lstrip("/"), stamped.child_frame_id.lstrip("/"))
            self._dynamic[key] = rigid_transform((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
        return len(msg.transforms)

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

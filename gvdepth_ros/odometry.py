"""Per-frame camera pitch, and the vehicle's pose for the temporal filter, from odometry, shared by the node and bag
replay (no rclpy import).

The odometry pitch is taken nose-up positive (REP-103's rotation about +y is nose-down), the sign of
``camera_pitch``; the camera pitch for a frame is ``camera_pitch + (odometry pitch - rest pitch)``.
"""
from __future__ import annotations

import threading
from collections import deque
from typing import Any

import numpy as np

from gvdepth_core.inference.predictor import InputError

from .conversions import pitch_from_quaternion
from .sync import stamp_to_ns


def odometry_pitch(msg: Any) -> float:
    """nav_msgs/Odometry -> pitch (rad, nose up positive). Raises InputError for NaN or zero quaternions."""
    q = msg.pose.pose.orientation
    return -pitch_from_quaternion(q.x, q.y, q.z, q.w)


class PitchHistory:
    """Recent odometry pitch changes by stamp. Thread-safe (the node adds from a callback, reads in its worker)."""

    def __init__(self, rest_pitch: float | None = None, max_change: float = 0.25, size: int | None = 200):
        """``size``: samples kept (the node keeps the recent ones; replay, None, every one of its stretch)."""
        self.rest_pitch, self.max_change = rest_pitch, max_change
        self._samples: deque[tuple[int, float]] = deque(maxlen=size)
        self._lock = threading.Lock()

    def add(self, msg: Any) -> None:
        """Add an Odometry message; raises InputError (with the reason) for one that must be ignored."""
        pitch = odometry_pitch(msg)
        with self._lock:
            if self.rest_pitch is None:
                self.rest_pitch = pitch
            change = pitch - self.rest_pitch
            if abs(change) > self.max_change:
                raise InputError(f"odometry pitch change {change:.3f} rad from rest exceeds {self.max_change} rad")
            self._samples.append((stamp_to_ns(msg.header.stamp), change))

    def pitch_at(self, stamp_ns: int, camera_pitch: float, timeout_s: float) -> tuple[float, str]:
        """(camera pitch, source) for a frame: the sample nearest in stamp, or ``camera_pitch`` if none is
        within ``timeout_s``."""
        with self._lock:
            samples = list(self._samples)
        if not samples:
            return camera_pitch, "parameter (no odometry yet)"
        stamp, change = min(samples, key=lambda item: abs(item[0] - stamp_ns))
        if abs(stamp - stamp_ns) > timeout_s * 1e9:
            return camera_pitch, "parameter (odometry stale)"
        return camera_pitch + change, "odometry"


class PoseHistory:
    """Recent nav_msgs/Odometry poses by stamp: the pose of the message's ``child_frame_id`` (base_link) in its
    header frame (odom), for the temporal filter's motion. Thread-safe, as :class:`PitchHistory`."""

    def __init__(self, size: int = 200):
        self._samples: deque[tuple[int, np.ndarray]] = deque(maxlen=size)
        self.child_frame = ""
        self._lock = threading.Lock()

    def add(self, msg: Any) -> None:
        """Add an Odometry message; InputError for a pose that is not one (NaN, a zero quaternion)."""
        from gvdepth_core.geometry.transforms import rigid_transform

        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        values = np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], np.float64)
        if not np.isfinite(values).all() or np.linalg.norm(values[3:]) < 1e-6:
            raise InputError(f"odometry pose {values.round(3).tolist()} is not a pose")
        stamp = stamp_to_ns(msg.header.stamp)
        with self._lock:
            if self._samples and stamp <= self._samples[-1][0]:
                raise InputError(f"odometry stamp {stamp * 1e-9:.3f} s is not after the last one's")
            self.child_frame = msg.child_frame_id.lstrip("/") or self.child_frame
            self._samples.append((stamp, rigid_transform(values[:3], values[3:] / np.linalg.norm(values[3:]))))

    def at(self, stamp_ns: int, timeout_s: float) -> np.ndarray | None:
        """The pose at ``stamp_ns``, interpolated between the messages around it (None where none is within
        ``timeout_s``: the filter then has no motion for the frame)."""
        from gvdepth_core.geometry.poses import EgoMotionError, PoseTrack

        with self._lock:
            samples = list(self._samples)
        if not samples:
            return None
        try:
            track = PoseTrack(tuple(s for s, _ in samples), tuple(p for _, p in samples), "odometry",
                              max_gap_ns=int(timeout_s * 1e9))
            return track.at(stamp_ns)
        except EgoMotionError:
            return None

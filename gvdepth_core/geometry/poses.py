"""A time-stamped track of camera poses (4x4 ``world_from_camera`` of the REP-103 optical frame, metres),
interpolated at image stamps, and the relative motion between two poses: numpy only, for the node's path as for the
data readers (:mod:`gvdepth_core.data.egomotion` fills tracks from OXTS and LiDAR; the ROS layer from /tf and
odometry)."""
from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass

import numpy as np

from .transforms import quaternion_from_matrix, rigid_transform


class EgoMotionError(ValueError):
    """No ego-motion for a frame: a missing or unreadable source, or a stamp outside the track."""


@dataclass(frozen=True)
class PoseTrack:
    """Poses at increasing stamps (ns); :meth:`at` interpolates (linear in position, slerp in rotation) within
    ``max_gap_ns`` of a recorded pose and refuses to extrapolate."""

    stamps_ns: tuple[int, ...]
    poses: tuple[np.ndarray, ...]
    source: str = ""
    #: at most this far from the nearest pose (or between two poses) a stamp may fall
    max_gap_ns: int = 200_000_000

    def __post_init__(self) -> None:
        if len(self.stamps_ns) != len(self.poses) or not self.stamps_ns:
            raise EgoMotionError(f"{self.source or 'pose track'}: {len(self.stamps_ns)} stamps for {len(self.poses)} poses")
        if any(b <= a for a, b in zip(self.stamps_ns, self.stamps_ns[1:])):
            raise EgoMotionError(f"{self.source or 'pose track'}: stamps must increase")

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def at(self, stamp_ns: int) -> np.ndarray:
        """The pose at ``stamp_ns``."""
        stamps = self.stamps_ns
        i = bisect_left(stamps, stamp_ns)
        if i < len(stamps) and stamps[i] == stamp_ns:
            return self.poses[i]
        if i == 0 or i == len(stamps):
            nearest = stamps[0] if i == 0 else stamps[-1]
            if abs(stamp_ns - nearest) <= self.max_gap_ns // 4:  # stamps jitter by a few ms around the track's ends
                return self.poses[0 if i == 0 else -1]
            raise EgoMotionError(f"{self.source or 'pose track'}: stamp {stamp_ns} is outside the track "
                                 f"[{stamps[0]}, {stamps[-1]}]")
        if stamps[i] - stamps[i - 1] > self.max_gap_ns:
            raise EgoMotionError(f"{self.source or 'pose track'}: no pose within {self.max_gap_ns / 1e9:.2f} s of stamp {stamp_ns}")
        return interpolate_pose(self.poses[i - 1], self.poses[i], (stamp_ns - stamps[i - 1]) / (stamps[i] - stamps[i - 1]))

    def motion(self, target_ns: int, source_ns: int) -> np.ndarray:
        """``source_from_target``: maps points of the camera at ``target_ns`` to the camera at ``source_ns``."""
        return relative_motion(self.at(target_ns), self.at(source_ns))


def relative_motion(world_from_target: np.ndarray, world_from_source: np.ndarray) -> np.ndarray:
    """``source_from_target = source_from_world · world_from_target``."""
    return np.linalg.inv(np.asarray(world_from_source, np.float64)) @ np.asarray(world_from_target, np.float64)


def interpolate_pose(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """The pose a fraction ``t`` of the way from ``a`` to ``b``: translation linear, rotation by slerp."""
    qa, qb = np.array(quaternion_from_matrix(a[:3, :3])), np.array(quaternion_from_matrix(b[:3, :3]))
    if qa @ qb < 0:
        qb = -qb
    angle = math.acos(min(1.0, float(qa @ qb)))
    if angle < 1e-9:
        q = qa
    else:
        q = (math.sin((1 - t) * angle) * qa + math.sin(t * angle) * qb) / math.sin(angle)
    return rigid_transform((1 - t) * a[:3, 3] + t * b[:3, 3], q)

"""Rigid transforms in numpy (4x4 matrices, quaternions, point sets), without torch: the node and the bag tools use
them on every frame or message, and a node started from a cached graph never imports torch (geometry.py re-exports
them beside its tensor formulas)."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def rigid_transform(translation: Sequence[float], quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """4x4 transform from a translation and a unit quaternion (x, y, z, w), as in geometry_msgs/Transform."""
    x, y, z, w = (float(v) for v in quaternion_xyzw)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"invalid rotation quaternion {quaternion_xyzw}")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    out = np.eye(4)
    out[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                   [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                   [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    out[:3, 3] = [float(v) for v in translation]
    return out


def quaternion_from_matrix(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation matrix, w >= 0; the inverse of :func:`rigid_transform`'s rotation."""
    m = np.asarray(rotation, dtype=np.float64)
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0, m[1, 0] - m[0, 1])
    return x, y, z, w


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to [N, >=3] points (extra columns such as intensity are ignored).

    float32 points stay float32 (LiDAR clouds are: 5x faster than float64 for a 120k-point scan, and
    a millimetre at 100 m); anything else is computed in float64.
    """
    pts = np.asarray(points)[:, :3]
    if pts.dtype != np.float32:
        pts = pts.astype(np.float64)
    return pts @ transform[:3, :3].T.astype(pts.dtype) + transform[:3, 3].astype(pts.dtype)


def mounting_from_transform(ground_from_camera: np.ndarray) -> tuple[float, float, float]:
    """(height m, pitch rad, roll rad) of a camera from ``T_ground_camera``, the pose of its REP-103 optical frame in a
    frame on the ground with z up (``base_footprint``): height is the optical centre's z; pitch the optical axis's
    elevation (negative looks down, the sign of the node's ``camera_pitch``: the ground normal in the camera is
    ``[·, -cos θ, sin θ]``); roll the rotation about the optical axis in REP-103's sense for a body (about x forward:
    positive lifts the camera's left side)."""
    transform = np.asarray(ground_from_camera, np.float64)
    up = transform[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the ground's up axis in the optical frame
    pitch = math.asin(max(-1.0, min(1.0, float(up[2]))))
    roll = math.atan2(float(-up[0]), float(-up[1]))
    return float(transform[2, 3]), pitch, roll


def axis_rotation(axis: str, angle_rad: float) -> np.ndarray:
    """3x3 right-handed rotation by ``angle_rad`` about the frame's ``x``, ``y`` or ``z`` axis."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return {"x": np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]),
            "y": np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]),
            "z": np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])}[axis]

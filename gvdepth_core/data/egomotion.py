"""Ego-motion of datasets: the camera's :class:`~gvdepth_core.geometry.poses.PoseTrack` from OXTS GPS/IMU records
or from registered LiDAR scans (the ROS layer fills the same tracks from ``/tf`` and odometry).

Poses are 4x4 ``world_from_camera`` transforms of the camera's REP-103 optical frame, in metres: the metric scale
of self-supervision comes from them (and the camera height), never from the images.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..geometry.poses import EgoMotionError, PoseTrack
from ..geometry.transforms import rigid_transform

#: WGS84 equatorial radius (m), as the KITTI devkit's Mercator conversion uses it
EARTH_RADIUS_M = 6378137.0


# ---- KITTI OXTS -------------------------------------------------------------------------------------------------
def read_oxts(path: str | Path) -> np.ndarray:
    """One OXTS record (``oxts/data/NNNNNNNNNN.txt``): 30 values, latitude, longitude (deg), altitude (m), roll,
    pitch, yaw (rad) first (``oxts/dataformat.txt``)."""
    text = Path(path).read_text().split()
    if len(text) < 6:
        raise EgoMotionError(f"{path}: an OXTS record has 30 values, this one {len(text)}")
    try:
        return np.array([float(x) for x in text], dtype=np.float64)
    except ValueError:
        raise EgoMotionError(f"{path}: an OXTS record holds numbers only") from None


def oxts_imu_poses(records: Sequence[np.ndarray]) -> list[np.ndarray]:
    """``world_from_imu`` per record, as the KITTI devkit computes it: a Mercator projection at the first record's
    latitude, rotation ``Rz(yaw) Ry(pitch) Rx(roll)``, all relative to the first record's pose."""
    if not records:
        raise EgoMotionError("no OXTS records")
    scale = math.cos(math.radians(records[0][0]))
    poses = []
    for lat, lon, alt, roll, pitch, yaw in (r[:6] for r in records):
        t = [scale * math.radians(lon) * EARTH_RADIUS_M,
             scale * EARTH_RADIUS_M * math.log(math.tan(math.radians(90.0 + lat) / 2)), alt]
        cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rz @ ry @ rx, t
        poses.append(pose)
    first = np.linalg.inv(poses[0])
    return [first @ p for p in poses]


def read_kitti_transform(path: str | Path) -> np.ndarray:
    """A KITTI raw ``calib_*_to_*.txt`` rigid transform (its ``R:`` and ``T:`` lines) as 4x4."""
    values: dict[str, list[float]] = {}
    for line in Path(path).read_text().splitlines():
        key, sep, rest = line.partition(":")
        if sep and key.strip() in ("R", "T"):
            values[key.strip()] = [float(x) for x in rest.split()]
    if len(values.get("R", [])) != 9 or len(values.get("T", [])) != 3:
        raise EgoMotionError(f"{path}: a KITTI transform needs R (9 values) and T (3 values)")
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = np.reshape(values["R"], (3, 3)), values["T"]
    return out


def oxts_camera_track(oxts_dir: str | Path, camera_from_imu: np.ndarray, stamps_ns: Sequence[int]) -> PoseTrack:
    """The camera's ``world_from_camera`` track of a KITTI raw drive: ``oxts/data/*.txt`` (one record per synced
    frame, stamped as the frames are) moved into the camera by ``camera_from_imu``."""
    files = sorted(Path(oxts_dir).glob("*.txt"))
    if not files:
        raise EgoMotionError(f"{oxts_dir}: no OXTS records (oxts/data/*.txt)")
    if len(files) != len(stamps_ns):
        raise EgoMotionError(f"{oxts_dir}: {len(files)} OXTS records for {len(stamps_ns)} frame stamps")
    imu_from_camera = np.linalg.inv(camera_from_imu)
    poses = [p @ imu_from_camera for p in oxts_imu_poses([read_oxts(f) for f in files])]
    return PoseTrack(tuple(int(s) for s in stamps_ns), tuple(poses), f"OXTS {oxts_dir}")


# ---- LiDAR scan registration (a drive with neither OXTS nor odometry) -----------------------------------------------
class _Neighbours:
    """Nearest neighbours in a fixed cloud (cv2's FLANN k-d trees, built once: no SciPy here)."""

    def __init__(self, reference: np.ndarray):
        import cv2

        self._data = np.ascontiguousarray(reference, np.float32)  # FLANN keeps a pointer to it
        self._index = cv2.flann_Index(self._data, {"algorithm": 1, "trees": 4})

    def query(self, points: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Indices [N, k] of each point's k nearest neighbours and their squared distances."""
        indices, distances = self._index.knnSearch(np.ascontiguousarray(points, np.float32), k, params={"checks": 32})
        return indices.astype(np.int64), distances


def _normals(points: np.ndarray, tree: _Neighbours, k: int = 10) -> np.ndarray:
    """Unit surface normals of a cloud [N, 3] from its k nearest neighbours (the covariance's least eigenvector)."""
    neighbours, _ = tree.query(points, k)
    local = points[neighbours] - points[neighbours].mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
    return vectors[:, :, 0]


def register_scans(source: np.ndarray, target: np.ndarray, initial: np.ndarray | None = None, iterations: int = 20,
                   max_distance_m: float = 1.0, max_range_m: float = 40.0, source_points: int = 6000) -> tuple[np.ndarray, float]:
    """``target_from_source`` (4x4) aligning scan ``source`` onto scan ``target`` (both [N, >=3], one sensor frame) by
    point-to-plane ICP, and the RMS point-to-plane residual (m) of the inliers. Points beyond ``max_range_m`` and
    pairs farther apart than ``max_distance_m`` (shrinking to a fifth of it) are left out; ``source_points`` of the
    source's points (evenly spaced) are aligned onto the whole target."""
    def near(cloud):
        cloud = np.asarray(cloud, np.float64)[:, :3]
        return cloud[np.linalg.norm(cloud, axis=1) < max_range_m]
    src, tgt = near(source), near(target)
    src = src[:: max(1, len(src) // source_points)]
    if len(src) < 100 or len(tgt) < 100:
        raise EgoMotionError(f"scan registration needs at least 100 points within {max_range_m:g} m per scan")
    tree = _Neighbours(tgt)
    normals = _normals(tgt, tree)
    transform = np.eye(4) if initial is None else np.asarray(initial, np.float64).copy()
    residual = math.nan
    for i in range(iterations):
        gate = max_distance_m * (1.0 - 0.8 * i / max(iterations - 1, 1))
        moved = src @ transform[:3, :3].T + transform[:3, 3]
        index, distance = tree.query(moved)
        keep = distance[:, 0] < gate * gate
        if keep.sum() < 50:
            raise EgoMotionError("scan registration lost its correspondences (the scans do not overlap)")
        p, q, n = moved[keep], tgt[index[keep, 0]], normals[index[keep, 0]]
        a = np.hstack([np.cross(p, n), n])  # linearised: (p + ω×p + t - q)·n = 0
        b = -np.einsum("ij,ij->i", p - q, n)
        step, *_ = np.linalg.lstsq(a, b, rcond=None)
        wx, wy, wz, tx, ty, tz = step
        rotation = rigid_transform([0, 0, 0], [wx / 2, wy / 2, wz / 2, 1.0])[:3, :3]
        delta = np.eye(4)
        delta[:3, :3], delta[:3, 3] = rotation, [tx, ty, tz]
        transform = delta @ transform
        residual = float(np.sqrt(np.mean((a @ step - b) ** 2)))
        if np.linalg.norm(step) < 1e-6:
            break
    return transform, residual


def lidar_camera_track(scans: Sequence[np.ndarray], lidar_to_camera: np.ndarray, stamps_ns: Sequence[int]) -> PoseTrack:
    """The camera's track from consecutive LiDAR scans registered to each other (each pair started from the previous
    pair's motion: a constant-velocity guess), in the first camera's frame."""
    if len(scans) != len(stamps_ns) or len(scans) < 2:
        raise EgoMotionError(f"scan registration needs 2 or more scans, one per stamp ({len(scans)} for {len(stamps_ns)})")
    camera_from_lidar = np.asarray(lidar_to_camera, np.float64)
    lidar_from_camera = np.linalg.inv(camera_from_lidar)
    poses, guess = [np.eye(4)], np.eye(4)
    for previous, current in zip(scans, scans[1:]):
        previous_from_current, _ = register_scans(current, previous, guess)  # lidar_{t-1} from lidar_t
        guess = previous_from_current
        poses.append(poses[-1] @ camera_from_lidar @ previous_from_current @ lidar_from_camera)
    return PoseTrack(tuple(int(s) for s in stamps_ns), tuple(poses), "LiDAR scan registration (point-to-plane ICP)")

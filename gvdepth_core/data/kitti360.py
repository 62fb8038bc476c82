"""KITTI-360 (Liao, Xie and Geiger, TPAMI 2022): rectified perspective camera 00 and the Velodyne, in the dataset's
own layout (``data_2d_raw/<drive>/image_00/data_rect``, ``data_3d_raw/<drive>/velodyne_points/data``,
``calibration/``, ``data_poses/<drive>``).

A second car and camera beside KITTI's: 1408×376, f = 552.6 px, about 1.56 m high and pitched about 6° down. The
LiDAR reaches the rectified camera by the devkit's chain ``R_rect_00 · inv(T_cam_to_velo)`` (``calib_cam_to_velo``
maps the unrectified camera 00 to the Velodyne), then ``P_rect_00``. The mounting differs per frame by a few
centimetres and a degree (the car's load and the road), so each frame's h and θ are the LiDAR's ground plane,
with the drive's median where a frame's fit fails."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..geometry.formulas import Camera
from .base import DepthDataset, Sample, lidar_sample
from .kitti import read_velodyne

#: the drive's median fitted mounting (the data README: 1.556 m, -5.9°), for a frame whose ground fit fails
KITTI360_HEIGHT_M = 1.556
KITTI360_PITCH_RAD = math.radians(-5.9)


def read_calib_values(path: Path) -> dict[str, np.ndarray]:
    """``KEY: v v v`` lines of a KITTI-360 calibration file (``perspective.txt``) as flat arrays."""
    values: dict[str, np.ndarray] = {}
    for line in path.read_text().splitlines():
        key, sep, rest = line.partition(":")
        if not sep or key.strip() == "calib_time":
            continue
        try:
            values[key.strip()] = np.array([float(x) for x in rest.split()])
        except ValueError:
            raise ValueError(f"{path}: {key.strip()} is not a list of numbers") from None
    return values


def camera_from_velodyne(calibration: Path) -> tuple[np.ndarray, np.ndarray]:
    """(P_rect_00 [3, 4], the 4x4 from the Velodyne frame to the rectified camera 00's optical frame)."""
    perspective = read_calib_values(calibration / "perspective.txt")
    for key in ("P_rect_00", "R_rect_00"):
        if key not in perspective or perspective[key].size != (12 if key[0] == "P" else 9):
            raise ValueError(f"{calibration / 'perspective.txt'}: {key} is missing or the wrong size")
    to_velo = np.loadtxt(calibration / "calib_cam_to_velo.txt").reshape(-1)
    if to_velo.size != 12:
        raise ValueError(f"{calibration / 'calib_cam_to_velo.txt'}: one 3x4 [R|t] expected, got {to_velo.size} numbers")
    cam_to_velo = np.eye(4)
    cam_to_velo[:3, :] = to_velo.reshape(3, 4)
    rect = np.eye(4)
    rect[:3, :3] = perspective["R_rect_00"].reshape(3, 3)
    return perspective["P_rect_00"].reshape(3, 4), rect @ np.linalg.inv(cam_to_velo)


class Kitti360(DepthDataset):
    """One drive of KITTI-360 (``root`` holds ``data_2d_raw/``, ``data_3d_raw/`` and ``calibration/``), camera 00.

    Frames are sorted by index; their stamps are the index at 10 Hz (the timestamps files are not needed).
    ``mounting``: ``lidar`` (each frame's ground plane, the default) or ``fixed`` (``height_m``/``pitch_rad``)."""

    format_name = "kitti-360"

    @classmethod
    def recognise(cls, folder: Path) -> Path | None:
        if (folder / "calibration" / "perspective.txt").is_file() and len(cls._drives(folder)) == 1:
            return folder
        return None

    @staticmethod
    def _drives(root: Path) -> list[str]:
        return sorted(p.name for p in (root / "data_2d_raw").glob("*_sync") if (p / "image_00" / "data_rect").is_dir())

    def __init__(self, root: str | Path, drive: str | None = None, mounting: str = "lidar",
                 height_m: float = KITTI360_HEIGHT_M, pitch_rad: float = KITTI360_PITCH_RAD):
        root = Path(root)
        if mounting not in ("lidar", "fixed"):
            raise ValueError(f"mounting must be lidar or fixed, got {mounting!r}")
        if not (root / "calibration").is_dir():
            raise FileNotFoundError(f"{root} is not a KITTI-360 folder: calibration/ is missing")
        drives = self._drives(root)
        if drive is None:
            if len(drives) != 1:
                raise ValueError(f"{root} holds {len(drives)} drives ({', '.join(drives) or 'none'}): name one with drive=")
            drive = drives[0]
        elif drive not in drives:
            raise FileNotFoundError(f"{root}: no drive {drive!r} with image_00/data_rect (drives: {', '.join(drives) or 'none'})")
        self.root, self.drive, self.mounting = root, drive, mounting
        self.height_m, self.pitch_rad = height_m, pitch_rad
        self.images = root / "data_2d_raw" / drive / "image_00" / "data_rect"
        self.scans = root / "data_3d_raw" / drive / "velodyne_points" / "data"
        if not self.scans.is_dir():
            raise FileNotFoundError(f"{root}: {self.scans.relative_to(root)}/ is missing")
        self.P_rect, self.velo_to_camera = camera_from_velodyne(root / "calibration")
        self._image_files = {p.stem: p for p in sorted(self.images.iterdir()) if p.suffix in (".png", ".jpg")}
        self.names = sorted(n for n in self._image_files if (self.scans / f"{n}.bin").is_file())
        if not self.names:
            raise FileNotFoundError(f"no frame of {drive} has both an image and a scan")

    def ego_motion(self):
        # The frames here are seconds apart (a sample of the drive), too far for view synthesis or a filter;
        # ``world_from_camera`` gives a frame's pose where data_poses has it.
        return None

    def world_from_camera(self, name: str) -> np.ndarray | None:
        """Frame ``name``'s rectified camera-00-to-world pose (``cam0_to_world.txt``), None where it has none."""
        path = self.root / "data_poses" / self.drive / "cam0_to_world.txt"
        if not path.is_file():
            return None
        for line in path.read_text().splitlines():
            fields = line.split()
            if fields and int(fields[0]) == int(name):
                return np.array([float(x) for x in fields[1:17]]).reshape(4, 4)
        return None

    def mounting_of(self, points_camera: np.ndarray) -> tuple[float, float]:
        """(h, θ) of a frame from its LiDAR points in the camera frame; the fixed mounting where the fit fails."""
        if self.mounting == "fixed":
            return self.height_m, self.pitch_rad
        from ..calibrate import fit_ground_plane

        fit = fit_ground_plane(points_camera)
        return (fit.height_m, fit.pitch_rad) if fit.ok else (self.height_m, self.pitch_rad)

    def load(self, name: str) -> Sample:
        path = self._image_files[name]
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise OSError(f"cannot read {path}")
        lidar = read_velodyne(self.scans / f"{name}.bin")
        points = lidar[:, :3].astype(np.float64) @ self.velo_to_camera[:3, :3].T + self.velo_to_camera[:3, 3]
        height_m, pitch_rad = self.mounting_of(points)
        camera = Camera.from_kitti_P(self.P_rect, bgr.shape[1], bgr.shape[0], height_m, pitch_rad)
        return lidar_sample(name, bgr[..., ::-1].copy(), camera, lidar, self.velo_to_camera, int(name) * 100_000_000,
                            {"camera": "camera00_optical", "lidar": "velodyne"})

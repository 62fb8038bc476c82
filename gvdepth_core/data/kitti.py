"""KITTI file formats: object-layout calibration files and velodyne scans."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import cv2

from ..geometry import Camera
from .base import DepthDataset, Sample, lidar_sample

#: KITTI's camera height (setup documentation) and a level pitch; the paper calibrates 1.659 m, -0.664°.
KITTI_HEIGHT_M = 1.65


@dataclass(frozen=True)
class KittiCalib:
    """One KITTI object-layout calib file: P2 (3x4), R0_rect (3x3), Tr_velo_to_cam (3x4)."""

    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray

    @classmethod
    def read(cls, path: str | Path) -> "KittiCalib":
        values: dict[str, np.ndarray] = {}
        for line in Path(path).read_text().splitlines():
            if ":" not in line:
                continue
            key, rest = line.split(":", 1)
            values[key.strip()] = np.array([float(x) for x in rest.split()])
        missing = [k for k in ("P2", "R0_rect", "Tr_velo_to_cam") if k not in values]
        if missing:
            raise ValueError(f"{path}: KITTI calib lacks {', '.join(missing)}")
        return cls(values["P2"].reshape(3, 4), values["R0_rect"].reshape(3, 3), values["Tr_velo_to_cam"].reshape(3, 4))

    def velo_to_camera(self) -> np.ndarray:
        """4x4 transform from the velodyne frame to the optical frame of camera 2 (the colour image).

        P2 = K [I | t2] in rectified coordinates, so camera 2 sits at -t2 from the rectified origin:
        X_cam2 = R0_rect Tr_velo_to_cam X_velo + K⁻¹ P2[:, 3].
        """
        rect = np.eye(4)
        rect[:3, :3] = self.R0_rect
        velo = np.eye(4)
        velo[:3, :] = self.Tr_velo_to_cam
        shift = np.eye(4)
        shift[:3, 3] = np.linalg.solve(self.P2[:, :3], self.P2[:, 3])
        return shift @ rect @ velo

    def camera(self, width: int, height: int, height_m: float = 1.65, pitch_rad: float = 0.0) -> Camera:
        return Camera.from_kitti_P(self.P2, width, height, height_m, pitch_rad)


def read_velodyne(path: str | Path) -> np.ndarray:
    """A KITTI .bin scan as float32 [N, 4] (x, y, z, reflectance) in the velodyne frame."""
    data = np.fromfile(path, dtype=np.float32)
    if data.size % 4:
        raise ValueError(f"{path}: {data.size} floats is not a whole number of (x, y, z, r) points")
    return data.reshape(-1, 4)


class KittiObject(DepthDataset):
    """KITTI 3D-object layout: ``image_2/``, ``velodyne/``, ``calib/`` (``training/`` or its parent)."""

    format_name = "kitti-object"

    def __init__(self, root: str | Path, height_m: float = KITTI_HEIGHT_M, pitch_rad: float = 0.0):
        root = Path(root)
        if (root / "training" / "image_2").is_dir():
            root = root / "training"
        for sub in ("image_2", "velodyne", "calib"):
            if not (root / sub).is_dir():
                raise FileNotFoundError(f"{root} is not a KITTI object folder: {sub}/ is missing")
        self.root, self.height_m, self.pitch_rad = root, height_m, pitch_rad
        self.names = sorted(p.stem for p in (root / "image_2").glob("*.png"))
        if not self.names:
            raise FileNotFoundError(f"no images in {root / 'image_2'}")

    def load(self, name: str) -> Sample:
        bgr = cv2.imread(str(self.root / "image_2" / f"{name}.png"), cv2.IMREAD_COLOR)
        if bgr is None:
            raise OSError(f"cannot read {self.root / 'image_2' / name}.png")
        calib = KittiCalib.read(self.root / "calib" / f"{name}.txt")
        camera = calib.camera(bgr.shape[1], bgr.shape[0], self.height_m, self.pitch_rad)
        lidar = read_velodyne(self.root / "velodyne" / f"{name}.bin")
        # KITTI object frames have no time stamps; number them 0.1 s apart so that bags keep their order
        stamp = (self.names.index(name) + 1) * 100_000_000
        return lidar_sample(name, bgr[..., ::-1].copy(), camera, lidar, calib.velo_to_camera(), stamp,
                            {"camera": "camera2_optical", "lidar": "velodyne"})

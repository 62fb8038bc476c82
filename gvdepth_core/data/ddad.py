"""DDAD / DGP scenes: scene_*.json linking camera images, LiDAR scans and a calibration file."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..geometry.formulas import Camera, rigid_transform
from .base import DepthDataset, Sample, lidar_sample

#: DDAD's front camera as calibrated in the GVDepth paper: h 1.459 m, θ -0.519°.
DDAD_HEIGHT_M = 1.459
DDAD_PITCH_RAD = float(np.deg2rad(-0.519))


def _pose(entry: dict) -> np.ndarray:
    t, q = entry["translation"], entry["rotation"]
    return rigid_transform((t["x"], t["y"], t["z"]), (q["qx"], q["qy"], q["qz"], q["qw"]))


def _scene_files(folder: Path) -> list[Path]:
    """A scene's ``scene_<hash>.json`` (not the dataset-level ``scene_dataset_*.json`` one folder up)."""
    return sorted(p for p in folder.glob("scene_*.json") if not p.name.startswith("scene_dataset"))


class DDADScene(DepthDataset):
    """One DGP scene folder (the one holding ``scene_*.json``), one camera (default CAMERA_01, the front one).

    ``extrinsics()`` gives each sensor's pose in the vehicle frame (sensor -> vehicle), as the calibration
    file stores it. LiDAR scans are in the LiDAR sensor's frame.
    """

    format_name = "ddad"

    @classmethod
    def recognise(cls, folder: Path) -> Path | None:
        """A scene folder, or a dataset folder holding exactly one scene (one or two levels down)."""
        if _scene_files(folder):
            return folder
        scenes = sorted({p.parent for pattern in ("*/", "*/*/") for p in folder.glob(pattern + "scene_*.json")
                         if _scene_files(p.parent)})
        return scenes[0] if len(scenes) == 1 else None

    def __init__(self, root: str | Path, camera: str = "CAMERA_01", height_m: float = DDAD_HEIGHT_M,
                 pitch_rad: float = DDAD_PITCH_RAD, lidar: str = "LIDAR"):
        root = Path(root)
        scenes = _scene_files(root)
        if not scenes:
            raise FileNotFoundError(f"{root} is not a DGP scene folder: no scene_*.json")
        self.root, self.camera_name, self.lidar_name = root, camera, lidar
        self.height_m, self.pitch_rad = height_m, pitch_rad
        scene = json.loads(scenes[0].read_text())
        data = {d["key"]: d for d in scene["data"]}
        self._frames: dict[str, tuple[dict, dict, str]] = {}
        for sample in scene["samples"]:
            datums = [data[k] for k in sample["datum_keys"] if k in data]
            image = next((d for d in datums if d["id"]["name"] == camera), None)
            cloud = next((d for d in datums if d["id"]["name"] == lidar), None)
            if image and cloud:
                name = Path(image["datum"]["image"]["filename"]).stem
                self._frames[name] = (image, cloud, sample["calibration_key"])
        self.names = sorted(self._frames)
        if not self.names:
            raise FileNotFoundError(f"{root}: no sample has both {camera} and {lidar}")

    def extrinsics(self, calibration_key: str) -> dict[str, np.ndarray]:
        calib = json.loads((self.root / "calibration" / f"{calibration_key}.json").read_text())
        return {name: _pose(e) for name, e in zip(calib["names"], calib["extrinsics"])}

    def _intrinsics(self, calibration_key: str) -> dict:
        calib = json.loads((self.root / "calibration" / f"{calibration_key}.json").read_text())
        return calib["intrinsics"][calib["names"].index(self.camera_name)]

    def load(self, name: str) -> Sample:
        image_datum, cloud_datum, calibration_key = self._frames[name]
        bgr = cv2.imread(str(self.root / image_datum["datum"]["image"]["filename"]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise OSError(f"cannot read {image_datum['datum']['image']['filename']}")
        k = self._intrinsics(calibration_key)
        camera = Camera(k["fx"], k["fy"], k["cx"], k["cy"], bgr.shape[1], bgr.shape[0], self.height_m, self.pitch_rad)
        scan = np.load(self.root / cloud_datum["datum"]["point_cloud"]["filename"])["data"].astype(np.float64)
        poses = self.extrinsics(calibration_key)
        lidar_to_camera = np.linalg.inv(poses[self.camera_name]) @ poses[self.lidar_name]
        stamp_ns = int(name) * 100  # DGP file names count 100 ns ticks
        return lidar_sample(name, bgr[..., ::-1].copy(), camera, scan, lidar_to_camera, stamp_ns,
                            {"camera": f"{self.camera_name.lower()}_optical", "lidar": self.lidar_name.lower()})

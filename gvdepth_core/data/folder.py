"""Image + depth folders: the KITTI depth benchmark's annotated GT, and a generic layout for users' own data."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import yaml

from ..geometry.formulas import Camera
from .base import DepthDataset, Sample
from .kitti import KITTI_HEIGHT_M

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def read_depth_png(path: Path, scale: float = 256.0) -> np.ndarray:
    """uint16 depth PNG -> metres (value / scale), NaN where 0 (KITTI's convention)."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16:
        raise OSError(f"{path} is not a 16-bit depth PNG")
    depth = raw.astype(np.float32) / scale
    depth[raw == 0] = np.nan
    return depth


def _read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise OSError(f"cannot read {path}")
    return bgr[..., ::-1].copy()


class KittiDepth(DepthDataset):
    """KITTI depth-benchmark GT: ``rgb/*.png`` and ``depth/*.png`` (value/256 m, 0 invalid); intrinsics from a
    ``test_annotations.json`` (``cam_in`` = fx, fy, cx, cy) when there is one, else from ``fx fy cx cy`` given."""

    format_name = "kitti-depth"

    def __init__(self, root: str | Path, intrinsics: tuple[float, float, float, float] | None = None,
                 height_m: float = KITTI_HEIGHT_M, pitch_rad: float = 0.0):
        root = Path(root)
        if not (root / "rgb").is_dir() or not (root / "depth").is_dir():
            raise FileNotFoundError(f"{root} is not a KITTI depth folder: rgb/ and depth/ are needed")
        self.root, self.height_m, self.pitch_rad = root, height_m, pitch_rad
        self.names = sorted(p.stem for p in (root / "rgb").glob("*.png") if (root / "depth" / p.name).is_file())
        self.intrinsics: dict[str, tuple[float, ...]] = {}
        self.scale: dict[str, float] = {}
        annotations = root / "test_annotations.json"
        if annotations.is_file():
            for entry in json.loads(annotations.read_text())["files"]:
                name = Path(entry["rgb"]).stem
                self.intrinsics[name] = tuple(entry["cam_in"])
                self.scale[name] = float(entry.get("depth_scale", 256.0))
        missing = [n for n in self.names if n not in self.intrinsics]
        if missing and intrinsics is None:
            raise ValueError(f"{root}: no intrinsics for {missing[0]} (no test_annotations.json entry); pass intrinsics")
        for name in missing:
            self.intrinsics[name] = tuple(intrinsics)

    def load(self, name: str) -> Sample:
        rgb = _read_rgb(self.root / "rgb" / f"{name}.png")
        fx, fy, cx, cy = self.intrinsics[name]
        camera = Camera(fx, fy, cx, cy, rgb.shape[1], rgb.shape[0], self.height_m, self.pitch_rad)
        depth = read_depth_png(self.root / "depth" / f"{name}.png", self.scale.get(name, 256.0))
        return Sample(name, rgb, camera, depth)


class DepthFolder(DepthDataset):
    """A generic folder: ``images/NAME.{png,jpg}``, ``depth/NAME.npy`` (metres, float) or ``depth/NAME.png``
    (uint16, value / ``depth_scale``), and ``camera.yaml`` with ``fx, fy, cx, cy, height_m, pitch_rad`` (and
    optionally ``depth_scale``, default 256)."""

    format_name = "folder"

    def __init__(self, root: str | Path):
        root = Path(root)
        config = root / "camera.yaml"
        if not (root / "images").is_dir() or not (root / "depth").is_dir() or not config.is_file():
            raise FileNotFoundError(f"{root} needs images/, depth/ and camera.yaml")
        cam = yaml.safe_load(config.read_text()) or {}
        missing = [k for k in ("fx", "fy", "cx", "cy", "height_m", "pitch_rad") if k not in cam]
        if missing:
            raise ValueError(f"{config}: missing {', '.join(missing)}")
        self.root, self.cam, self.depth_scale = root, cam, float(cam.get("depth_scale", 256.0))
        self.names = sorted(p.stem for p in (root / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
                            and self._depth_path(p.stem) is not None)

    def _depth_path(self, name: str) -> Path | None:
        for suffix in (".npy", ".png"):
            path = self.root / "depth" / f"{name}{suffix}"
            if path.is_file():
                return path
        return None

    def load(self, name: str) -> Sample:
        image_path = next(p for p in (self.root / "images").glob(f"{name}.*") if p.suffix.lower() in IMAGE_SUFFIXES)
        rgb = _read_rgb(image_path)
        c = self.cam
        camera = Camera(c["fx"], c["fy"], c["cx"], c["cy"], rgb.shape[1], rgb.shape[0], c["height_m"], c["pitch_rad"])
        path = self._depth_path(name)
        depth = np.load(path).astype(np.float32) if path.suffix == ".npy" else read_depth_png(path, self.depth_scale)
        depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"{path}: depth is {depth.shape}, image {rgb.shape[:2]}")
        return Sample(name, rgb, camera, depth)

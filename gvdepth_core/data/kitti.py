"""KITTI file formats: object-layout calibration files and velodyne scans."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import cv2

from ..geometry.formulas import Camera
from .base import DepthDataset, ObjectBox, Sample, lidar_sample

#: KITTI's camera height (setup documentation) and a level pitch; the paper calibrates 1.659 m, -0.664°.
KITTI_HEIGHT_M = 1.65


@dataclass(frozen=True)
class KittiCalib:
    """One KITTI object-layout calib file: P2 (3x4), R0_rect (3x3), Tr_velo_to_cam (3x4)."""

    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    #: how far the right colour camera (3) sits right of the left one (2), metres; raw calibration only
    stereo_baseline_m: float | None = None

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

    @classmethod
    def read_raw(cls, date_dir: str | Path) -> "KittiCalib":
        """KITTI raw calibration (calib_cam_to_cam.txt + calib_velo_to_cam.txt of one recording date)."""
        from .egomotion import read_kitti_transform

        date_dir = Path(date_dir)
        for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
            if not (date_dir / name).is_file():
                raise FileNotFoundError(f"KITTI raw calibration {date_dir / name} is missing")
        values: dict[str, np.ndarray] = {}
        for line in (date_dir / "calib_cam_to_cam.txt").read_text().splitlines():
            key, sep, rest = line.partition(":")
            if sep and key != "calib_time":
                values[key.strip()] = np.array([float(x) for x in rest.split()])
        velo = read_kitti_transform(date_dir / "calib_velo_to_cam.txt")[:3]  # its R: and T: lines
        P2 = values["P_rect_02"].reshape(3, 4)
        baseline = None
        if "P_rect_03" in values:  # rectified: P_i = K [I | t_i], camera 3 sits (t2 - t3)_x right of camera 2
            P3 = values["P_rect_03"].reshape(3, 4)
            baseline = float((P2[0, 3] - P3[0, 3]) / P3[0, 0])
        return cls(P2, values["R_rect_00"].reshape(3, 3), velo, baseline)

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

    def camera(self, width: int, height: int, height_m: float = KITTI_HEIGHT_M, pitch_rad: float = 0.0) -> Camera:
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

    @classmethod
    def recognise(cls, folder: Path) -> Path | None:
        return folder if (folder / "image_2").is_dir() or (folder / "training" / "image_2").is_dir() else None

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
        sample = lidar_sample(name, bgr[..., ::-1].copy(), camera, lidar, calib.velo_to_camera(), stamp,
                              {"camera": "camera2_optical", "lidar": "velodyne"})
        label = self.root / "label_2" / f"{name}.txt"
        if label.is_file():
            sample.boxes = read_label(label)
        return sample


#: label_2 classes that stand on the ground (DontCare and Misc are left out)
LABELLED_OBJECTS = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram")


def read_label(path: str | Path) -> list[ObjectBox]:
    """The objects of a KITTI ``label_2`` file: class, truncation, occlusion, alpha, 2D box, 3D size, 3D location
    (bottom centre, camera coordinates) and yaw per line."""
    boxes = []
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        fields = line.split()
        if not fields or fields[0] not in LABELLED_OBJECTS:
            continue
        if len(fields) < 15:
            raise ValueError(f"{path}:{number}: a label line has 15 fields, this one {len(fields)}")
        values = [float(x) for x in fields[1:15]]
        boxes.append(ObjectBox(fields[0], tuple(values[3:7]), values[12], values[0], int(values[1])))
    return boxes


#: tracklet classes (KITTI raw ``tracklet_labels.xml``) as label_2 names
TRACKLET_CLASSES = {"Person (sitting)": "Person_sitting", "Person_sitting": "Person_sitting"}


def read_tracklets(path: str | Path) -> dict[int, list[tuple[str, np.ndarray, np.ndarray, int]]]:
    """A drive's ``tracklet_labels.xml`` by frame: (class, 8 box corners [8, 3] in the LiDAR frame, the box's bottom
    centre [3], occlusion) per labelled object, for the classes that stand on the ground (:data:`LABELLED_OBJECTS`).
    Poses are the bottom centre (tx, ty, tz) and yaw rz, as the KITTI raw devkit reads them."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"{path}: not a tracklet file: {err}") from err
    frames: dict[int, list] = {}
    for item in root.iter("item"):
        kind = item.findtext("objectType")
        if kind is None:  # a pose entry, not a tracklet
            continue
        kind = TRACKLET_CLASSES.get(kind, kind)
        if kind not in LABELLED_OBJECTS:
            continue
        h, w, l = (float(item.findtext(k)) for k in ("h", "w", "l"))
        first = int(item.findtext("first_frame"))
        x = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
        y = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
        z = np.array([0, 0, 0, 0, h, h, h, h], float)
        poses = item.find("poses")
        for offset, pose in enumerate(p for p in poses.iter("item") if p.find("tx") is not None):
            t = np.array([float(pose.findtext(k)) for k in ("tx", "ty", "tz")])
            yaw = float(pose.findtext("rz"))
            rotation = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
            corners = (rotation @ np.stack([x, y, z])).T + t
            frames.setdefault(first + offset, []).append((kind, corners, t, int(pose.findtext("occlusion") or 0)))
    return frames


def tracklet_boxes(objects, velo_to_camera: np.ndarray, camera: Camera) -> list[ObjectBox]:
    """The image boxes of a frame's tracklets (:func:`read_tracklets`): the projected corners' extent clipped to the
    image, the bottom centre's depth, and the share of the projected box outside the image as its truncation.
    Objects behind the camera or wholly outside the image are left out."""
    from ..geometry.formulas import project_points, transform_points

    boxes = []
    for kind, corners, bottom, occlusion in objects:
        u, v, z = project_points(transform_points(velo_to_camera, corners), camera)
        if (z <= 0.5).any():
            continue
        full = (u.min(), v.min(), u.max(), v.max())
        clipped = (max(full[0], 0.0), max(full[1], 0.0), min(full[2], camera.width - 1.0), min(full[3], camera.height - 1.0))
        if clipped[2] <= clipped[0] or clipped[3] <= clipped[1]:
            continue
        area = (full[2] - full[0]) * (full[3] - full[1])
        inside = (clipped[2] - clipped[0]) * (clipped[3] - clipped[1])
        depth = float(transform_points(velo_to_camera, bottom[None])[0, 2])
        boxes.append(ObjectBox(kind, tuple(float(c) for c in clipped), depth, float(1.0 - inside / area), occlusion))
    return boxes


class KittiRaw(DepthDataset):
    """One synced KITTI raw drive (``<date>_drive_<n>_sync/`` with ``image_02/data`` and
    ``velodyne_points/data``), calibrated from the ``calib_*.txt`` of its date folder (the drive's parent)."""

    format_name = "kitti-raw"

    @classmethod
    def recognise(cls, folder: Path) -> Path | None:
        return folder if (folder / "image_02" / "data").is_dir() else None

    def __init__(self, drive: str | Path, height_m: float = KITTI_HEIGHT_M, pitch_rad: float = 0.0,
                 calib_dir: str | Path | None = None, tracklets: bool = False, ego_motion: str = "oxts",
                 right: bool = False):
        """``tracklets``: label each frame with the drive's ``tracklet_labels.xml`` (``Sample.boxes``, as
        kitti-object's label_2; what copy-paste cuts). ``ego_motion``: ``oxts`` (the drive's ``oxts/``, where it has
        one), ``lidar`` (consecutive scans registered by point-to-plane ICP, ~3 s a pair here: for a drive without
        OXTS) or ``none``."""
        # ``right``: each sample carries the right colour camera of the rectified pair (``image_03``, PNG or JPEG) as
        # ``Sample.right``, a view at the stereo baseline (``P_rect_03``): for stereo view synthesis and SGM labels
        if ego_motion not in ("oxts", "lidar", "none"):
            raise ValueError(f"ego_motion must be oxts, lidar or none, got {ego_motion!r}")
        self.ego_motion_source = ego_motion
        drive = Path(drive)
        self.images, self.scans = drive / "image_02" / "data", drive / "velodyne_points" / "data"
        for folder in (self.images, self.scans):
            if not folder.is_dir():
                raise FileNotFoundError(f"{drive} is not a KITTI raw drive: {folder.relative_to(drive)}/ is missing")
        self.calib = KittiCalib.read_raw(calib_dir or drive.parent)
        self.height_m, self.pitch_rad = height_m, pitch_rad
        self.names = sorted(p.stem for p in self.images.glob("*.png") if (self.scans / f"{p.stem}.bin").is_file())
        if not self.names:
            raise FileNotFoundError(f"no frame of {drive} has both an image and a scan")
        self._stamps = self._read_stamps(drive / "image_02" / "timestamps.txt")
        self.drive, self.calib_dir = drive, Path(calib_dir or drive.parent)
        self._track = None
        self._tracklets = None
        self.right_images = drive / "image_03" / "data" if right else None
        if right:
            if not self.right_images.is_dir():
                raise FileNotFoundError(f"right: {drive} has no image_03/data/ (the right colour camera)")
            if self.calib.stereo_baseline_m is None:
                raise FileNotFoundError(f"right: {self.calib_dir / 'calib_cam_to_cam.txt'} has no P_rect_03")
        if tracklets:
            path = drive / "tracklet_labels.xml"
            if not path.is_file():
                raise FileNotFoundError(f"tracklets: {path} is missing")
            self._tracklets = read_tracklets(path)

    def _stamp(self, name: str) -> int:
        index = int(name)
        return self._stamps[index] if index < len(self._stamps) else (index + 1) * 100_000_000

    def ego_motion(self):
        """The camera's track: OXTS (``oxts/data/*.txt`` and the date's ``calib_imu_to_velo.txt``; None where the drive
        has no ``oxts/``) or LiDAR scan registration, as ``ego_motion`` says."""
        if self._track is None and self.ego_motion_source == "lidar":
            from .egomotion import lidar_camera_track

            self._track = lidar_camera_track([read_velodyne(self.scans / f"{n}.bin") for n in self.names],
                                             self.calib.velo_to_camera(), [self._stamp(n) for n in self.names])
        if self._track is None and self.ego_motion_source == "oxts" and (self.drive / "oxts" / "data").is_dir():
            from .egomotion import oxts_camera_track

            files = sorted((self.drive / "oxts" / "data").glob("*.txt"))
            stamps = [self._stamps[i] if i < len(self._stamps) else (i + 1) * 100_000_000 for i in range(len(files))]
            self._track = oxts_camera_track(self.drive / "oxts" / "data", self.camera_from_imu(), stamps)
        return self._track

    def camera_from_imu(self) -> np.ndarray:
        """4x4 from the OXTS IMU frame to camera 2's optical frame (the date's ``calib_imu_to_velo.txt``)."""
        from .egomotion import read_kitti_transform

        return self.calib.velo_to_camera() @ read_kitti_transform(self.calib_dir / "calib_imu_to_velo.txt")

    def _read_stamps(self, path: Path) -> list[int]:
        if not path.is_file():
            return [(i + 1) * 100_000_000 for i in range(len(self.names))]
        from datetime import datetime, timezone

        stamps = []
        for line in path.read_text().split("\n"):
            if line.strip():
                day, clock = line.strip().split(" ")
                whole, _, fraction = clock.partition(".")
                t = datetime.strptime(f"{day} {whole}", "%Y-%m-%d %H:%M:%S").replace(tzinfo=timezone.utc)
                stamps.append(int(t.timestamp()) * 1_000_000_000 + int((fraction + "000000000")[:9]))
        return stamps

    def load(self, name: str) -> Sample:
        bgr = cv2.imread(str(self.images / f"{name}.png"), cv2.IMREAD_COLOR)
        if bgr is None:
            raise OSError(f"cannot read {self.images / name}.png")
        camera = self.calib.camera(bgr.shape[1], bgr.shape[0], self.height_m, self.pitch_rad)
        index, stamp = int(name), self._stamp(name)
        sample = lidar_sample(name, bgr[..., ::-1].copy(), camera, read_velodyne(self.scans / f"{name}.bin"),
                              self.calib.velo_to_camera(), stamp, {"camera": "camera2_optical", "lidar": "velodyne"})
        if self._tracklets is not None:
            sample.boxes = tracklet_boxes(self._tracklets.get(index, []), self.calib.velo_to_camera(), camera)
        if self.right_images is not None:
            sample.right = self.right_view(name, camera)
        return sample

    def right_view(self, name: str, camera: Camera):
        """The right camera's image of frame ``name`` (``image_03``, PNG, else JPEG) as a view at the baseline."""
        from ..training.stereo import right_from_left
        from .base import SourceFrame

        for suffix in (".png", ".jpg"):
            path = self.right_images / f"{name}{suffix}"
            if path.is_file():
                bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if bgr is None:
                    raise OSError(f"cannot read {path}")
                if bgr.shape[:2] != (camera.height, camera.width):
                    raise OSError(f"{path} is {bgr.shape[1]}x{bgr.shape[0]}, the left image {camera.width}x{camera.height}")
                return SourceFrame(bgr[..., ::-1].copy(), camera, right_from_left(self.calib.stereo_baseline_m), 0,
                                   "right")
        raise FileNotFoundError(f"frame {name} has no right image ({self.right_images}/{name}.png or .jpg)")

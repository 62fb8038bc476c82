"""Datasets -> bags: Image, CameraInfo, PointCloud2 in the LiDAR frame, and /tf_static with the real extrinsics."""
from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from gvdepth_core.data.base import Sample

from .io import BagWriter

DEFAULT_TOPICS = {"image": "/camera/image_raw", "camera_info": "/camera/camera_info", "lidar": "/lidar/points",
                  "tf_static": "/tf_static", "odom": "/odom", "tf": "/tf"}
#: the frames of the ego-motion written as /tf: the world and the moving body the camera is mounted on
WORLD_FRAME, BODY_FRAME = "odom", "base_link"


def lidar_points(scan: np.ndarray) -> np.ndarray:
    """A LiDAR scan [N, >=3 (+intensity)] as a structured array for PointCloud2."""
    names = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("intensity", "<f4")] if scan.shape[1] > 3 else [])
    points = np.zeros(len(scan), dtype=names)
    for i, (name, _) in enumerate(names):
        points[name] = scan[:, i]
    return points


def write_samples(samples: Iterable[Sample], out: str | Path, storage: str = "mcap",
                  topics: dict[str, str] | None = None, progress: Callable[[int], None] | None = None,
                  pitch_change: Callable[[int], float] | None = None, lidar: bool = True,
                  ego_motion=None, camera_mount: np.ndarray | None = None) -> int:
    """Write samples to a bag; returns the number of frames. The LiDAR scan is stamped 10 ms before its image.

    Each distinct LiDAR-to-camera calibration gets its own LiDAR frame id (``velodyne``, ``velodyne_1``, ...)
    and /tf_static entry, since a static TF cannot change over time (KITTI object frames come from drives
    with different calibrations). ``pitch_change(index)`` (nose up positive, rad), where the source has the
    vehicle's pose, is written as /odom 5 ms before each image. ``lidar=False`` leaves the scans out (a camera-only
    bag). ``ego_motion`` (a :class:`~gvdepth_core.data.egomotion.PoseTrack` of the camera) goes out as /tf
    ``odom -> base_link`` at each image's stamp, with ``base_link -> camera`` on /tf_static (``camera_mount``:
    T_base_camera, e.g. the IMU-to-camera calibration; identity if not given), as a robot's odometry would.
    """
    topics = {**DEFAULT_TOPICS, **(topics or {})}
    count = 0
    calibrations: list[np.ndarray] = []
    mount = np.eye(4) if camera_mount is None else np.asarray(camera_mount, np.float64)
    with BagWriter(out, storage) as bag:
        for sample in samples:
            camera_frame, lidar_frame = sample.frames["camera"], sample.frames["lidar"]
            if ego_motion is not None:
                if count == 0:
                    bag.static_transform(topics["tf_static"], BODY_FRAME, camera_frame, mount, sample.stamp_ns)
                world_from_body = ego_motion.at(sample.stamp_ns) @ np.linalg.inv(mount)
                bag.static_transform(topics["tf"], WORLD_FRAME, BODY_FRAME, world_from_body, sample.stamp_ns)
            if lidar and sample.lidar_to_camera is not None:
                index = next((i for i, T in enumerate(calibrations) if np.allclose(T, sample.lidar_to_camera)), None)
                if index is None:
                    index = len(calibrations)
                    calibrations.append(sample.lidar_to_camera)
                    lidar_frame = lidar_frame if index == 0 else f"{lidar_frame}_{index}"
                    bag.static_transform(topics["tf_static"], camera_frame, lidar_frame, sample.lidar_to_camera,
                                         sample.stamp_ns)
                lidar_frame = sample.frames["lidar"] if index == 0 else f"{sample.frames['lidar']}_{index}"
            stamp = sample.stamp_ns
            if pitch_change is not None:
                bag.odometry(topics["odom"], pitch_change(count), stamp - 5_000_000)
            if lidar and sample.lidar is not None:
                bag.point_cloud(topics["lidar"], lidar_points(sample.lidar), stamp - 10_000_000, lidar_frame)
            bag.image(topics["image"], sample.image, "rgb8", stamp, camera_frame)
            bag.camera_info(topics["camera_info"], sample.camera, stamp, camera_frame)
            count += 1
            if progress:
                progress(count)
    return count

"""Datasets -> bags: Image, CameraInfo, PointCloud2 in the LiDAR frame, and /tf_static with the real extrinsics."""
from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from gvdepth_core.data.base import Sample

from .io import BagWriter

DEFAULT_TOPICS = {"image": "/camera/image_raw", "camera_info": "/camera/camera_info", "lidar": "/lidar/points",
                  "tf_static": "/tf_static", "odom": "/odom", "tf": "/tf",
                  "right_image": "/camera_right/image_raw", "right_camera_info": "/camera_right/camera_info"}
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
                  ego_motion=None, camera_mount: np.ndarray | None = None, image_format: str = "raw") -> int:
    """Write samples to a bag; returns the number of frames. The LiDAR scan is stamped 10 ms before its image.

    Each distinct LiDAR-to-camera calibration gets its own LiDAR frame id (``velodyne``, ``velodyne_1``, ...)
    and /tf_static entry, since a static TF cannot change over time (KITTI object frames come from drives
    with different calibrations). ``pitch_change(index)`` (nose up positive, rad), where the source has the
    vehicle's pose, is written as /odom 5 ms before each image. ``lidar=False`` leaves the scans out (a camera-only
    bag). ``ego_motion`` (a :class:`~gvdepth_core.geometry.poses.PoseTrack` of the camera) goes out as /tf
    ``odom -> base_link`` at each image's stamp, with ``base_link -> camera`` on /tf_static (``camera_mount``:
    T_base_camera, e.g. the IMU-to-camera calibration; identity if not given), as a robot's odometry would.
    ``image_format`` "jpeg" or "png": the images as image_transport's compressed plugin writes them, on
    ``<image topic>/compressed`` (sensor_msgs/CompressedImage), as most robots record. A sample's right camera
    (``Sample.right``, a rectified stereo partner) goes out on ``right_image`` in the same format, stamped as the
    left, with a CameraInfo whose ``P[0, 3] = -f_x B`` and ``<camera>_right`` on /tf_static at the baseline.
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
            if image_format == "raw":
                bag.image(topics["image"], sample.image, "rgb8", stamp, camera_frame)
            else:
                bag.compressed_image(f"{topics['image']}/compressed", sample.image, "rgb8", stamp, camera_frame,
                                     codec=image_format)
            bag.camera_info(topics["camera_info"], sample.camera, stamp, camera_frame)
            if sample.right is not None:
                right_frame = f"{camera_frame}_right"
                baseline = -float(sample.right.source_from_target[0, 3])
                if count == 0:
                    bag.static_transform(topics["tf_static"], camera_frame, right_frame,
                                         np.linalg.inv(sample.right.source_from_target), stamp)
                if image_format == "raw":
                    bag.image(topics["right_image"], sample.right.image, "rgb8", stamp, right_frame)
                else:
                    bag.compressed_image(f"{topics['right_image']}/compressed", sample.right.image, "rgb8", stamp,
                                         right_frame, codec=image_format)
                bag.camera_info(topics["right_camera_info"], sample.camera, stamp, right_frame, baseline_m=baseline)
            count += 1
            if progress:
                progress(count)
    return count


#: the frames of a robot's description, as robot_state_publisher puts them on /tf_static
ROBOT_FRAMES = ("base_footprint", "base_link", "camera_link", "camera_optical_frame", "lidar_link")


def robot_mounting(height_m: float, pitch_rad: float, roll_rad: float = 0.0, forward_m: float = 1.2) -> np.ndarray:
    """``T_footprint_optical``: a camera ``forward_m`` ahead of base_footprint (on the ground, z up), ``height_m`` above
    it, looking ``pitch_rad`` down (negative) and rolled ``roll_rad`` (REP-103, about forward), optical frame."""
    from gvdepth_core.geometry.transforms import axis_rotation

    out = np.eye(4)
    # about y (left) positive is nose down; then the roll about forward; then the link (x fwd) <- optical (z fwd)
    out[:3, :3] = axis_rotation("y", -pitch_rad) @ axis_rotation("x", roll_rad) @ LINK_FROM_OPTICAL[:3, :3]
    out[:3, 3] = [forward_m, 0.0, height_m]
    return out


def write_robot_bag(samples: Iterable[Sample], out: str | Path, *, lens_of=None, image_format: str = "jpeg",
                    storage: str = "mcap", mounting: np.ndarray | None = None,
                    progress: Callable[[int], None] | None = None) -> int:
    """A bag as a robot records it: images as image_transport's compressed plugin writes them
    (``/camera/image_raw/compressed``; ``image_format`` raw for sensor_msgs/Image), the raw camera's own CameraInfo
    (``lens_of(camera)``: its :class:`~gvdepth_core.inference.rectify.Lens`, the images distorted with it; None: pinhole), the
    LiDAR in ``lidar_link`` and /tf_static from the robot's description: base_footprint -> base_link ->
    camera_link -> camera_optical_frame, base_link -> lidar_link. ``mounting`` (T_footprint_optical, e.g.
    :func:`robot_mounting`) defaults to each first sample's camera height and pitch. Made for benchmarks and tests:
    real frames recorded the way robots record them."""
    from gvdepth_core.inference.rectify import distort_image

    footprint, base, link, optical, lidar = ROBOT_FRAMES
    count = 0
    with BagWriter(out, storage) as bag:
        for sample in samples:
            stamp = sample.stamp_ns
            lens = lens_of(sample.camera) if lens_of is not None else None
            if count == 0:
                ground_from_optical = mounting if mounting is not None else \
                    robot_mounting(sample.camera.height_m, sample.camera.pitch_rad)
                footprint_from_base = np.eye(4)
                footprint_from_base[2, 3] = 0.3
                base_from_link = np.linalg.inv(footprint_from_base) @ ground_from_optical @ np.linalg.inv(LINK_FROM_OPTICAL)
                bag.static_transform("/tf_static", footprint, base, footprint_from_base, stamp)
                bag.static_transform("/tf_static", base, link, base_from_link, stamp)
                bag.static_transform("/tf_static", link, optical, LINK_FROM_OPTICAL, stamp)
                if sample.lidar_to_camera is not None:
                    base_from_lidar = base_from_link @ LINK_FROM_OPTICAL @ sample.lidar_to_camera
                    bag.static_transform("/tf_static", base, lidar, base_from_lidar, stamp)
            if sample.lidar is not None:
                bag.point_cloud("/lidar/points", lidar_points(sample.lidar), stamp - 10_000_000, lidar)
            image = sample.image if lens is None else distort_image(sample.image, lens)
            if image_format == "raw":
                bag.image("/camera/image_raw", image, "rgb8", stamp, optical)
            else:
                bag.compressed_image("/camera/image_raw/compressed", image, "rgb8", stamp, optical, codec=image_format)
            bag.camera_info("/camera/camera_info", sample.camera, stamp, optical, lens=lens)
            count += 1
            if progress:
                progress(count)
    return count


#: camera_link (x forward, y left, z up) <- its optical frame (x right, y down, z forward)
LINK_FROM_OPTICAL = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])

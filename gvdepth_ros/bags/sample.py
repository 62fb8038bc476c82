"""The sample bag in bags/: a short synthetic drive, made with the project's own synthetic world.

KITTI-like camera (416 px wide), a 64-beam LiDAR-like scan mounted 0.3 m behind and 0.08 m above the camera
in a REP-103 body frame, /tf_static between them, and /odom with a pitch oscillation as from braking and
bumps; every frame is rendered at the pitch that /odom reports. Regenerate with
``gvdepth make-sample-bag bags/sample_synthetic``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gvdepth_core.data.synthetic import SyntheticWorld
from gvdepth_core.geometry import transform_points

from .convert import DEFAULT_TOPICS, lidar_points
from .io import BagWriter

ODOM_TOPIC = "/odom"
# body (x forward, y left, z up) -> optical (x right, y down, z forward), then the mounting offset
CAMERA_FROM_LIDAR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.3], [0, 0, 0, 1.0]])


def write_sample_bag(out: str | Path, frames: int = 12, width: int = 416, seed: int = 7) -> Path:
    world = SyntheticWorld("kitti", frames, width=width, seed=seed, lidar=True, pitch_jitter_deg=0.05,
                           pitch_oscillation_deg=0.6, oscillation_period_s=1.2)
    lidar_from_camera = np.linalg.inv(CAMERA_FROM_LIDAR)
    with BagWriter(out, "mcap") as bag:
        for index, sample in enumerate(world):
            stamp = sample.stamp_ns
            if index == 0:
                bag.static_transform(DEFAULT_TOPICS["tf_static"], "camera_optical", "velodyne", CAMERA_FROM_LIDAR, stamp)
            bag.odometry(ODOM_TOPIC, world.pitch_change(index), stamp - 5_000_000)
            scan = transform_points(lidar_from_camera, sample.lidar)
            bag.point_cloud(DEFAULT_TOPICS["lidar"], lidar_points(scan), stamp - 10_000_000, "velodyne")
            bag.image(DEFAULT_TOPICS["image"], sample.image, "rgb8", stamp, "camera_optical")
            bag.camera_info(DEFAULT_TOPICS["camera_info"], sample.camera, stamp, "camera_optical")
    return Path(out)

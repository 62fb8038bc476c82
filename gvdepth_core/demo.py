"""A generated driving frame for the demo and smoke tests (until replay of the sample bag replaces it)."""
from __future__ import annotations

import cv2
import numpy as np
import torch

from .geometry.formulas import Camera, project_points, row_for_ground_ratio


def kitti_like_camera(width: int = 1242) -> Camera:
    """The synthetic world's KITTI preset (f ≈ 721 px at 1242 x 375, h 1.659 m, θ -0.664°) at ``width``."""
    from .data.synthetic import PRESETS, preset_camera

    return preset_camera(PRESETS["kitti"], width)


def make_demo_frame(camera: Camera, seed: int = 0) -> np.ndarray:
    """RGB uint8 road scene drawn with the camera's own ground geometry: sky, road, lane lines, boxes."""
    rng = np.random.default_rng(seed)
    cam = camera.tensor(torch.float64)[None]
    horizon = int(np.clip(camera.horizon_row, 0, camera.height - 1))
    image = np.zeros((camera.height, camera.width, 3), np.uint8)
    sky = np.linspace(235, 150, max(horizon, 1))[:, None]
    image[:horizon] = np.stack([sky * 0.75, sky * 0.85, sky], -1).astype(np.uint8)
    image[horizon:] = (95, 95, 100)

    def to_pixel(x_m: float, z_m: float) -> tuple[int, int]:
        """Pixel of the ground point x_m to the right, z_m ahead (row from the ground geometry)."""
        v = float(row_for_ground_ratio(z_m / camera.height_m, cam))
        u = project_points(np.array([[x_m, 0.0, z_m]]), camera)[0][0]
        return int(round(u)), int(round(v))

    for lane_x in (-5.4, -1.8, 1.8, 5.4):
        pts = np.array([to_pixel(lane_x, z) for z in np.geomspace(2.0, 80.0, 40)], np.int32)
        cv2.polylines(image, [pts], False, (230, 230, 230), 2, cv2.LINE_AA)
    boxes = [(rng.uniform(-7, 7), rng.uniform(8, 40)) for _ in range(4)]
    for x, z in sorted(boxes, key=lambda b: -b[1]):  # car-sized boxes on the ground, far ones first
        u0, v0 = to_pixel(x - 0.9, z)
        u1, _ = to_pixel(x + 0.9, z)
        top = int(v0 - camera.fy * 1.5 / z)
        colour = tuple(int(c) for c in rng.integers(30, 220, 3))
        cv2.rectangle(image, (u0, top), (u1, v0), colour, -1, cv2.LINE_AA)
    return image

"""Constructed scenes with exact depth for the temporal tests: textured planes (a road, walls, a box's face) ray-cast
from any camera pose. World coordinates are REP-103 optical axes of a level camera at the origin: x right, y down
(the road is the plane y = h), z forward."""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from gvdepth_core.geometry.camera import Camera


@dataclass
class Plane:
    normal: tuple[float, float, float]
    offset: float  # the plane is normal · X = offset
    #: texture axes in the plane and, optionally, the rectangle (lo, hi along each axis) it is bounded to
    axes: tuple[tuple[float, float, float], tuple[float, float, float]]
    bounds: tuple[tuple[float, float], tuple[float, float]] | None = None
    seed: int = 0

    def moved(self, dz: float, dx: float = 0.0) -> "Plane":
        """The same plane shifted by ``dz`` along world z (towards the camera: negative) and ``dx`` along x."""
        n = np.asarray(self.normal)
        offset = self.offset + dz * n[2] + dx * n[0]
        bounds = self.bounds
        if bounds is not None:
            shift = [dz * a[2] + dx * a[0] for a in self.axes]
            bounds = tuple((lo + s, hi + s) for (lo, hi), s in zip(bounds, shift))
        return Plane(self.normal, offset, self.axes, bounds, self.seed)


def road(height_m: float = 1.65, seed: int = 1) -> Plane:
    return Plane((0.0, 1.0, 0.0), height_m, ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)), seed=seed)


def wall(z_m: float, seed: int = 2, bounds=None) -> Plane:
    return Plane((0.0, 0.0, 1.0), z_m, ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), bounds, seed)


def _texture(seed: int, cell_m: float = 0.1, size: int = 512) -> tuple[np.ndarray, float]:
    """A smooth random pattern of full contrast, ``cell_m`` metres a texel."""
    grid = cv2.GaussianBlur(np.random.default_rng(seed).random((size, size)).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(grid, None, 0.0, 1.0, cv2.NORM_MINMAX), cell_m


def render(camera: Camera, world_from_camera: np.ndarray, planes: list[Plane]) -> tuple[np.ndarray, np.ndarray]:
    """(grey image H x W float32 in [0, 1], depth H x W float32, NaN where no plane is hit)."""
    h, w = camera.height, camera.width
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(cols - camera.cx) / camera.fx, (rows - camera.cy) / camera.fy, np.ones_like(rows)])
    R, origin = world_from_camera[:3, :3], world_from_camera[:3, 3]
    world_rays = np.einsum("ij,jhw->ihw", R, rays)
    depth = np.full((h, w), np.inf)
    gray = np.zeros((h, w), np.float32)
    for plane in planes:
        n = np.asarray(plane.normal, np.float64)
        facing = np.einsum("i,ihw->hw", n, world_rays)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (plane.offset - n @ origin) / facing
        points = origin[:, None, None] + world_rays * t
        coords = [np.einsum("i,ihw->hw", np.asarray(a), points) for a in plane.axes]
        hit = np.isfinite(t) & (t > 0.1) & (t < depth)
        if plane.bounds is not None:
            for c, (lo, hi) in zip(coords, plane.bounds):
                hit &= (c >= lo) & (c <= hi)
        texture, cell = _texture(plane.seed)
        size = texture.shape[0]
        u = np.mod(coords[0] / cell, size - 1).astype(np.float32)
        v = np.mod(coords[1] / cell, size - 1).astype(np.float32)
        shade = cv2.remap(texture, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        depth = np.where(hit, t, depth)  # t along a ray with z = 1 in the camera is the depth
        gray = np.where(hit, shade, gray)
    depth = np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)
    return gray.astype(np.float32), depth


def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw_deg: float = 0.0, pitch_rad: float = 0.0) -> np.ndarray:
    """world from camera: a camera at (x, y, z) turned by ``yaw_deg`` about the vertical (positive: to the right)
    and pitched by ``pitch_rad`` (negative: looking down, as :class:`Camera`)."""
    yaw = math.radians(yaw_deg)
    turn = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    tilt = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # the optical axis rises for pitch > 0 (y is down)
    out = np.eye(4)
    out[:3, :3] = turn @ tilt
    out[:3, 3] = (x, y, z)
    return out

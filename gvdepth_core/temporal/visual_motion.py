"""The camera's motion from its images alone, in metres, with the scale from the ground plane.

Features are tracked from the previous frame to this one (pyramidal Lucas-Kanade, checked forward and back). The
road's points of the previous frame have a metric position without any motion: the ray through the pixel meets the
plane h below the camera along the normal its pitch θ gives (the h/θ ground depth). Their tracks in this frame
then fix the whole motion, scale included, as a perspective-n-point problem (RANSAC, then Levenberg-Marquardt):
points the prediction puts off the ground, and tracks on moving cars, fall out as outliers."""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import Camera


@dataclass
class VisualMotionConfig:
    features: int = 600
    #: a track must come back within this many pixels when followed back (forward-backward check)
    max_track_error_px: float = 1.0
    #: essential-matrix RANSAC threshold (px)
    ransac_px: float = 1.0
    #: median parallax (px, after undoing the rotation) below which the translation is unobservable: still
    min_parallax_px: float = 0.5
    #: ground points the scale needs
    min_ground_points: int = 12
    #: a point is a ground candidate where the prediction's depth is within this share of the h/θ ground depth
    ground_agreement: float = 0.15


@dataclass
class VisualStep:
    """``current_from_previous`` (4x4, metric; None where it could not be measured) and how it was found."""

    current_from_previous: np.ndarray | None
    status: str  # "ok", "still", "first frame", or why it failed
    tracks: int = 0
    #: ground tracks used, and the share of them the motion explains (how far to trust it)
    ground_points: int = 0
    inlier_share: float = 0.0
    reprojection_px: float = math.nan


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if image.dtype != np.uint8:
        image = np.clip(image * (255.0 if image.dtype.kind == "f" else 1.0 / 256), 0, 255).astype(np.uint8)
    return image


def ground_normal(camera: Camera) -> np.ndarray:
    """The ground's upward unit normal in REP-103 optical coordinates (``n·p + h`` is a point's height)."""
    return np.array([0.0, -math.cos(camera.pitch_rad), math.sin(camera.pitch_rad)])


class VisualMotion:
    """Feed it each frame with :meth:`update`; it returns the motion from the frame before."""

    def __init__(self, config: VisualMotionConfig | None = None):
        self.config = config or VisualMotionConfig()
        self._previous: tuple[np.ndarray, Camera, np.ndarray | None] | None = None

    def reset(self) -> None:
        self._previous = None

    def update(self, image: np.ndarray, camera: Camera, depth: np.ndarray | None = None) -> VisualStep:
        """``image`` (grey or RGB), its camera (h, θ used for the scale) and, optionally, the predicted depth at the
        image's size (it tells ground from obstacles)."""
        gray = to_gray_u8(np.asarray(image))
        previous, self._previous = self._previous, (gray, camera, depth)
        if previous is None or previous[0].shape != gray.shape:
            return VisualStep(None, "first frame")
        return self.measure(previous[0], gray, previous[1], previous[2])

    def measure(self, before: np.ndarray, after: np.ndarray, camera: Camera, depth_before: np.ndarray | None) -> VisualStep:
        cfg = self.config
        # corners below and above the horizon apart: the road's texture is weak beside the cars' and the signs'
        horizon = int(np.clip(camera.horizon_row + 5, 0, before.shape[0] - 1))
        found = []
        for rows in (slice(horizon, None), slice(0, horizon)):
            mask = np.zeros(before.shape, np.uint8)
            mask[rows] = 255
            corners = cv2.goodFeaturesToTrack(before, cfg.features // 2, 0.005, 5, mask=mask, blockSize=5)
            if corners is not None:
                found.append(corners)
        if not found or sum(len(c) for c in found) < 8:
            return VisualStep(None, "too little texture")
        corners = np.concatenate(found).astype(np.float32)
        tracked, status, _ = cv2.calcOpticalFlowPyrLK(before, after, corners, None, winSize=(21, 21), maxLevel=3)
        back, status_back, _ = cv2.calcOpticalFlowPyrLK(after, before, tracked, None, winSize=(21, 21), maxLevel=3)
        good = (status[:, 0] == 1) & (status_back[:, 0] == 1) & \
            (np.linalg.norm((back - corners)[:, 0], axis=1) < cfg.max_track_error_px)
        p0, p1 = corners[good, 0].astype(np.float64), tracked[good, 0].astype(np.float64)
        if len(p0) < 8:
            return VisualStep(None, f"only {len(p0)} tracks", len(p0))
        if np.median(np.linalg.norm(p1 - p0, axis=1)) < cfg.min_parallax_px:
            return VisualStep(np.eye(4), "still", len(p0))
        expected = camera.ground_depth(p0[:, 1])
        ground = np.isfinite(expected) & (p0[:, 1] > camera.horizon_row + 5)
        if depth_before is not None:
            cols = np.clip(np.round(p0[:, 0]).astype(int), 0, depth_before.shape[1] - 1)
            rows = np.clip(np.round(p0[:, 1]).astype(int), 0, depth_before.shape[0] - 1)
            with np.errstate(invalid="ignore"):
                ground &= np.abs(depth_before[rows, cols] / expected - 1) < cfg.ground_agreement
        if ground.sum() < cfg.min_ground_points:
            return VisualStep(None, f"only {int(ground.sum())} ground tracks", len(p0), int(ground.sum()))
        z = expected[ground]
        points = np.stack([(p0[ground, 0] - camera.cx) / camera.fx * z, (p0[ground, 1] - camera.cy) / camera.fy * z, z], 1)
        image_points = p1[ground]
        # SQPnP handles the planar point set; the inliers are counted here (OpenCV 5's RANSAC returns its sample)
        ok, rvec, tvec, _ = cv2.solvePnPRansac(points, image_points, camera.K, None, iterationsCount=200,
                                               reprojectionError=4 * cfg.ransac_px, confidence=0.999,
                                               flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            return VisualStep(None, "the ground tracks disagree", len(p0), int(ground.sum()))

        def errors(rvec, tvec):
            projected, _ = cv2.projectPoints(points, rvec, tvec, camera.K, None)
            return np.linalg.norm(projected[:, 0] - image_points, axis=1)

        for threshold in (4 * cfg.ransac_px, 2 * cfg.ransac_px, cfg.ransac_px):  # refine, then tighten
            inliers = errors(rvec, tvec) < threshold
            if inliers.sum() < cfg.min_ground_points:
                return VisualStep(None, f"only {int(inliers.sum())} ground tracks agree", len(p0), int(ground.sum()))
            rvec, tvec = cv2.solvePnPRefineLM(points[inliers], image_points[inliers], camera.K, None, rvec, tvec)
        inliers = errors(rvec, tvec) < cfg.ransac_px
        error = float(np.sqrt(np.mean(np.square(errors(rvec, tvec)[inliers]))))
        out = np.eye(4)
        out[:3, :3] = cv2.Rodrigues(rvec)[0]
        out[:3, 3] = tvec[:, 0]
        return VisualStep(out, "ok", len(p0), int(ground.sum()), float(inliers.sum()) / int(ground.sum()), error)

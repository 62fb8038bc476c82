"""Real lenses: a distorted camera's image rectified to the pinhole camera of its projection matrix, as image_proc does.

sensor_msgs/CameraInfo describes a raw camera by K (its intrinsics), D under ``distortion_model`` and R (the
rectifying rotation), and the rectified camera by P. GVDepth's geometry (the ground row, the vertical cue, points
and the scan) is pinhole geometry, so a distorted image is remapped to P's camera first, and everything after it is
in that camera. OpenCV builds the maps; they are built once per lens and image size (:class:`RectifierCache`).
Torch-free, like the rest of the inference path.
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import Camera, CameraError

#: ROS distortion models this module rectifies (sensor_msgs/distortion_models.hpp) and their coefficient counts
#: (plumb_bob: k1 k2 p1 p2 k3; rational_polynomial: + k4 k5 k6; equidistant, OpenCV's fisheye: k1 k2 k3 k4)
DISTORTION_MODELS = {"plumb_bob": (4, 5, 8), "rational_polynomial": (4, 5, 8, 12, 14), "equidistant": (4,)}


class LensError(ValueError):
    """A lens that cannot be rectified: an unknown distortion model, coefficients of the wrong count, a bad R or P."""


@dataclass(frozen=True)
class Lens:
    """A raw camera's lens as a CameraInfo gives it, at the CameraInfo's size."""

    model: str
    d: tuple[float, ...]
    K: tuple[float, ...]  # 3x3 row-major
    R: tuple[float, ...]  # 3x3 row-major, rectified <- raw
    P: tuple[float, ...]  # 3x3 row-major: the rectified camera's intrinsics (P's first three columns)
    width: int
    height: int

    @classmethod
    def from_arrays(cls, model: str, d, K, R, P, width: int, height: int) -> "Lens":
        """From CameraInfo's arrays (d, k: 9, r: 9, p: 12 or 3x3). A zero or missing R is the identity (drivers of
        monocular cameras often leave it out); a P without a focal length (all zeros) is K, as for an uncalibrated
        rectification."""
        k = np.asarray(K, np.float64).reshape(-1)
        if k.size != 9 or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
            raise LensError(f"K must have 9 finite values with positive focal lengths, got {k.tolist()}")
        r = np.asarray(R if R is not None and len(R) else np.eye(3), np.float64).reshape(-1)
        if r.size != 9 or not np.isfinite(r).all():
            raise LensError(f"R must have 9 finite values, got {r.size}")
        if not r.any():
            r = np.eye(3).reshape(-1)
        if np.abs(r.reshape(3, 3) @ r.reshape(3, 3).T - np.eye(3)).max() > 1e-3:
            raise LensError("R is not a rotation")
        p = np.asarray(P if P is not None and len(P) else np.zeros(12), np.float64).reshape(-1)
        if p.size not in (9, 12) or not np.isfinite(p).all():
            raise LensError(f"P must have 12 finite values, got {p.size}")
        p = p.reshape(3, -1)[:, :3].reshape(-1)
        if p[0] <= 0 or p[4] <= 0:
            p = k.copy()
        coefficients = tuple(float(x) for x in np.asarray(d if d is not None else (), np.float64).reshape(-1))
        return cls(str(model), coefficients, tuple(k), tuple(r), tuple(p), int(width), int(height))

    @property
    def distorted(self) -> bool:
        """Whether the image needs remapping: non-zero distortion, or a rectifying rotation other than identity."""
        return any(x != 0.0 for x in self.d) or not np.allclose(np.reshape(self.R, (3, 3)), np.eye(3), atol=1e-9)

    def check(self) -> None:
        """LensError unless this lens can be rectified."""
        if self.model not in DISTORTION_MODELS:
            raise LensError(f"distortion model {self.model!r} is not supported (supported: "
                            f"{', '.join(DISTORTION_MODELS)}); rectify the images upstream (image_proc) or give a "
                            "CameraInfo with zero distortion")
        if len(self.d) not in DISTORTION_MODELS[self.model]:
            raise LensError(f"{self.model} takes {' or '.join(map(str, DISTORTION_MODELS[self.model]))} coefficients, "
                            f"got {len(self.d)}")
        if not all(np.isfinite(self.d)):
            raise LensError("distortion coefficients contain NaN or inf")

    def rectified_camera(self, width: int | None = None, height: int | None = None) -> Camera:
        """The pinhole camera of the rectified image (P's intrinsics), at ``width`` x ``height`` (default: the lens's)."""
        p = np.reshape(self.P, (3, 3))
        camera = Camera(float(p[0, 0]), float(p[1, 1]), float(p[0, 2]), float(p[1, 2]), self.width, self.height)
        return camera if width is None else camera.resize(width, height)


def _scaled(matrix: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics of the image resized by (sx, sy), with the pixel-edge convention of :meth:`Camera.resize`."""
    out = matrix.copy()
    out[0, 0], out[1, 1] = matrix[0, 0] * sx, matrix[1, 1] * sy
    out[0, 1] = matrix[0, 1] * sx
    out[0, 2], out[1, 2] = (matrix[0, 2] + 0.5) * sx - 0.5, (matrix[1, 2] + 0.5) * sy - 0.5
    return out


class Rectifier:
    """Remaps images of one lens at one image size to its rectified pinhole camera (the maps are built here, once)."""

    def __init__(self, lens: Lens, width: int | None = None, height: int | None = None):
        lens.check()
        self.lens = lens
        self.width, self.height = int(width or lens.width), int(height or lens.height)
        sx, sy = self.width / lens.width, self.height / lens.height
        K = _scaled(np.reshape(lens.K, (3, 3)), sx, sy)
        P = _scaled(np.reshape(lens.P, (3, 3)), sx, sy)
        R = np.reshape(lens.R, (3, 3))
        d = np.asarray(lens.d, np.float64)
        size = (self.width, self.height)
        if lens.model == "equidistant":
            map_x, map_y = cv2.fisheye.initUndistortRectifyMap(K, d, R, P, size, cv2.CV_32FC1)
        else:
            map_x, map_y = cv2.initUndistortRectifyMap(K, d, R, P, size, cv2.CV_32FC1)
        # fixed-point maps: remap runs ~2x faster, to 1/32 px
        self._maps = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
        #: pixels of the rectified image that see the raw image (the rest are black after remapping)
        self.valid = (map_x >= -0.5) & (map_x <= self.width - 0.5) & (map_y >= -0.5) & (map_y <= self.height - 0.5)
        #: rectified <- raw camera frame (R): a point in the raw optical frame is ``rotation @ p`` in the rectified one
        self.rotation = R.copy()

    def camera(self, height_m: float, pitch_rad: float) -> Camera:
        """The rectified pinhole camera at this image size, with the camera's height and pitch."""
        try:
            return self.lens.rectified_camera(self.width, self.height).with_pose(height_m, pitch_rad)
        except CameraError as err:
            raise LensError(str(err)) from err

    def rectify(self, image: np.ndarray) -> np.ndarray:
        """The raw image (H x W [x C], any dtype cv2 remaps) as the rectified camera sees it (bilinear)."""
        if image.shape[:2] != (self.height, self.width):
            raise LensError(f"image is {image.shape[1]}x{image.shape[0]}, the rectifier {self.width}x{self.height}")
        return cv2.remap(image, *self._maps, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


class RectifierCache:
    """Rectifiers by lens and image size, the newest ``size`` kept: a camera's maps are built on its first frame.
    Thread-safe (the node's workers share one)."""

    def __init__(self, size: int = 4):
        self.size = size
        self._items: OrderedDict[tuple, Rectifier] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, lens: Lens, width: int, height: int) -> Rectifier:
        with self._lock:
            return self._get(lens, width, height)

    def _get(self, lens: Lens, width: int, height: int) -> Rectifier:
        key = (lens, width, height)
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        rectifier = Rectifier(lens, width, height)
        self._items[key] = rectifier
        while len(self._items) > self.size:
            self._items.popitem(last=False)
        return rectifier


def distort_image(pinhole: np.ndarray, lens: Lens) -> np.ndarray:
    """What the raw (distorted) camera of ``lens`` sees of a scene whose rectified image is ``pinhole`` (the inverse of
    :meth:`Rectifier.rectify`, for tests and benchmarks): each raw pixel undistorted to the rectified camera and
    sampled there."""
    lens.check()
    h, w = pinhole.shape[:2]
    K, R, P = (np.reshape(m, (3, 3)) for m in (lens.K, lens.R, lens.P))
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    raw = np.stack([u.ravel(), v.ravel()], 1)[:, None, :]
    d = np.asarray(lens.d, np.float64)
    if lens.model == "equidistant":
        rectified = cv2.fisheye.undistortPoints(raw, K, d, R=R, P=P)
    else:
        rectified = cv2.undistortPoints(raw, K, d, R=R, P=P,
                                        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10))
    maps = rectified.reshape(h, w, 2).astype(np.float32)
    return cv2.remap(pinhole, maps[..., 0], maps[..., 1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

"""The pinhole camera with its pose over the ground plane: plain numbers, no torch, so that the inference path can
describe a frame without importing the training stack. The formulas over cameras live in
:mod:`gvdepth_core.geometry.formulas`, which re-exports these names."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .. import DEFAULT_CAMERA_HEIGHT_M

if TYPE_CHECKING:
    import torch

#: Order of the camera parameters in a camera tensor.
CAMERA_FIELDS = ("fx", "fy", "cx", "cy", "height_m", "pitch_rad")


class CameraError(ValueError):
    """A camera whose parameters cannot describe a real pinhole camera."""


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics, image size and the camera's pose over the ground plane."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    height_m: float = DEFAULT_CAMERA_HEIGHT_M
    pitch_rad: float = 0.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "height_m", "pitch_rad"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise CameraError(f"camera {name} is not finite ({value})")
        if self.fx <= 0 or self.fy <= 0:
            raise CameraError(f"focal length must be positive, got fx={self.fx}, fy={self.fy}")
        if self.width < 1 or self.height < 1:
            raise CameraError(f"image size must be at least 1x1, got {self.width}x{self.height}")
        if self.height_m <= 0:
            raise CameraError(f"camera height above ground must be positive, got {self.height_m} m")
        if abs(self.pitch_rad) >= math.pi / 4:
            raise CameraError(f"camera pitch {self.pitch_rad} rad is beyond ±45°: not a ground-vehicle camera")

    # ---- constructors -------------------------------------------------------------------------
    @classmethod
    def from_K(cls, K: Sequence[float] | np.ndarray, width: int, height: int,
               height_m: float = DEFAULT_CAMERA_HEIGHT_M, pitch_rad: float = 0.0) -> "Camera":
        """From a 3x3 K (row-major, 9 values as in sensor_msgs/CameraInfo.k, or a 3x3 array)."""
        k = np.asarray(K, dtype=np.float64).reshape(-1)
        if k.size not in (9, 12):
            raise CameraError(f"K must have 9 values (or a 3x4 P with 12), got {k.size}")
        k = k.reshape(3, -1)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                   int(width), int(height), float(height_m), float(pitch_rad))

    @classmethod
    def from_kitti_P(cls, P: Sequence[float] | np.ndarray, width: int, height: int,
                     height_m: float = DEFAULT_CAMERA_HEIGHT_M, pitch_rad: float = 0.0) -> "Camera":
        """From a KITTI 3x4 rectified projection matrix (P2). Its translation column is ignored:
        it is the baseline to camera 0, not part of the intrinsics."""
        p = np.asarray(P, dtype=np.float64).reshape(3, 4)
        return cls.from_K(p[:, :3], width, height, height_m, pitch_rad)

    # ---- derived cameras ------------------------------------------------------------------------
    def crop(self, left: int, top: int, width: int, height: int) -> "Camera":
        """Camera of the sub-image ``[top:top+height, left:left+width]``."""
        if width < 1 or height < 1:
            raise CameraError(f"crop size must be positive, got {width}x{height}")
        return replace(self, cx=self.cx - left, cy=self.cy - top, width=int(width), height=int(height))

    def resize(self, width: int, height: int) -> "Camera":
        """Camera of the image resized to ``width x height`` (as cv2.resize / align_corners=False:
        pixel edges map to pixel edges, so ``c' + 0.5 = (c + 0.5) * scale``)."""
        if width < 1 or height < 1:
            raise CameraError(f"resize target must be positive, got {width}x{height}")
        sx, sy = width / self.width, height / self.height
        return replace(self, fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5,
                       width=int(width), height=int(height))

    def subsample(self, step: int) -> "Camera":
        """Camera of ``image[::step, ::step]``: pixel u' = u / step, so f and c divide by step."""
        if step < 1:
            raise CameraError(f"subsample step must be >= 1, got {step}")
        return replace(self, fx=self.fx / step, fy=self.fy / step, cx=self.cx / step, cy=self.cy / step,
                       width=-(-self.width // step), height=-(-self.height // step))

    def mirrored(self) -> "Camera":
        """Camera of the image flipped left-right (``image[:, ::-1]``): pixel u' = W - 1 - u, so c_x' = W - 1 - c_x."""
        return replace(self, cx=self.width - 1 - self.cx)

    def with_pose(self, height_m: float | None = None, pitch_rad: float | None = None) -> "Camera":
        return replace(self,
                       height_m=self.height_m if height_m is None else float(height_m),
                       pitch_rad=self.pitch_rad if pitch_rad is None else float(pitch_rad))

    # ---- conversions ----------------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def tensor(self, dtype: "torch.dtype | None" = None, device: "torch.device | str | None" = None) -> "torch.Tensor":
        """Camera tensor [6] in :data:`CAMERA_FIELDS` order."""
        import torch

        return torch.tensor([self.fx, self.fy, self.cx, self.cy, self.height_m, self.pitch_rad],
                            dtype=dtype if dtype is not None else torch.float32, device=device)

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """An H x W depth image of this camera -> its optical-frame points [3, H, W] (x, y, z), in numpy: what the
        node's point cloud needs per frame without torch (geometry.backproject is the same formula on batches)."""
        depth = np.asarray(depth)
        if depth.shape != (self.height, self.width):
            raise CameraError(f"depth is {depth.shape[1]}x{depth.shape[0]} but the camera is {self.width}x{self.height}")
        dtype = depth.dtype if depth.dtype in (np.float32, np.float64) else np.dtype(np.float64)
        u = (np.arange(self.width, dtype=dtype) - dtype.type(self.cx)) / dtype.type(self.fx)
        v = (np.arange(self.height, dtype=dtype) - dtype.type(self.cy)) / dtype.type(self.fy)
        return np.stack([u[None, :] * depth, v[:, None] * depth, depth.astype(dtype, copy=False)])

    @property
    def horizon_row(self) -> float:
        return self.cy + self.fy * math.tan(self.pitch_rad)

    def ground_depth(self, rows: np.ndarray) -> np.ndarray:
        """The analytic ground depth at image ``rows``, ``f_y h / ((v - c_y) cos θ - f_y sin θ)``, NaN at and above
        the horizon: :func:`geometry.ground_depth` in numpy, for the inference path."""
        below = (np.asarray(rows, np.float64) - self.cy) * math.cos(self.pitch_rad) - self.fy * math.sin(self.pitch_rad)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(below > 0, self.fy * self.height_m / below, np.nan)

    def angle_below_horizon(self, rows: np.ndarray) -> np.ndarray:
        """Angle (rad) of the ray through image ``rows`` below the horizon: :func:`geometry.angle_below_horizon` in
        numpy."""
        y = (np.asarray(rows, np.float64) - self.cy) / self.fy
        c, s = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        return np.arctan2(y * c - s, np.maximum(c + y * s, 1e-6))

"""The dataset base class: every reader yields the same Sample."""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..geometry import Camera, sparse_depth, transform_points


@dataclass
class Sample:
    """One frame: RGB image, its camera (with h and θ), and metric depth (NaN where there is none).

    ``lidar`` (N x >=3, in ``lidar_frame``) and ``lidar_to_camera`` (4x4) are set for LiDAR datasets, so that
    calibration and bag conversion can use the raw scan.
    """

    name: str
    image: np.ndarray
    camera: Camera
    depth: np.ndarray
    stamp_ns: int = 0
    lidar: np.ndarray | None = None
    lidar_to_camera: np.ndarray | None = None
    frames: dict[str, str] = field(default_factory=lambda: {"camera": "camera_optical", "lidar": "lidar"})

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth) & (self.depth > 0)

    def lidar_in_camera(self) -> np.ndarray:
        if self.lidar is None or self.lidar_to_camera is None:
            raise ValueError(f"{self.name} has no LiDAR scan")
        return transform_points(self.lidar_to_camera, self.lidar)


class DepthDataset(Sequence[Sample]):
    """A sequence of samples. Subclasses set ``names`` and implement ``load(name)``."""

    #: value of ``--data FORMAT:PATH`` that selects this reader
    format_name = ""
    names: list[str]

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, index):  # type: ignore[override]
        if isinstance(index, slice):
            return [self.load(n) for n in self.names[index]]
        return self.load(self.names[index])

    def __iter__(self) -> Iterator[Sample]:
        for name in self.names:
            yield self.load(name)

    def load(self, name: str) -> Sample:
        raise NotImplementedError


def lidar_sample(name: str, image: np.ndarray, camera: Camera, lidar: np.ndarray, lidar_to_camera: np.ndarray,
                 stamp_ns: int = 0, frames: dict[str, str] | None = None) -> Sample:
    """A Sample whose depth is the LiDAR scan projected into the image (nearest return per pixel)."""
    depth = sparse_depth(transform_points(lidar_to_camera, lidar), camera)
    sample = Sample(name, image, camera, depth, stamp_ns, lidar, lidar_to_camera)
    if frames:
        sample.frames = frames
    return sample

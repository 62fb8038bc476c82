"""The dataset base class: every reader yields the same Sample."""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..geometry.formulas import Camera, sparse_depth, transform_points


@dataclass(frozen=True)
class ObjectBox:
    """A labelled object: its class, 2D box in pixels (left, top, right, bottom) and the depth (m) of its 3D box's
    bottom centre (KITTI ``label_2``)."""

    kind: str
    box: tuple[float, float, float, float]
    depth_m: float
    truncated: float = 0.0
    occluded: int = 0


@dataclass
class Sample:
    """One frame: RGB image, its camera (with h and θ), and metric depth (NaN where there is none).

    ``lidar`` (N x >=3, in ``lidar_frame``) and ``lidar_to_camera`` (4x4) are set for LiDAR datasets, so that
    calibration and bag conversion can use the raw scan. ``sky`` (bool H x W) is set where a dataset knows
    which pixels see no surface at all (the synthetic world); a LiDAR's missing returns are not sky.
    ``boxes`` lists labelled objects where the dataset has labels.
    """

    name: str
    image: np.ndarray
    camera: Camera
    depth: np.ndarray
    stamp_ns: int = 0
    lidar: np.ndarray | None = None
    lidar_to_camera: np.ndarray | None = None
    frames: dict[str, str] = field(default_factory=lambda: {"camera": "camera_optical", "lidar": "lidar"})
    sky: np.ndarray | None = None
    boxes: list[ObjectBox] | None = None
    #: neighbouring frames of a video with the known motion to them (:class:`VideoFrames`), for view synthesis
    sources: list["SourceFrame"] | None = None
    #: the right camera of a rectified stereo pair, as a view at the baseline (``offset`` 0; KITTI raw ``right``)
    right: "SourceFrame | None" = None
    #: pixels whose depth is a pseudo-label (stereo matching), not a measurement: what depends on where the LiDAR
    #: returned (the no-return sky) reads the depth without them
    pseudo_labels: np.ndarray | None = None
    #: depth of every surface the frame sees that a sensor measured or stereo matched (the LiDAR where it
    #: returned, confident SGM elsewhere, the gaps between scan lines closed; NaN where none of them): what
    #: re-rendering the frame from another mounting
    #: (:func:`~gvdepth_core.training.augment.raised_view`) needs, not a label
    surface_depth: np.ndarray | None = None
    #: pixels of the image no camera recorded (a warp's empty border, a re-rendered view's filled-in holes): they
    #: are no photometric target
    synthesised: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth) & (self.depth > 0)

    @property
    def measured_depth(self) -> np.ndarray:
        """The depth without its pseudo-labels (NaN there): what the sensor itself returned."""
        if self.pseudo_labels is None:
            return self.depth
        return np.where(self.pseudo_labels, np.nan, self.depth).astype(np.float32)

    def lidar_in_camera(self) -> np.ndarray:
        if self.lidar is None or self.lidar_to_camera is None:
            raise ValueError(f"{self.name} has no LiDAR scan")
        return transform_points(self.lidar_to_camera, self.lidar)


@dataclass
class SourceFrame:
    """A neighbouring frame of a video: its RGB image and camera, how many frames away it is, and
    ``source_from_target`` (4x4: target-camera points to this frame's camera, metres)."""

    image: np.ndarray
    camera: Camera
    source_from_target: np.ndarray
    offset: int
    name: str = ""


class DepthDataset(Sequence[Sample]):
    """A sequence of samples. Subclasses set ``names`` and implement ``load(name)``."""

    #: value of ``--data FORMAT:PATH`` that selects this reader
    format_name = ""
    #: whether samples may carry labelled object boxes; False lets the copy-paste bank skip a reader that never
    #: labels (the synthetic world) without loading its frames
    labelled = True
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

    def ego_motion(self):
        """The camera's :class:`~gvdepth_core.geometry.poses.PoseTrack` over this dataset's stamps, or None where the
        dataset records no ego-motion."""
        return None

    @classmethod
    def recognise(cls, folder: Path) -> Path | None:
        """The path to open this reader with when ``folder`` has its layout, else None: what lets the tools take a
        folder without ``FORMAT:``. Readers whose layout says too little to tell (plain folders) keep None."""
        return None


class FrameRange(DepthDataset):
    """Frames ``first..last`` (inclusive indices in the dataset's time order; ``last`` None: to the end) of another
    dataset, so that a sequence splits by time: train on frames 0-59, validate on 60-76, never a random mix of
    neighbours."""

    def __init__(self, dataset: DepthDataset, first: int, last: int | None = None):
        last = len(dataset) - 1 if last is None else last
        if not 0 <= first <= last:
            raise ValueError(f"frame range [{first}, {last}] must have 0 <= first <= last")
        if last >= len(dataset):
            raise ValueError(f"frame range [{first}, {last}] is beyond the dataset's {len(dataset)} frames")
        self.dataset = dataset
        self.format_name, self.labelled = dataset.format_name, dataset.labelled
        self.names = list(dataset.names[first:last + 1])
        self.sequential = getattr(dataset, "sequential", False)

    def load(self, name: str) -> Sample:
        return self.dataset.load(name)

    def ego_motion(self):
        return self.dataset.ego_motion()

    def __iter__(self) -> Iterator[Sample]:
        if not self.sequential:
            yield from super().__iter__()
            return
        wanted = set(self.names)  # a stream (a bag) is read in order, keeping the range's frames
        for sample in self.dataset:
            if sample.name in wanted:
                yield sample


class VideoFrames(DepthDataset):
    """A dataset with ego-motion whose samples carry their neighbours at ``offsets`` (frames away, e.g. (-1, 1)) as
    :class:`SourceFrame` s, for view synthesis. Neighbours come from the wrapped dataset only, so a
    :class:`FrameRange` of training frames never reaches a validation frame; a frame at the range's end has fewer
    sources."""

    def __init__(self, dataset: DepthDataset, offsets: Sequence[int] = (-1, 1)):
        offsets = tuple(int(o) for o in offsets)
        if not offsets or 0 in offsets:
            raise ValueError(f"video offsets must be non-zero frame counts, got {list(offsets)}")
        self.track = dataset.ego_motion()
        if self.track is None:
            raise ValueError(f"{type(dataset).__name__} records no ego-motion: view synthesis needs one "
                             "(KITTI raw oxts/, a bag's /tf or odometry)")
        self.dataset, self.offsets = dataset, offsets
        self.format_name, self.labelled = dataset.format_name, dataset.labelled
        self.names = list(dataset.names)
        self.sequential = getattr(dataset, "sequential", False)
        self._position = {name: i for i, name in enumerate(self.names)}

    def ego_motion(self):
        return self.track

    def _with_sources(self, sample: Sample, neighbour) -> Sample:
        i, sources = self._position[sample.name], []
        for offset in self.offsets:
            other = neighbour(i + offset) if 0 <= i + offset < len(self.names) else None
            if other is not None:
                motion = self.track.motion(sample.stamp_ns, other.stamp_ns)
                sources.append(SourceFrame(other.image, other.camera, motion, offset, other.name))
        sample.sources = sources or None
        return sample

    def load(self, name: str) -> Sample:
        return self._with_sources(self.dataset.load(name), lambda j: self.dataset.load(self.names[j]))

    def __iter__(self) -> Iterator[Sample]:
        if not self.sequential:
            yield from super().__iter__()
            return
        # a stream (a bag) is read once: each frame waits in a window until its last neighbour has been read
        behind, ahead = max(0, -min(self.offsets)), max(0, max(self.offsets))
        window: dict[int, Sample] = {}
        pending: list[int] = []
        for sample in self.dataset:
            position = self._position[sample.name]
            window[position] = sample
            pending.append(position)
            while pending and pending[0] + ahead <= position:
                yield self._with_sources(window[pending[0]], window.get)
                pending.pop(0)
            for old in [p for p in window if p < position - behind - ahead]:
                del window[old]
        for position in pending:
            yield self._with_sources(window[position], window.get)


def with_neighbours(dataset: DepthDataset, offsets: Sequence[int] = (-1, 1)) -> DepthDataset:
    """``dataset`` as :class:`VideoFrames` where it records ego-motion (scored on video then), else as it is."""
    if isinstance(dataset, VideoFrames):
        return dataset
    try:
        return VideoFrames(dataset, offsets) if dataset.ego_motion() is not None else dataset
    except ValueError:  # an unreadable ego-motion record: scored without video, as a dataset without one
        return dataset


def parse_frame_range(text: str) -> tuple[int, int | None]:
    """``"FIRST:LAST"`` (or ``"FIRST:"``, to the end) -> (first, last) as :class:`FrameRange` takes them."""
    first, sep, last = text.partition(":")
    try:
        return int(first), (int(last) if sep and last else None)
    except ValueError:
        raise ValueError(f"frame range {text!r} must be FIRST:LAST or FIRST: (whole numbers)") from None


def lidar_sample(name: str, image: np.ndarray, camera: Camera, lidar: np.ndarray, lidar_to_camera: np.ndarray,
                 stamp_ns: int = 0, frames: dict[str, str] | None = None) -> Sample:
    """A Sample whose depth is the LiDAR scan projected into the image (nearest return per pixel)."""
    depth = sparse_depth(transform_points(lidar_to_camera, lidar), camera)
    sample = Sample(name, image, camera, depth, stamp_ns, lidar, lidar_to_camera)
    if frames:
        sample.frames = frames
    return sample

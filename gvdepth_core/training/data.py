"""The data mix of a training run: datasets built from config entries, samples cached and drawn by weight, and
micro-batches of random crop/resize views (with copy-paste, sky replacement, flips and colour changes)."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..data import open_format
from ..data.base import DepthDataset, FrameRange, Sample, VideoFrames
from ..inference.quantize import DEFAULT_CALIBRATION_FRAMES
from ..evaluation.scoring import HIDDEN_WINDOW_PX, hidden_returns
from .sky import blue_pixels, no_return_sky, replace_sky, scan_top_row
from .augment import (PhotometricConfig, consistency_grid, mirrored, photometric, raised_view, random_view, rotated_view, source_at_view_scale, view_of)
from .config import TrainConfig
from .copy_paste import CopyPasteConfig, ObjectCrop, cut_objects, paste_random


def build_dataset(spec: dict[str, Any]) -> DepthDataset:
    """A dataset from a config entry: ``{format: synthetic, preset: kitti, count: 200, width: 320, seed: 0}``,
    ``{format: kitti-object, path: ...}``, ``{format: ddad, path: ...}`` or ``{format: bag, paths: ...}``; ``frames:
    [first, last]`` keeps a time range, ``video: [-1, 1]`` gives each frame its neighbours at those offsets (within
    the range) for view synthesis, ``drop_hidden_returns: true`` leaves out the LiDAR returns the camera cannot
    see (:class:`HiddenReturnsDropped`)."""
    spec = dict(spec)
    spec.pop("weight", None)  # the sampler's, not the reader's
    stereo = spec.pop("stereo", None)
    if stereo is not None:  # the right camera as a view and/or SGM labels: the reader must give Sample.right
        unknown = set(stereo) - {"views", "labels", "surfaces"}
        if unknown:
            raise ValueError(f"'stereo' takes views, labels and surfaces, got {sorted(unknown)}")
        return StereoSignals(build_dataset({**spec, "right": True}), views=bool(stereo.get("views")),
                             labels=bool(stereo.get("labels")), surfaces=bool(stereo.get("surfaces")))
    offsets = spec.pop("video", None)
    if offsets is not None:  # neighbours within the frame range only
        return VideoFrames(build_dataset(spec), offsets)
    frames = spec.pop("frames", None)
    if frames is not None:
        if len(frames) != 2:
            raise ValueError(f"'frames' must be [first, last] (last null: to the end), got {frames}")
        return FrameRange(build_dataset(spec), int(frames[0]), None if frames[1] is None else int(frames[1]))
    screen = spec.pop("drop_hidden_returns", False)
    if screen:  # on the reader's own samples, before any label is built on them
        if screen is True:
            screen = {}
        if not isinstance(screen, dict) or set(screen) - {"window_px", "rows_above_px"}:
            raise ValueError(f"'drop_hidden_returns' takes true or {{window_px: N, rows_above_px: M}}, got {screen!r}")
        return HiddenReturnsDropped(open_format(spec.pop("format"), **spec), **screen)
    return open_format(spec.pop("format"), **spec)


class MappedSamples(DepthDataset):
    """Another dataset's samples, each changed by :meth:`apply` (the same names, format and ego-motion): what a data
    entry's per-sample signals build on."""

    def __init__(self, dataset: DepthDataset):
        self.dataset = dataset
        self.format_name, self.labelled = dataset.format_name, dataset.labelled
        self.names = list(dataset.names)
        self.sequential = getattr(dataset, "sequential", False)

    def apply(self, sample: Sample) -> Sample:
        raise NotImplementedError

    def ego_motion(self):
        return self.dataset.ego_motion()

    def load(self, name: str) -> Sample:
        return self.apply(self.dataset.load(name))

    def __iter__(self):
        for sample in self.dataset:
            yield self.apply(sample)


class StereoSignals(MappedSamples):
    """A dataset with a rectified right camera (``Sample.right``) as training signals: ``views`` adds the right image
    to the sample's view-synthesis sources (left-right view synthesis at the known baseline, with the photometric
    terms the video already has); ``labels`` fills the pixels the LiDAR leaves empty with SGM depth that passes the
    left-right check at confidence 0.5 or more (:func:`~gvdepth_core.training.stereo.stereo_depth`): above the LiDAR's top
    row, far ground, moving objects, but not sky-blue pixels nor the LiDAR's no-return sky (SGM matches haze at
    3-40 m and taught it as near: docs/results/history/stereo_probes.md). The LiDAR keeps its own pixels. ``surfaces`` keeps
    the same LiDAR-with-SGM depth as ``Sample.surface_depth`` without making it a label: what re-rendering the frame
    at another height needs (``height_change_m``). The data entry ``stereo: {views: true, labels: true}`` builds it."""

    #: SGM pixels kept as labels at this confidence or more
    MIN_CONFIDENCE = 0.5

    def __init__(self, dataset: DepthDataset, views: bool = True, labels: bool = False, surfaces: bool = False):
        if not (views or labels or surfaces):
            raise ValueError("stereo: give views, labels or surfaces")
        super().__init__(dataset)
        self.views, self.labels, self.surfaces = views, labels, surfaces

    def apply(self, sample: Sample) -> Sample:
        from dataclasses import replace

        from .stereo import filled_between, sample_stereo_depth

        right = sample.right
        if right is None:
            raise ValueError(f"{sample.name}: no right camera (stereo needs a reader that gives one: kitti-raw)")
        depth, sources = sample.depth, sample.sources
        if self.labels or self.surfaces:
            stereo = sample_stereo_depth(sample)
            # SGM matches haze and clouds at 3-40 m: no label on what looks like sky (blue) or is the LiDAR's
            # no-return sky, which then stays a sky label (the no-return test reads the measured depth only)
            fill = ~np.isfinite(depth) & (stereo.confidence >= self.MIN_CONFIDENCE) & ~blue_pixels(sample.image)
            if sample.lidar is not None:
                fill &= ~no_return_sky(sample.image, depth, sample.camera)
            surface = np.where(fill, stereo.depth, depth).astype(np.float32)
            if self.surfaces:  # and the road between the scan lines, where SGM finds little texture
                sample = replace(sample, surface_depth=filled_between(surface, sample.camera))
            if self.labels:
                depth = surface
                pseudo = fill if sample.pseudo_labels is None else fill | sample.pseudo_labels
                sample = replace(sample, pseudo_labels=pseudo)
        if self.views:
            sources = list(sources or []) + [right]
        return replace(sample, depth=depth, sources=sources, right=None)


class HiddenReturnsDropped(MappedSamples):
    """A LiDAR dataset without the returns the camera cannot see (:func:`~gvdepth_core.evaluation.scoring.hidden_returns`):
    the LiDAR sits above and behind the camera and sees the road over a car's roof where the camera sees the roof,
    so a raw projection labels the top edge of every car with the road's depth behind it (KITTI's annotated depth
    removes these points; the city's near-obstacle error is on exactly those top edges,
    docs/results/history/final_model_probes.md). The labels lose 3-8% of their ground pixels, all beside a nearer object.
    The data entry's ``drop_hidden_returns: true`` builds it; ``{window_px: N, rows_above_px: M}`` widens the window
    that looks for the nearer return (4 px either side, and as many rows above; beside a car the LiDAR, 27 cm behind
    the camera, also sees road the camera does not, and a sparse scan can put road seen over a roof more than 4 rows
    below the car's nearest return)."""

    def __init__(self, dataset: DepthDataset, window_px: int = HIDDEN_WINDOW_PX, rows_above_px: int | None = None):
        super().__init__(dataset)

        def whole(value, least: int) -> bool:
            return isinstance(value, int) and not isinstance(value, bool) and value >= least

        if not whole(window_px, 1) or not (rows_above_px is None or whole(rows_above_px, 0)):
            raise ValueError("drop_hidden_returns: window_px (>= 1) and rows_above_px (>= 0) must be whole numbers of "
                             f"pixels, got {window_px!r} and {rows_above_px!r}")
        self.window_px, self.rows_above_px = window_px, rows_above_px

    def apply(self, sample: Sample) -> Sample:
        from dataclasses import replace

        if sample.lidar is None:  # a dense (rendered or stereo) depth has no hidden returns, and its edges would read as some
            raise ValueError(f"{sample.name}: drop_hidden_returns needs LiDAR depth, and this "
                             f"{self.format_name} sample has none")
        hidden = hidden_returns(sample.depth, window_px=self.window_px, rows_above_px=self.rows_above_px)
        return replace(sample, depth=np.where(hidden, np.nan, sample.depth).astype(sample.depth.dtype))


def spec_name(spec: dict[str, Any]) -> str:
    """A short name of a data entry: its folder (or preset) and frame range."""
    where = spec.get("drive") or spec.get("root") or spec.get("path") or spec.get("preset") or spec["format"]
    frames = spec.get("frames")
    return Path(str(where)).name + (f"[{frames[0]}:{frames[1]}]" if frames else "")


class CachedSamples:
    """Samples of several datasets, loaded (rendered) once and kept: synthetic frames take ~0.1-1 s each.

    ``weights`` (one per dataset) set how often :meth:`draw` picks each dataset; None draws uniformly over all
    samples."""

    def __init__(self, datasets: list[DepthDataset], weights: list[float] | None = None,
                 prepare: Callable[[Sample], Sample] | None = None):
        self.prepare = prepare or (lambda sample: sample)
        self.index = [(d, i) for d in datasets for i in range(len(d))]
        if weights is not None and len(weights) != len(datasets):
            raise ValueError(f"{len(weights)} weights for {len(datasets)} datasets")
        sizes = np.array([len(d) for d in datasets], dtype=np.int64)
        self._starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self._sizes = sizes
        w = np.asarray(weights if weights is not None else sizes, dtype=np.float64) * (sizes > 0)
        self._p = w / w.sum()
        self._cache: dict[int, Sample] = {}
        start = 0
        for dataset in datasets:  # a stream (a bag) is read once, in order, rather than up to each random index
            if getattr(dataset, "sequential", False):
                self._cache.update((start + i, self.prepare(sample)) for i, sample in enumerate(dataset))
            start += len(dataset)

    def __len__(self) -> int:
        return len(self.index)

    def draw(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` sample indices: a dataset by weight, then a frame of it uniformly."""
        which = rng.choice(len(self._p), size=count, p=self._p)
        return self._starts[which] + (rng.random(count) * self._sizes[which]).astype(np.int64)

    def __getitem__(self, i: int) -> Sample:
        if i not in self._cache:
            dataset, j = self.index[i]
            self._cache[i] = self.prepare(dataset[j])
        return self._cache[i]


def label_real_sky(sample: Sample) -> Sample:
    """A real LiDAR frame (no sky of its own) with the no-return sky labelled (:func:`~gvdepth_core.training.sky.no_return_sky`)."""
    if sample.sky is not None or sample.lidar is None:
        return sample
    from dataclasses import replace

    return replace(sample, sky=no_return_sky(sample.image, sample.measured_depth, sample.camera))


def object_bank(samples: CachedSamples) -> list[ObjectCrop]:
    """Every labelled object of the training frames that is fit to paste (:func:`cut_objects`). Frames of readers
    that never label are not loaded for it: the synthetic ones render when first drawn, not all at the start."""
    bank = [crop for i, (dataset, _) in enumerate(samples.index) if dataset.labelled and samples[i].boxes
            for crop in cut_objects(samples[i])]
    if not bank:
        raise ValueError("copy_paste: no training frame has labelled objects to cut (e.g. kitti-object label_2/)")
    return bank



@dataclass
class VideoTarget:
    """A batch element with video sources: the un-augmented target view, the pixels its augmentation left as the
    neighbours saw them, and the sources as (image [1, 3, Hs, Ws], camera [1, 6], source_from_target [1, 4, 4])."""

    index: int
    image: torch.Tensor
    camera: torch.Tensor
    keep: torch.Tensor
    sources: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


@dataclass
class MicroBatch:
    """Two views of each sample (images [B, 3, H, W], cameras [B, 6]), the first's GT depth and sky [B, 1, H, W],
    where each first-view pixel lies in the second (grid, overlap) and the elements with video sources."""

    images: torch.Tensor
    cameras: torch.Tensor
    second_images: torch.Tensor
    second_cameras: torch.Tensor
    gt: torch.Tensor
    grid: torch.Tensor
    overlap: torch.Tensor
    sky: torch.Tensor
    video: list[VideoTarget] = field(default_factory=list)


def micro_batch(samples: CachedSamples, cfg: TrainConfig, rng: np.random.Generator,
                bank: list[ObjectCrop] | None = None) -> MicroBatch:
    """One micro-batch: views of one random size, the aspect ratio of its first sample's image (narrowed by a draw
    within ``cfg.aspect_range``); objects of ``bank`` pasted per ``cfg.copy_paste``. Samples with video sources
    are never sky-replaced (the photometric loss teaches their top), and pixels a paste changed are kept out of
    their photometric loss."""
    height = int(rng.integers(cfg.height_range[0], cfg.height_range[1] + 1))
    indices = samples.draw(rng, cfg.batch_size)
    first_image = samples[int(indices[0])].image
    aspect = first_image.shape[1] / first_image.shape[0]
    if cfg.aspect_range is not None:
        aspect *= rng.uniform(*cfg.aspect_range)
    size = (height, max(32, round(height * aspect)))
    if cfg.pixels_per_batch:
        indices = indices[:max(1, min(cfg.batch_size, cfg.pixels_per_batch // (size[0] * size[1])))]
    colour = PhotometricConfig(**cfg.photometric) if cfg.photometric is not None else None
    pasting = CopyPasteConfig(**cfg.copy_paste) if cfg.copy_paste is not None and bank else None
    use_video = cfg.loss_weights.get("photo", 0.0) > 0
    firsts, seconds, grids, overlaps, video = [], [], [], [], []
    for b, index in enumerate(indices):
        sample = samples[int(index)]
        has_video = use_video and bool(sample.sources)
        if cfg.sky_replacement > 0 and not has_video:
            sample = replace_sky(sample, rng, cfg.sky_replacement)
        if any(cfg.height_change_m) and sample.surface_depth is not None \
                and rng.random() < cfg.height_change_probability:
            # another mounting height, re-rendered from LiDAR with stereo
            sample = raised_view(sample, rng.uniform(*cfg.height_change_m))
        if any(cfg.rotation_deg) and samples.index[int(index)][0].format_name != "synthetic" \
                and rng.random() < cfg.rotation_probability:
            # real frames (the synthetic world renders any mounting itself): another pitch and roll of the camera
            pitch, roll = (np.radians(float(limit)) * rng.uniform(-1, 1) for limit in cfg.rotation_deg)
            sample = rotated_view(sample, pitch, roll)
        original = sample.image
        if pasting is not None:
            sample = paste_random(sample, bank, pasting, rng)
        unchanged = np.all(sample.image == original, axis=-1) if has_video else None
        if unchanged is not None and sample.synthesised is not None:  # a warp's border, a re-rendering's holes
            unchanged &= ~sample.synthesised
        if cfg.flip and rng.random() < 0.5:
            sample = mirrored(sample)
            unchanged = None if unchanged is None else np.ascontiguousarray(unchanged[:, ::-1])

        first, second = random_view(sample, size, cfg.crop_range, rng), random_view(sample, size, cfg.crop_range, rng)
        if has_video:
            sources = []
            for source in sample.sources:
                image, camera = source_at_view_scale(source, first)
                sources.append((torch.from_numpy(image.transpose(2, 0, 1))[None], camera.tensor()[None],
                                torch.from_numpy(source.source_from_target).float()[None]))
            keep = view_of(first, unchanged)
            returned = np.isfinite(first.depth) & (first.depth > 0)
            if cfg.photo_region == "above_lidar" and returned.any():  # LiDAR teaches the rest
                keep &= (np.arange(keep.shape[0]) < scan_top_row(returned))[:, None]
            video.append(VideoTarget(b, torch.from_numpy(first.image.transpose(2, 0, 1).copy())[None], first.camera.tensor()[None],
                                     torch.from_numpy(keep)[None, None], sources))
        if colour is not None:
            first.image, second.image = photometric(first.image, colour, rng), photometric(second.image, colour, rng)
        grid, overlap = consistency_grid(first, second)
        firsts.append(first)
        seconds.append(second)
        grids.append(grid)
        overlaps.append(overlap)

    def stack(views):
        images = torch.from_numpy(np.stack([v.image.transpose(2, 0, 1) for v in views]))
        cams = torch.stack([v.camera.tensor() for v in views])
        return images, cams
    gt = torch.from_numpy(np.stack([v.depth for v in firsts]))[:, None]
    sky = torch.from_numpy(np.stack([v.sky if v.sky is not None else np.zeros(v.depth.shape, bool) for v in firsts]))[:, None]
    (images, cameras), (second_images, second_cameras) = stack(firsts), stack(seconds)
    return MicroBatch(images, cameras, second_images, second_cameras, gt, torch.cat(grids), torch.cat(overlaps), sky,
                      video)


# ---- what inference's tools read from a checkpoint's own recipe: the layout prior's frames, INT8 calibration frames ----
def real_training_data(train_config: dict[str, Any]) -> list[dict[str, Any]]:
    """The data entries of a training config that read recorded (LiDAR) frames, not the synthetic world."""
    return [spec for spec in train_config.get("data", []) if spec.get("format") != "synthetic"]


def fit_layout_prior(train_config: dict[str, Any]):
    """The :class:`~gvdepth_core.inference.layout_prior.LayoutPrior` of the real frames a training config names (the frames a
    checkpoint was trained on)."""
    from ..inference.layout_prior import LayoutPrior

    specs = real_training_data(train_config)
    if not specs:
        raise ValueError("the training config names no recorded frames to fit a layout prior on")

    def samples():
        for spec in specs:
            yield from build_dataset(spec)
    return LayoutPrior.fit(samples())


def training_frames(checkpoint: str | Path, count: int = DEFAULT_CALIBRATION_FRAMES) -> tuple[list[Sample], list[str]]:
    """``count`` frames spread evenly over the real datasets of the checkpoint's own training recipe (its paths read
    as training reads them, from the working directory) and a description of each; synthetic sets are skipped (the
    ranges are for real images). Raises :class:`CalibrationError` when no real training set is readable here."""
    from ..inference.checkpoint import read_checkpoint
    from ..inference.quantize import CalibrationError, spread_frames

    recipe = (read_checkpoint(checkpoint).get("extra") or {}).get("train_config") or {}
    datasets, names, missing = [], [], []
    for spec in recipe.get("data", []):
        if spec.get("format") == "synthetic":
            continue
        spec = {k: v for k, v in spec.items() if k != "video"}
        try:
            datasets.append(build_dataset(spec))
            names.append(spec_name(spec))
        except (OSError, ValueError) as err:
            missing.append(f"{spec_name(spec)}: {err}")
    if not datasets:
        why = "; ".join(missing) or "the recipe names none"
        raise CalibrationError(f"no real training set of {checkpoint} is readable here ({why}): give calibration "
                               "frames with --data")
    return spread_frames(datasets, count, names)

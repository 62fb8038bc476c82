"""GVDepth training: one loop for every representation, on one or many CPUs/GPUs (torchrun + DDP).

Configs are data (YAML); :class:`TrainConfig` validates them once and names any unknown key. Each update
accumulates ``accumulate`` micro-batches, each at its own random output size (mixed resolutions), and every
sample is seen through two random crop/resize views for the consistency loss.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import yaml

from . import geometry
from .augment import PhotometricConfig, consistency_grid, mirrored, photometric, random_view
from .sky import replace_sky
from .copy_paste import CopyPasteConfig, ObjectCrop, cut_objects, paste_random
from .checkpoint import checkpoint_layout_prior, checkpoint_model_config, float_state, read_checkpoint, save_checkpoint
from .resolution import ResolutionBand
from .config import from_section
from .data import open_format
from .data.base import DepthDataset, FrameRange, Sample
from .losses import total_loss
from .model import GVDepthModel, ModelConfig
from .model.widen import needs_widening, widened


@dataclass
class TrainConfig:
    """A training run. Each ``data`` entry names a reader (``format``) and its arguments, plus two keys of
    its own: ``weight`` (sampling weight: each micro-batch sample comes from a dataset with probability
    weight / sum of weights; default 1) and ``frames: [first, last]`` (inclusive indices in time order, so
    that validation frames can come later than every training frame)."""

    model: dict[str, Any] = field(default_factory=dict)
    data: list[dict[str, Any]] = field(default_factory=lambda: [{"format": "synthetic", "preset": "kitti", "count": 200}])
    #: output heights of the training views (rows), drawn uniformly per micro-batch; recorded in the checkpoint
    height_range: tuple[int, int] = (96, 160)
    #: the height the checkpoint recommends for inference; None: 192 clamped into height_range
    inference_height: int | None = None
    #: crop heights as a fraction of the image (the crop is resized to the view's height, intrinsics exact)
    crop_range: tuple[float, float] = (0.6, 1.0)
    #: at most this many pixels per micro-batch (fewer samples at large heights, at least one); None: batch_size
    pixels_per_batch: int | None = None
    #: left-right flips (c_x mirrored) with probability 0.5 per sample
    flip: bool = False
    #: photometric augmentation (:class:`PhotometricConfig` fields), None for none
    photometric: dict[str, Any] | None = None
    #: weights only (a new optimizer and schedule) from this checkpoint; its model config, with the keys the
    #: ``model`` section names overriding it
    init: str | None = None
    #: the encoder's learning rate as a multiple of ``lr`` (a pretrained encoder often wants less)
    encoder_lr_scale: float = 1.0
    #: the sky loss pushes depth at sky pixels beyond this (m); keep it above the published max_depth
    sky_depth_m: float = 100.0
    batch_size: int = 4
    accumulate: int = 2
    steps: int = 1000
    lr: float = 1e-4
    lr_end: float = 1e-5
    weight_decay: float = 0.01
    loss_weights: dict[str, float] = field(default_factory=lambda: {"silog": 1.0, "unc": 0.5, "con": 0.1})
    #: GT pixels at least this high above the ground plane (m) count as obstacles for the ``obstacle`` loss weight
    obstacle_height_m: float = 0.3
    #: GT pixels within this distance of the ground plane (m) count as ground for the ``ground`` loss weight
    ground_band_m: float = 0.1
    #: geometry-aware copy-paste of labelled objects (:class:`~gvdepth_core.copy_paste.CopyPasteConfig` fields),
    #: cut from the training frames that have labels; None for none
    copy_paste: dict[str, Any] | None = None
    #: label the sky of real LiDAR frames (:func:`~gvdepth_core.sky.no_return_sky`) for the sky loss
    real_sky: bool = False
    #: per real LiDAR sample, the probability of painting a labelled sky over the top of the image that no return
    #: describes (:func:`~gvdepth_core.sky.replace_sky`); 0 for never
    sky_replacement: float = 0.0
    seed: int = 0
    threads: int = 1
    checkpoint_every: int = 200
    out_dir: str = "out/train"

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        cfg = from_section(cls, data, "training config")
        ModelConfig.from_dict(cfg.model)  # validates the model section now, not at step 0
        if not cfg.data:
            raise ValueError("training config: 'data' lists no dataset")
        for spec in cfg.data:
            if "format" not in spec:
                raise ValueError(f"training config: data entry {spec} has no 'format'")
        for spec in cfg.data:
            if float(spec.get("weight", 1.0)) <= 0:
                raise ValueError(f"training config: data entry {spec} needs a positive 'weight'")
        lo, hi = cfg.crop_range
        if not 0 < lo <= hi <= 1:
            raise ValueError(f"crop_range {cfg.crop_range} must satisfy 0 < lo <= hi <= 1")
        if cfg.encoder_lr_scale < 0:
            raise ValueError(f"encoder_lr_scale must be >= 0, got {cfg.encoder_lr_scale}")
        if cfg.photometric is not None:
            from_section(PhotometricConfig, cfg.photometric, "photometric")
        if cfg.copy_paste is not None:
            from_section(CopyPasteConfig, cfg.copy_paste, "copy_paste")
        if not 0 < cfg.ground_band_m < cfg.obstacle_height_m:
            raise ValueError(f"need 0 < ground_band_m < obstacle_height_m, got {cfg.ground_band_m}, {cfg.obstacle_height_m}")
        if not 0.0 <= cfg.sky_replacement <= 1.0:
            raise ValueError(f"sky_replacement must be a probability in [0, 1], got {cfg.sky_replacement}")
        cfg.band()  # validates height_range and inference_height
        return cfg

    def band(self) -> ResolutionBand:
        """The resolution band this run trains and what its checkpoints record."""
        lo, hi = (int(h) for h in self.height_range)
        preferred = self.inference_height if self.inference_height is not None else min(max(192, lo), hi)
        return ResolutionBand((lo, hi), preferred)

    @classmethod
    def load(cls, path: str | Path) -> "TrainConfig":
        return cls.from_dict(yaml.safe_load(Path(path).read_text()) or {})


def bundled_recipe() -> TrainConfig:
    """The training config the bundled model was trained with (it travels in its checkpoint): what a fine-tune on
    a user's own frames starts from."""
    from .checkpoint import bundled_checkpoint

    bundled = bundled_checkpoint()
    recipe = read_checkpoint(bundled)["extra"].get("train_config") if bundled else None
    if not recipe:
        raise ValueError("the bundled model carries no training config; give a config")
    return TrainConfig.from_dict(recipe)


def finetune_config(recipe: TrainConfig, real: dict[str, Any]) -> TrainConfig:
    """``recipe`` turned into a fine-tune of the bundled model on the frames the data entry ``real`` names (a
    user's bag, say), in place of the recipe's real frames and at their share, keeping its synthetic frames (they
    teach the sky). Copy-paste goes (it needs labelled objects)."""
    from dataclasses import replace

    from .checkpoint import bundled_checkpoint

    share = sum(float(d.get("weight", 1.0)) for d in recipe.data if d["format"] != "synthetic")
    synthetic = [d for d in recipe.data if d["format"] == "synthetic"]
    bundled = bundled_checkpoint()
    return replace(recipe, data=[{**real, "weight": share or 1.0}] + synthetic, init=str(bundled) if bundled else None,
                   model={}, out_dir="out/finetune", copy_paste=None)


def build_dataset(spec: dict[str, Any]) -> DepthDataset:
    """A dataset from a config entry: ``{format: synthetic, preset: kitti, count: 200, width: 320, seed: 0}``,
    ``{format: kitti-object, path: ...}``, ``{format: ddad, path: ...}`` or ``{format: bag, paths: ...}``."""
    spec = dict(spec)
    spec.pop("weight", None)  # the sampler's, not the reader's
    frames = spec.pop("frames", None)
    if frames is not None:
        if len(frames) != 2:
            raise ValueError(f"'frames' must be [first, last] (last null: to the end), got {frames}")
        return FrameRange(build_dataset(spec), int(frames[0]), None if frames[1] is None else int(frames[1]))
    return open_format(spec.pop("format"), **spec)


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
    """A real LiDAR frame (no sky of its own) with the no-return sky labelled (:func:`~gvdepth_core.sky.no_return_sky`)."""
    if sample.sky is not None or sample.lidar is None:
        return sample
    from dataclasses import replace

    from .sky import no_return_sky

    return replace(sample, sky=no_return_sky(sample.image, sample.depth, sample.camera))


def object_bank(samples: CachedSamples) -> list[ObjectCrop]:
    """Every labelled object of the training frames that is fit to paste (:func:`cut_objects`)."""
    bank = [crop for i in range(len(samples)) if samples[i].boxes for crop in cut_objects(samples[i])]
    if not bank:
        raise ValueError("copy_paste: no training frame has labelled objects to cut (e.g. kitti-object label_2/)")
    return bank


def cosine_lr(step: int, total: int, start: float, end: float) -> float:
    return end + 0.5 * (start - end) * (1 + math.cos(math.pi * min(step, total) / max(total, 1)))


def _batch(samples: CachedSamples, cfg: TrainConfig, rng: np.random.Generator, bank: list[ObjectCrop] | None = None):
    """One micro-batch: views of one random size, the aspect ratio of its first sample's image; objects of
    ``bank`` pasted per ``cfg.copy_paste``."""
    height = int(rng.integers(cfg.height_range[0], cfg.height_range[1] + 1))
    indices = samples.draw(rng, cfg.batch_size)
    first_image = samples[int(indices[0])].image
    size = (height, max(32, round(height * first_image.shape[1] / first_image.shape[0])))
    if cfg.pixels_per_batch:
        indices = indices[:max(1, min(cfg.batch_size, cfg.pixels_per_batch // (size[0] * size[1])))]
    colour = PhotometricConfig(**cfg.photometric) if cfg.photometric is not None else None
    pasting = CopyPasteConfig(**cfg.copy_paste) if cfg.copy_paste is not None and bank else None
    firsts, seconds, grids, overlaps = [], [], [], []
    for index in indices:
        sample = samples[int(index)]
        if cfg.sky_replacement > 0:
            sample = replace_sky(sample, rng, cfg.sky_replacement)
        if pasting is not None:
            sample = paste_random(sample, bank, pasting, rng)
        if cfg.flip and rng.random() < 0.5:
            sample = mirrored(sample)
        first, second = random_view(sample, size, cfg.crop_range, rng), random_view(sample, size, cfg.crop_range, rng)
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
    return stack(firsts), stack(seconds), gt, torch.cat(grids), torch.cat(overlaps), sky


@dataclass
class TrainResult:
    checkpoint: Path
    model: GVDepthModel
    step: int
    last_losses: dict[str, float]


def train(cfg: TrainConfig, resume: str | Path | None = None, progress: bool = True) -> TrainResult:
    """Train; returns the final checkpoint path, the model and the last losses. Under torchrun (WORLD_SIZE > 1)
    runs DistributedDataParallel; rank 0 writes the checkpoints."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    rank = 0
    if distributed:
        import torch.distributed as dist

        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        rank = dist.get_rank()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)  # identical initial weights on every rank
    init = read_checkpoint(cfg.init) if cfg.init and not resume else None
    model = GVDepthModel(ModelConfig.from_dict({**checkpoint_model_config(init), **cfg.model} if init else cfg.model))
    model.resolution = cfg.band()
    if init is not None:
        init_config = ModelConfig.from_dict(checkpoint_model_config(init))
        if needs_widening(init_config, model.config):  # a wider decoder or cue UNets: start as the init computes
            try:
                model.load_state_dict(widened(float_state(init), init_config, model))
            except ValueError as err:
                raise ValueError(f"{cfg.init}: {err}") from err
        else:
            _load_weights(model, init, cfg.init)
        if model.vertical_branch is not None and model.config.vertical_row != init_config.vertical_row:
            model.reset_vertical_row()  # the init's row channel means another parameterisation
    encoder = [p for p in model.encoder.parameters()]
    encoder_ids = {id(p) for p in encoder}
    groups = [{"params": encoder, "lr_scale": cfg.encoder_lr_scale},
              {"params": [p for p in model.parameters() if id(p) not in encoder_ids], "lr_scale": 1.0}]
    optimizer = torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)
    step = 0
    if resume:
        data = read_checkpoint(resume)
        _load_weights(model, data, resume)
        model.layout_prior = checkpoint_layout_prior(data, resume)
        optimizer.load_state_dict(data["extra"]["optimizer"])
        step = int(data["extra"]["step"])
    net = model
    if distributed:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model)
    rng = np.random.default_rng([cfg.seed, rank, step])  # each rank sees other samples; resume continues fresh
    samples = CachedSamples([build_dataset(spec) for spec in cfg.data],
                            [float(spec.get("weight", 1.0)) for spec in cfg.data],
                            label_real_sky if cfg.real_sky else None)
    if rank == 0 and not resume:
        model.layout_prior = _layout_prior(samples)
    bank = object_bank(samples) if cfg.copy_paste is not None else None
    out = Path(cfg.out_dir)
    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, unit="step", dynamic_ncols=True)
    model.train()
    path = out / "last.pt"
    started = time.monotonic()
    logged: dict[str, float] = {}
    while step < cfg.steps:
        for group in optimizer.param_groups:
            group["lr"] = group["lr_scale"] * cosine_lr(step, cfg.steps, cfg.lr, cfg.lr_end)
        optimizer.zero_grad(set_to_none=True)
        logged: dict[str, float] = {}
        for _ in range(cfg.accumulate):
            (img_1, cam_1), (img_2, cam_2), gt, grid, overlap, sky = _batch(samples, cfg, rng, bank)
            out_1 = net(img_1, cam_1)
            with torch.no_grad():
                out_2 = model(img_2, cam_2)  # the stop-gradient view (no DDP sync needed)
            mask = torch.isfinite(gt) & (gt > 1e-3) & (gt < 80.0)
            heights = geometry.height_map(gt, cam_1)
            ground_depth = geometry.ground_depth_map(cam_1, gt.shape[-2], gt.shape[-1]) \
                if cfg.loss_weights.get("ground", 0.0) > 0 else None
            loss, parts = total_loss(out_1, out_2, gt, mask, grid, overlap, cfg.loss_weights, sky, cfg.sky_depth_m,
                                     heights >= cfg.obstacle_height_m, heights.abs() <= cfg.ground_band_m,
                                     ground_depth)
            (loss / cfg.accumulate).backward()
            for k, v in parts.items():
                logged[k] = logged.get(k, 0.0) + v / cfg.accumulate
        optimizer.step()
        step += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix({k: f"{v:.3f}" for k, v in logged.items()})
        if rank == 0 and (step % cfg.checkpoint_every == 0 or step == cfg.steps):
            save_checkpoint(path, model, extra={"step": step, "optimizer": optimizer.state_dict(),
                                                "training_wall_time_s": time.monotonic() - started,
                                                "train_config": _plain(asdict(cfg))})
    if bar is not None:
        bar.close()
    if distributed:
        import torch.distributed as dist

        # BatchNorm statistics move on every rank's own forward passes (DDP re-broadcasts them only at the next
        # forward): leave every rank with rank 0's, as its checkpoint holds them
        for buffer in model.buffers():
            dist.broadcast(buffer, 0)
        dist.barrier()
        dist.destroy_process_group()
    return TrainResult(path, model, step, logged)


def _layout_prior(samples: CachedSamples):
    """The layout prior of the run's recorded frames (the baseline its checkpoints are scored against), from the
    samples already loaded for training; None for a run on synthetic frames alone."""
    from .layout_prior import LayoutPrior

    real = [i for i, (dataset, _) in enumerate(samples.index) if dataset.format_name != "synthetic"]
    return LayoutPrior.fit(samples[i] for i in real) if real else None


def _load_weights(model: GVDepthModel, data: dict[str, Any], path: str | Path) -> None:
    state = float_state(data)
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        raise ValueError(f"{path}: its weights do not fit the configured model: {err}") from err


def _plain(value: Any) -> Any:
    """Config values as plain lists/dicts/scalars (torch.load(weights_only=True) reads those back)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value

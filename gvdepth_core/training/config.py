"""Training configs as data: :class:`TrainConfig` validates a YAML recipe once and names any unknown key; the
bundled model's recipe travels in its checkpoint (:func:`bundled_recipe`) and a fine-tune is a recipe with other
real frames (:func:`finetune_config`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..inference.checkpoint import read_checkpoint
from ..config import from_section
from ..model import ModelConfig
from ..inference.resolution import ResolutionBand
from .augment import PhotometricConfig
from .losses import ViewSynthesisConfig
from .copy_paste import CopyPasteConfig


#: every loss term a recipe can weight (:mod:`.losses`): the LiDAR terms, the sky hinge and the video terms
LOSS_TERMS = ("silog", "unc", "con", "sky", "obstacle", "ground", "ground_fused", "ground_sigma", "obstacle_sigma",
              "photo", "smooth", "ground_head")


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
    #: view widths as a fraction of the image's own aspect ratio, drawn uniformly per micro-batch (e.g. (0.45, 1.0):
    #: KITTI's 3.3:1 frames seen down to DDAD's 1.6:1, the narrower crops another camera's image is); None: the
    #: image's aspect. Set, it draws once more per micro-batch, so a recipe without it keeps its random stream
    aspect_range: tuple[float, float] | None = None
    #: at most this many pixels per micro-batch (fewer samples at large heights, at least one); None: batch_size
    pixels_per_batch: int | None = None
    #: left-right flips (c_x mirrored) with probability 0.5 per sample
    flip: bool = False
    #: (pitch, roll) in degrees: each real frame, with ``rotation_probability``, seen as the same camera pitched and
    #: rolled by up to that much (uniform), by the rotation homography (augment.rotated_view): other mountings of
    #: the one real camera; (0, 0) off
    rotation_deg: tuple[float, float] = (0.0, 0.0)
    rotation_probability: float = 0.5
    #: (lowest, highest) change of the camera's mounting height in metres: each real frame that has a surface depth
    #: (``stereo: {surfaces: true}``), with ``height_change_probability``, re-rendered from a camera that much
    #: higher (augment.raised_view, drawn uniformly); (0, 0) off
    height_change_m: tuple[float, float] = (0.0, 0.0)
    height_change_probability: float = 0.5
    #: photometric augmentation (:class:`PhotometricConfig` fields), None for none
    photometric: dict[str, Any] | None = None
    #: weights only (a new optimizer and schedule) from this checkpoint; its model config, with the keys the
    #: ``model`` section names overriding it
    init: str | None = None
    #: the encoder's learning rate as a multiple of ``lr`` (a pretrained encoder often wants less)
    encoder_lr_scale: float = 1.0
    #: train only these top-level modules (e.g. ``[ground_head]``: a head added to a trained model, fit on its
    #: frozen features); the rest keeps its weights and its BatchNorm statistics. None: everything trains
    train_only: list[str] | None = None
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
    #: geometry-aware copy-paste of labelled objects (:class:`~gvdepth_core.training.copy_paste.CopyPasteConfig` fields),
    #: cut from the training frames that have labels; None for none
    copy_paste: dict[str, Any] | None = None
    #: label the sky of real LiDAR frames (:func:`~gvdepth_core.training.sky.no_return_sky`) for the sky loss
    real_sky: bool = False
    #: per real LiDAR sample, the probability of painting a labelled sky over the top of the image that no return
    #: describes (:func:`~gvdepth_core.training.sky.replace_sky`); 0 for never
    sky_replacement: float = 0.0
    #: where the ``photo`` loss applies on frames with LiDAR: ``all`` pixels, or ``above_lidar`` (the rows above the
    #: scan's top row, which no return supervises; frames without LiDAR are taught everywhere either way)
    photo_region: str = "all"
    #: the photometric loss's robust parts (:class:`~gvdepth_core.training.losses.ViewSynthesisConfig` fields:
    #: automask, minimum, ssim_weight), None for Monodepth2's defaults
    view_synthesis: dict[str, Any] | None = None
    #: held-out sets (data entries, with an optional ``name``) scored every ``validate_every`` steps: the learning
    #: curve, kept in the checkpoint (so it survives a resume) and in ``out_dir/curve.jsonl``
    validation: list[dict[str, Any]] = field(default_factory=list)
    validate_every: int = 500
    #: the checkpoint's training state: ``full`` (float32: a resume continues bit for bit) or ``compact`` (fp16
    #: weights, bfloat16 Adam moments: half the size, for a run's state kept in git; the data order, schedule and
    #: random state still continue exactly)
    state_precision: str = "full"
    seed: int = 0
    threads: int = 1
    checkpoint_every: int = 200
    #: also keep the weights every this many steps as ``out_dir/stepNNNNNN.pt`` (fp16 models, no optimizer: what
    #: ``gvdepth average`` averages); 0 keeps none
    keep_every: int = 0
    out_dir: str = "out/train"

    def view_synthesis_config(self) -> ViewSynthesisConfig:
        return from_section(ViewSynthesisConfig, self.view_synthesis or {}, "view_synthesis")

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
        lo, hi = (float(x) for x in cfg.height_change_m)
        if not (lo <= hi and 0.0 <= cfg.height_change_probability <= 1.0):
            raise ValueError(f"height_change_m {cfg.height_change_m} must be (lowest, highest) and "
                             f"height_change_probability {cfg.height_change_probability} in [0, 1]")
        if (lo, hi) != (0.0, 0.0) and not any((spec.get("stereo") or {}).get("surfaces") for spec in cfg.data):
            raise ValueError("height_change_m re-renders frames from their surface depth: give a data entry with a "
                             "right camera 'stereo: {surfaces: true}'")
        cfg.height_change_m = (lo, hi)
        lo, hi = cfg.crop_range
        if not 0 < lo <= hi <= 1:
            raise ValueError(f"crop_range {cfg.crop_range} must satisfy 0 < lo <= hi <= 1")
        if cfg.aspect_range is not None:
            lo, hi = (float(x) for x in cfg.aspect_range)
            if not 0 < lo <= hi <= 1:
                raise ValueError(f"aspect_range {cfg.aspect_range} must satisfy 0 < lo <= hi <= 1 (a fraction of the "
                                 "image's aspect ratio: views are never wider than the image)")
            cfg.aspect_range = (lo, hi)
        if cfg.train_only is not None and not cfg.train_only:
            raise ValueError("train_only: name at least one module (e.g. [ground_head]), or leave it out")
        if cfg.encoder_lr_scale < 0:
            raise ValueError(f"encoder_lr_scale must be >= 0, got {cfg.encoder_lr_scale}")
        if cfg.photometric is not None:
            from_section(PhotometricConfig, cfg.photometric, "photometric")
        cfg.view_synthesis_config()  # validates the section now, not at the first video batch
        if cfg.copy_paste is not None:
            from_section(CopyPasteConfig, cfg.copy_paste, "copy_paste")
        if not 0 < cfg.ground_band_m < cfg.obstacle_height_m:
            raise ValueError(f"need 0 < ground_band_m < obstacle_height_m, got {cfg.ground_band_m}, {cfg.obstacle_height_m}")
        if not 0.0 <= cfg.sky_replacement <= 1.0:
            raise ValueError(f"sky_replacement must be a probability in [0, 1], got {cfg.sky_replacement}")
        if cfg.photo_region not in ("all", "above_lidar"):
            raise ValueError(f"photo_region must be all or above_lidar, got {cfg.photo_region!r}")
        if cfg.state_precision not in ("full", "compact"):
            raise ValueError(f"state_precision must be full or compact, got {cfg.state_precision!r}")
        if cfg.validate_every < 1 or cfg.checkpoint_every < 1:
            raise ValueError("validate_every and checkpoint_every must be at least 1 step")
        if cfg.keep_every < 0:
            raise ValueError(f"keep_every must be 0 (keep none) or a number of steps, got {cfg.keep_every}")
        for spec in cfg.validation:
            if "format" not in spec:
                raise ValueError(f"training config: validation entry {spec} has no 'format'")
        for name, weight in cfg.loss_weights.items():
            if name not in LOSS_TERMS or float(weight) < 0:
                raise ValueError(f"loss_weights: {name!r} must be one of {', '.join(LOSS_TERMS)} with a weight >= 0")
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
    from ..inference.checkpoint import bundled_checkpoint

    bundled = bundled_checkpoint()
    recipe = read_checkpoint(bundled)["extra"].get("train_config") if bundled else None
    if not recipe:
        raise ValueError("the bundled model carries no training config; give a config")
    return TrainConfig.from_dict(recipe)


#: the self-supervised terms an adaptation adds to the recipe (Monodepth2's smoothness weight)
ADAPT_LOSS_WEIGHTS = {"photo": 1.0, "smooth": 0.001}


def adapt_config(recipe: TrainConfig, video: dict[str, Any], steps: int = 200, out_dir: str = "out/adapt") -> TrainConfig:
    """``recipe`` turned into a LiDAR-free adaptation of the bundled model to a camera's video: the data entry
    ``video`` (a camera-only bag with ego-motion and ``video`` offsets) at the recipe's real-frame share, beside its
    synthetic frames (they keep the sky and the metric LiDAR terms alive), view synthesis added to its losses, a
    gentle schedule, one checkpoint at the end."""
    from dataclasses import replace

    from ..inference.checkpoint import bundled_checkpoint

    if "video" not in video:
        raise ValueError(f"adapt: the data entry {video} has no 'video' offsets")
    share = sum(float(d.get("weight", 1.0)) for d in recipe.data if d["format"] != "synthetic")
    synthetic = [d for d in recipe.data if d["format"] == "synthetic"]
    bundled = bundled_checkpoint()
    return replace(recipe, data=[{**video, "weight": share or 1.0}] + synthetic, init=str(bundled) if bundled else None,
                   model={}, out_dir=out_dir, copy_paste=None, validation=[], steps=int(steps), lr=5e-5, lr_end=1e-6,
                   loss_weights={**recipe.loss_weights, **ADAPT_LOSS_WEIGHTS}, checkpoint_every=int(steps),
                   state_precision="full", threads=2)


def resumed_config(path: str | Path) -> TrainConfig:
    """The config of the run whose state ``path`` holds (it travels in every checkpoint the loop writes)."""
    recipe = (read_checkpoint(path).get("extra") or {}).get("train_config")
    if not recipe:
        raise ValueError(f"{path} carries no training config: give --config with --resume")
    return TrainConfig.from_dict(recipe)


def finetune_config(recipe: TrainConfig, real: dict[str, Any]) -> TrainConfig:
    """``recipe`` turned into a fine-tune of the bundled model on the frames the data entry ``real`` names (a
    user's bag, say), in place of the recipe's real frames and at their share, keeping its synthetic frames (they
    teach the sky). Copy-paste goes (it needs labelled objects)."""
    from dataclasses import replace

    from ..inference.checkpoint import bundled_checkpoint

    share = sum(float(d.get("weight", 1.0)) for d in recipe.data if d["format"] != "synthetic")
    synthetic = [d for d in recipe.data if d["format"] == "synthetic"]
    bundled = bundled_checkpoint()
    return replace(recipe, data=[{**real, "weight": share or 1.0}] + synthetic, init=str(bundled) if bundled else None,
                   model={}, out_dir="out/finetune", copy_paste=None)


"""GVDepth training: one loop for every representation, on one or many CPUs/GPUs (torchrun + DDP).

Each update accumulates ``accumulate`` micro-batches (:func:`~gvdepth_core.training.data.micro_batch`), each at its
own random output size (mixed resolutions), and every sample is seen through two random crop/resize views for the
consistency loss.
"""
from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..geometry import formulas as geometry
from ..inference.checkpoint import (checkpoint_layout_prior, checkpoint_model_config, checkpoint_recommended_gate, float_state, read_checkpoint, save_checkpoint)
from ..model import GVDepthModel, ModelConfig
from ..model.widen import is_wider, narrowed, needs_widening, widened
from .config import TrainConfig
from .data import CachedSamples, build_dataset, label_real_sky, micro_batch, object_bank, spec_name
from .losses import ViewSynthesisConfig, smoothness_loss, still_errors, total_loss, view_synthesis_loss


def cosine_lr(step: int, total: int, start: float, end: float) -> float:
    return end + 0.5 * (start - end) * (1 + math.cos(math.pi * min(step, total) / max(total, 1)))


@dataclass
class TrainResult:
    checkpoint: Path
    model: GVDepthModel
    step: int
    last_losses: dict[str, float]


def train(cfg: TrainConfig, resume: str | Path | None = None, progress: bool = True, *,
          stop_at_step: int | None = None, stop_after_s: float | None = None,
          on_evaluation: Callable[[int, GVDepthModel], bool] | None = None, evaluate_every: int = 0) -> TrainResult:
    """Train; returns the final checkpoint path, the model and the last losses. Under torchrun (WORLD_SIZE > 1)
    runs DistributedDataParallel; rank 0 writes the checkpoints.

    ``stop_at_step`` / ``stop_after_s`` end this session of the run early (at that step of its schedule, or after
    the step that spends the time budget) with its state saved: ``resume`` then continues exactly, as if it had
    never stopped. ``on_evaluation(step, model)``, every ``evaluate_every`` steps (and at the last): a caller's
    check of the model as it trains (``gvdepth adapt`` scores it on frames it does not train on); False stops the
    run there, its state saved. The model is back in training mode after it."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    rank = 0
    if distributed:
        import torch.distributed as dist

        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        rank = dist.get_rank()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)  # identical initial weights on every rank
    init = read_checkpoint(cfg.init) if cfg.init and not resume else None
    resumed = read_checkpoint(resume) if resume else None
    # the architecture of the run: its init's (or, resumed, its own checkpoint's) with the config's model keys on top;
    # fields the config leaves out (focal_canonical, max_depth_m, ...) must come from there, not from the defaults
    source = resumed if resumed is not None else init
    model = GVDepthModel(ModelConfig.from_dict({**checkpoint_model_config(source), **cfg.model} if source else cfg.model))
    model.resolution = cfg.band()
    if init is not None:
        init_config = ModelConfig.from_dict(checkpoint_model_config(init))
        if needs_widening(init_config, model.config):  # other decoder or cue-UNet widths than the init's
            try:
                if is_wider(model.config, init_config):  # start as the init computes
                    model.load_state_dict(widened(float_state(init), init_config, model))
                elif is_wider(init_config, model.config):  # a student pruned from the init: its leading channels
                    model.load_state_dict(narrowed(float_state(init), init_config, model))
                else:
                    raise ValueError("the decoder and cue-UNet widths must all grow (widening) or all shrink (pruning) "
                                     f"from the init's {list(init_config.decoder_channels)} / "
                                     f"{list(init_config.unet_channels)}")
            except ValueError as err:
                raise ValueError(f"{cfg.init}: {err}") from err
        else:
            _load_weights(model, init, cfg.init)
        if model.vertical_branch is not None and model.config.vertical_row != init_config.vertical_row:
            model.reset_vertical_row()  # the init's row channel means another parameterisation
    if cfg.train_only:
        freeze_all_but(model, cfg.train_only)
    encoder = [p for p in model.encoder.parameters() if p.requires_grad]
    encoder_ids = {id(p) for p in model.encoder.parameters()}
    groups = [{"params": encoder, "lr_scale": cfg.encoder_lr_scale},
              {"params": [p for p in model.parameters() if id(p) not in encoder_ids and p.requires_grad],
               "lr_scale": 1.0}]
    optimizer = torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, curve, trained_s = 0, [], 0.0
    rng = np.random.default_rng([cfg.seed, rank, step])  # each rank sees other samples
    if resume:
        check_resumable(cfg, resumed, resume)
        _load_weights(model, resumed, resume)
        model.layout_prior = checkpoint_layout_prior(resumed, resume)
        model.recommended_gate = checkpoint_recommended_gate(resumed, resume)
        optimizer.load_state_dict(resumed["extra"]["optimizer"])
        step = int(resumed["extra"]["step"])
        curve = list(resumed["extra"].get("curve", []))
        trained_s = float(resumed["extra"].get("training_wall_time_s", 0.0))
        state = resumed["extra"].get("rng_state")
        if state is not None and not distributed:  # the same data order and augmentations as an uninterrupted run
            rng.bit_generator.state = state["numpy"]
            torch.set_rng_state(state["torch"])
        else:
            rng = np.random.default_rng([cfg.seed, rank, step])  # an older file: the schedule continues, the draws fresh
    net = model
    if distributed:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model)
    samples = CachedSamples([build_dataset(spec) for spec in cfg.data],
                            [float(spec.get("weight", 1.0)) for spec in cfg.data],
                            label_real_sky if cfg.real_sky else None)
    if rank == 0 and not resume:
        # the run's own real frames give its layout prior; a run without LiDAR frames (a camera-only adaptation)
        # keeps its init's. The init's recommended σ/D gate carries over (bench/model_card.py --gate re-derives it)
        model.layout_prior = _layout_prior(samples) or (checkpoint_layout_prior(init, cfg.init) if init else None)
        model.recommended_gate = checkpoint_recommended_gate(init, cfg.init) if init else None
    bank = object_bank(samples) if cfg.copy_paste is not None else None
    view_synthesis = cfg.view_synthesis_config()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    validation = [(spec.get("name") or spec_name(spec), build_dataset({k: v for k, v in spec.items() if k != "name"}))
                  for spec in cfg.validation] if rank == 0 else []
    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, unit="step", dynamic_ncols=True)
    training_mode(model, cfg)
    path = out / "last.pt"
    started = time.monotonic()
    logged: dict[str, float] = {}
    last = cfg.steps if stop_at_step is None else min(cfg.steps, int(stop_at_step))
    while step < last:
        for group in optimizer.param_groups:
            group["lr"] = group["lr_scale"] * cosine_lr(step, cfg.steps, cfg.lr, cfg.lr_end)
        optimizer.zero_grad(set_to_none=True)
        logged: dict[str, float] = {}
        for _ in range(cfg.accumulate):
            batch = micro_batch(samples, cfg, rng, bank)
            out_1 = net(batch.images, batch.cameras)
            out_2 = None
            if cfg.loss_weights.get("con", 0.0) > 0:  # the stop-gradient view (no DDP sync needed)
                with torch.no_grad():
                    out_2 = model(batch.second_images, batch.second_cameras)
            gt, cam_1 = batch.gt, batch.cameras
            mask = torch.isfinite(gt) & (gt > 1e-3) & (gt < 80.0)
            heights = geometry.height_map(gt, cam_1)
            ground_depth = geometry.ground_depth_map(cam_1, gt.shape[-2], gt.shape[-1]) \
                if max(cfg.loss_weights.get("ground", 0.0), cfg.loss_weights.get("ground_fused", 0.0)) > 0 else None
            loss, parts = total_loss(out_1, out_2, gt, mask, batch.grid, batch.overlap, cfg.loss_weights, batch.sky,
                                     cfg.sky_depth_m, heights >= cfg.obstacle_height_m,
                                     heights.abs() <= cfg.ground_band_m, ground_depth)
            if batch.video:
                video_loss, video_parts = video_losses(out_1, batch.video, cfg.loss_weights, view_synthesis)
                loss = loss + video_loss
                parts.update(video_parts)
            (loss / cfg.accumulate).backward()
            for k, v in parts.items():
                logged[k] = logged.get(k, 0.0) + v / cfg.accumulate
        optimizer.step()
        step += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix({k: f"{v:.3f}" for k, v in logged.items()})
        if stop_after_s is not None and time.monotonic() - started >= stop_after_s:
            last = step
        if on_evaluation is not None and rank == 0 and (step % max(1, evaluate_every) == 0 or step == last):
            keep_going = on_evaluation(step, model)
            training_mode(model, cfg)
            if not keep_going:
                last = step
        if rank == 0 and validation and (step % cfg.validate_every == 0 or step == cfg.steps):
            curve.append(validate(model, validation, cfg, step))
            with (out / "curve.jsonl").open("a") as log:
                log.write(json.dumps(curve[-1]) + "\n")
        if rank == 0 and (step % cfg.checkpoint_every == 0 or step in (cfg.steps, last)):
            optimizer_state = optimizer.state_dict()
            compact = cfg.state_precision == "compact"
            save_checkpoint(path, model, half=compact, extra={
                "step": step, "optimizer": compact_optimizer_state(optimizer_state) if compact else optimizer_state,
                "rng_state": {"numpy": rng.bit_generator.state, "torch": torch.get_rng_state()},
                "training_wall_time_s": trained_s + time.monotonic() - started, "curve": curve,
                "train_config": _plain(asdict(cfg))})
        if rank == 0 and cfg.keep_every and step % cfg.keep_every == 0:
            save_checkpoint(out / f"step{step:06d}.pt", model, half=True,
                            extra={"step": step, "train_config": _plain(asdict(cfg))})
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


def video_losses(outputs: dict[str, torch.Tensor], video: list, weights: dict[str, float],
                 config: ViewSynthesisConfig = ViewSynthesisConfig()) -> tuple[torch.Tensor, dict[str, float]]:
    """The view-synthesis terms of the batch elements with video sources: ``photo`` (the photometric loss of the
    fused depth and of each cue, averaged: each cue learns to explain the neighbours on its own) and ``smooth``
    (edge-aware smoothness of the fused depth)."""
    photo, smooth, count = 0.0, 0.0, 0
    for target in video:
        i = target.index
        # one auto-mask reference for all cues
        still = still_errors(target.image, target.camera, target.sources, config.ssim_weight) if config.automask else None
        terms = [view_synthesis_loss(outputs[name][i:i + 1], target.image, target.camera, target.sources,
                                     target.keep, still=still, config=config)[0]
                 for name in ("depth", "depth_focal", "depth_vertical") if torch.isfinite(outputs[name][i]).all()]
        photo = photo + sum(terms) / max(len(terms), 1)
        smooth = smooth + smoothness_loss(outputs["depth"][i:i + 1], target.image)
        count += 1
    photo, smooth = photo / count, smooth / count
    total = weights.get("photo", 0.0) * photo + weights.get("smooth", 0.0) * smooth
    return total, {"photo": float(photo.detach()), "smooth": float(smooth.detach())}


def compact_optimizer_state(state: dict[str, Any]) -> dict[str, Any]:
    """AdamW's moments in bfloat16 (float32's range: a second moment below fp16's smallest value would come back as
    0 and blow up the step); ``load_state_dict`` casts them back to the parameters' float32."""
    return {**state, "state": {k: {name: (v.to(torch.bfloat16) if name.startswith("exp_avg") else v)
                                   for name, v in entry.items()} for k, entry in state["state"].items()}}


#: config fields a resumed run may change: where it writes, how often (and what it keeps), its thread count, and its
#: length (a longer
#: ``steps`` stretches the cosine schedule from the resumed step on)
RESUMABLE_CHANGES = ("out_dir", "checkpoint_every", "keep_every", "threads", "validate_every", "steps")


def check_resumable(cfg: TrainConfig, data: dict[str, Any], path: str | Path) -> None:
    """A resumed run must be the run it continues: refuse a config that differs from the checkpoint's beyond
    :data:`RESUMABLE_CHANGES`, naming the fields."""
    recorded = (data.get("extra") or {}).get("train_config")
    if "step" not in (data.get("extra") or {}) or "optimizer" not in data["extra"]:
        raise ValueError(f"{path}: not a training state (no step and optimizer): use it as init, not resume")
    if recorded is None:
        return
    now, defaults = _plain(asdict(cfg)), _plain(asdict(TrainConfig()))
    # a field added since the run started is the run's as long as it keeps its default
    recorded = {**{k: v for k, v in defaults.items() if k not in recorded}, **recorded}
    differing = sorted(k for k in set(now) | set(recorded) if k not in RESUMABLE_CHANGES and now.get(k) != recorded.get(k))
    if differing:
        raise ValueError(f"{path}: this config differs from the run it resumes in {', '.join(differing)}; resume with "
                         "the run's own config (gvdepth train --resume PATH alone uses it)")


def validate(model: GVDepthModel, validation: list, cfg: TrainConfig, step: int) -> dict[str, Any]:
    """A point of the learning curve: fused A.Rel, overall and per region, on each validation set at the run's
    inference height (the model in eval mode, then back in training mode; no random state is touched)."""
    from ..evaluation.evaluate import evaluate
    from ..inference.predictor import Predictor
    from ..evaluation.scoring import REGIONS

    threads = torch.get_num_threads()
    model.eval()
    point: dict[str, Any] = {"step": step}
    try:
        predictor = Predictor(model, threads=cfg.threads, inference_height=cfg.band().inference_height, warn=lambda _: None)
        for name, dataset in validation:
            summary, _ = evaluate(predictor, dataset)
            fused = summary["metrics"].get("fused", {})
            regions = summary.get("regions") or {}
            video = summary.get("video") or {}  # sets with ego-motion: the photometric error (above the LiDAR) and TAE
            point[name] = {"abs_rel": fused.get("abs_rel"), "delta1": fused.get("a1"),
                           **{region: (regions.get(region) or {}).get("fused", {}).get("abs_rel") for region in REGIONS},
                           **{k: video[k] for k in ("photometric_above_lidar", "tae") if k in video}}
    finally:
        training_mode(model, cfg)
        torch.set_num_threads(threads)
    return point


def _layout_prior(samples: CachedSamples):
    """The layout prior of the run's recorded frames (the baseline its checkpoints are scored against), from the
    samples already loaded for training; None for a run on synthetic frames alone."""
    from ..inference.layout_prior import LayoutPrior

    real = [i for i, (dataset, _) in enumerate(samples.index) if dataset.format_name != "synthetic"]
    try:
        return LayoutPrior.fit(samples[i] for i in real) if real else None
    except ValueError:  # recorded frames without depth (camera only)
        return None


def freeze_all_but(model: GVDepthModel, modules: list[str]) -> None:
    """Only the named top-level modules' weights train (``train_only``)."""
    names = {name for name, _ in model.named_children()}
    unknown = [m for m in modules if m not in names or getattr(model, m) is None]
    if unknown:
        raise ValueError(f"train_only: the model has no {unknown}; its modules: {sorted(n for n in names if getattr(model, n) is not None)}")
    for name, parameter in model.named_parameters():
        parameter.requires_grad_(name.split(".", 1)[0] in modules)


def training_mode(model: GVDepthModel, cfg: TrainConfig) -> None:
    """Training mode for what trains: with ``train_only`` the frozen modules stay in eval mode, so that their
    BatchNorm statistics are the trained model's."""
    if not cfg.train_only:
        model.train()
        return
    model.eval()
    for name in cfg.train_only:
        getattr(model, name).train()


def _load_weights(model: GVDepthModel, data: dict[str, Any], path: str | Path) -> None:
    """The checkpoint's weights into the model; a ground head the checkpoint lacks (one being added) starts fresh."""
    state = float_state(data)
    adding_head = model.ground_head is not None and not any(k.startswith("ground_head.") for k in state)
    try:
        missing, unexpected = model.load_state_dict(state, strict=not adding_head)
    except RuntimeError as err:
        raise ValueError(f"{path}: its weights do not fit the configured model: {err}") from err
    wrong = [k for k in missing if not k.startswith("ground_head.")] + list(unexpected)
    if wrong:
        raise ValueError(f"{path}: its weights do not fit the configured model: {', '.join(wrong)}")


def _plain(value: Any) -> Any:
    """Config values as plain lists/dicts/scalars (torch.load(weights_only=True) reads those back)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value

"""Checkpoint weight averaging (the SWA idea, Izmailov et al. 2018, applied after the fact): the uniform mean of the
weights of several checkpoints of one run. A run at a small batch moves 0.01-0.05 A.Rel between checkpoints 100
steps apart; the mean of its last few sits nearer the middle of that wander than any one of them."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..inference.checkpoint import (CheckpointError, checkpoint_layout_prior, checkpoint_model_config, checkpoint_recommended_gate, float_state, read_checkpoint, resolution_band, save_checkpoint)
from ..model import GVDepthModel, ModelConfig


def average_checkpoints(paths: list[str | Path]) -> tuple[GVDepthModel, dict[str, Any]]:
    """The model whose floating-point weights and BatchNorm statistics are the mean of ``paths``' (in float64, then
    float32), and the ``extra`` to save with it: what it averages (each file's name and step) and the newest
    file's training config (the recipe :func:`~gvdepth_core.training.data.training_frames` calibrates from).

    Integer buffers (BatchNorm's batch counts) come from the newest checkpoint (the one of the highest step, else
    the last given); its resolution band, layout prior and σ/D gate too. Checkpoints of different architectures are
    refused (:class:`CheckpointError`, naming the first that differs): their weights do not correspond."""
    if len(paths) < 2:
        raise ValueError(f"averaging needs at least two checkpoints, got {len(paths)}")
    read = [(Path(p), read_checkpoint(p)) for p in paths]
    steps = [(data.get("extra") or {}).get("step") for _, data in read]
    newest = max(range(len(read)), key=lambda i: (steps[i] if steps[i] is not None else -1, i))
    config = checkpoint_model_config(read[newest][1])
    states = []
    for path, data in read:
        if checkpoint_model_config(data) != config:
            raise CheckpointError(f"{path}: another architecture than {read[newest][0]} "
                                  "(only checkpoints of one run can be averaged)")
        states.append(float_state(data))
    mean: dict[str, torch.Tensor] = {}
    for name, newest_value in states[newest].items():
        if newest_value.is_floating_point():
            total = sum(state[name].double() for state in states)
            mean[name] = (total / len(states)).float()
        else:
            mean[name] = newest_value.clone()
    model = GVDepthModel(ModelConfig.from_dict(config))
    model.load_state_dict(mean, strict=True)
    data = read[newest][1]
    model.resolution = resolution_band(data)
    model.layout_prior = checkpoint_layout_prior(data, read[newest][0])
    model.recommended_gate = checkpoint_recommended_gate(data, read[newest][0])
    extra: dict[str, Any] = {"averaged_from": [{"file": path.name, "step": step} for (path, _), step in zip(read, steps)]}
    recipe = (data.get("extra") or {}).get("train_config")
    if recipe is not None:
        extra["train_config"] = recipe
    return model.eval(), extra


def write_average(paths: list[str | Path], out: str | Path, *, half: bool = True) -> Path:
    """:func:`average_checkpoints` of ``paths`` written to ``out`` (fp16 weights unless ``half`` is False). The file
    is a model, not a training state: it has no optimizer, so ``train --resume`` refuses it and ``--init`` takes it."""
    model, extra = average_checkpoints(paths)
    return save_checkpoint(out, model, half=half, extra=extra)

"""Function-preserving widening: start a wider decoder and cue UNets from a narrower model's weights.

A trained model is the cheapest start for a wider one, but fresh decoder and heads cost the thousands of steps the
narrow model already took. Here every narrow weight goes to the same place in the wide model, each new channel keeps
its fresh incoming weights, and every weight that *reads* a new channel is zero (Net2Net-style, Chen et al. 2016).
The wide model then computes exactly what the narrow one did, and training moves it from there: a new channel's
outgoing weights see its activations from the first step, so they leave zero at once.

Only the decoder and cue-UNet widths may grow; the encoder, the representation and everything else must match.

:func:`narrowed` is the inverse: a narrower model keeps the leading channels of a widened one (for a model just
widened, exactly the narrow model again; after training, what its narrow lineage became, a warm start for pruning
the widened layers back).
"""
from __future__ import annotations

import torch
from torch import Tensor

from .network import ModelConfig

# (narrow, wide) channel counts of a conv's input segments, in concatenation order
Segments = list[tuple[int, int]]
# must match; a different vertical_row is allowed (train resets the row channel after widening)
_ARCHITECTURE_FIELDS = ("representation", "backbone", "tiny_width", "ground_embedding")


def check_widening(narrow: ModelConfig, wide: ModelConfig) -> None:
    """Raise ValueError unless ``wide`` is ``narrow`` with equal or wider decoder and cue-UNet widths."""
    for name in _ARCHITECTURE_FIELDS:
        if getattr(narrow, name) != getattr(wide, name):
            raise ValueError(f"cannot widen: {name} differs ({getattr(narrow, name)!r} -> {getattr(wide, name)!r})")
    for name in ("decoder_channels", "unet_channels"):
        a, b = getattr(narrow, name), getattr(wide, name)
        if any(w < n for n, w in zip(a, b)):
            raise ValueError(f"cannot widen: {name} {list(b)} is narrower than the initial model's {list(a)} somewhere")


def is_wider(config: ModelConfig, than: ModelConfig) -> bool:
    """Whether ``config``'s decoder and cue-UNet widths are each at least ``than``'s."""
    return all(w >= n for name in ("decoder_channels", "unet_channels")
               for n, w in zip(getattr(than, name), getattr(config, name)))


def needs_widening(narrow: ModelConfig, wide: ModelConfig) -> bool:
    return (narrow.decoder_channels, narrow.unet_channels) != (wide.decoder_channels, wide.unet_channels)


def widen_state(narrow_state: dict[str, Tensor], narrow: ModelConfig, wide_state: dict[str, Tensor],
                wide: ModelConfig, encoder_channels: list[int]) -> dict[str, Tensor]:
    """The wide model's state dict: ``narrow_state`` embedded in ``wide_state`` (the wide model's fresh weights).

    ``encoder_channels`` are the encoder's output widths at strides 2-32 (the same for both models)."""
    check_widening(narrow, wide)
    return _transfer(narrow_state, wide_state, _plan(narrow, wide, encoder_channels), _embed, "widen")


def _transfer(source: dict[str, Tensor], fresh_state: dict[str, Tensor], plan: dict[str, Segments], move,
              verb: str) -> dict[str, Tensor]:
    """``fresh_state``'s keys filled from ``source``: width-dependent tensors through ``move(old, fresh, segments)``
    (segments None for per-channel tensors), every other tensor copied, of the same shape."""
    out: dict[str, Tensor] = {}
    for key, fresh in fresh_state.items():
        old = source.get(key)
        if old is None:
            raise ValueError(f"cannot {verb}: the initial model has no {key}")
        module = key.rpartition(".")[0]
        if module in plan and fresh.ndim > 0:
            out[key] = move(old, fresh, plan[module] if fresh.ndim == 4 else None)
        elif old.shape != fresh.shape:
            raise ValueError(f"cannot {verb}: {key} is {tuple(old.shape)} here, {tuple(fresh.shape)} in the new model")
        else:
            out[key] = old.clone()
    return out


def _embed(old: Tensor, fresh: Tensor, inputs: Segments | None) -> Tensor:
    """Copy ``old`` into the leading output channels of ``fresh``; for a conv weight also map its input segments
    and zero the columns that read new channels (the rows of new output channels keep their fresh values)."""
    new = fresh.clone()
    n_out = old.shape[0]
    if inputs is None:  # BatchNorm parameters and buffers, conv biases: per output channel
        new[:n_out] = old
        return new
    new[:n_out] = 0.0
    start_old = start_new = 0
    for n, w in inputs:
        new[:n_out, start_new:start_new + n] = old[:, start_old:start_old + n]
        start_old, start_new = start_old + n, start_new + w
    return new


def _plan(narrow: ModelConfig, wide: ModelConfig, encoder_channels: list[int]) -> dict[str, Segments]:
    """Module name -> the input segments of its conv, for every conv and BatchNorm whose shape depends on a width
    (a BatchNorm's entry is empty: it only has output channels)."""
    plan: dict[str, Segments] = {}

    def conv_bn(name: str, inputs: Segments) -> None:
        plan[f"{name}.0"] = inputs
        plan[f"{name}.1"] = []

    embed = 2 if narrow.ground_embedding else 0
    skips = encoder_channels[-2::-1]
    previous = (encoder_channels[-1], encoder_channels[-1])
    for i, (n, w) in enumerate(zip(narrow.decoder_channels, wide.decoder_channels)):
        conv_bn(f"decoder.laterals.{i}", [(skips[i] + embed, skips[i] + embed)])
        conv_bn(f"decoder.blocks.{i}", [previous, (n, w)])
        previous = (n, w)
    unet = list(zip(narrow.unet_channels, wide.unet_channels))
    for branch in ("focal_branch", "vertical_branch", "residual_branch"):
        conv_bn(f"{branch}.inp", [previous])
        for j in range(len(unet) - 1):
            conv_bn(f"{branch}.down.{j}", [unet[j]])
        # up k reads [the upsampled coarser stage b, the skip a] (CueUNet's order: strides 8, 4, 2)
        for k, (a, b) in enumerate(zip(unet[-2::-1], unet[:0:-1])):
            conv_bn(f"{branch}.up.{k}", [b, a])
        plan[f"{branch}.head"] = [unet[0]]
    return plan


def widened(narrow_state: dict[str, Tensor], narrow: ModelConfig, model: torch.nn.Module) -> dict[str, Tensor]:
    """The state dict that makes ``model`` (built with the wide config) compute what the narrow weights did."""
    return widen_state(narrow_state, narrow, model.state_dict(), model.config, list(model.encoder.channels))


def narrow_state(wide_state: dict[str, Tensor], wide: ModelConfig, narrow_fresh: dict[str, Tensor],
                 narrow: ModelConfig, encoder_channels: list[int]) -> dict[str, Tensor]:
    """The narrow model's state dict from a wide one: each width-dependent tensor keeps its leading output channels
    and, for a conv, the leading channels of each input segment (where :func:`widen_state` put the narrow ones)."""
    check_widening(narrow, wide)
    return _transfer(wide_state, narrow_fresh, _plan(narrow, wide, encoder_channels), _leading, "narrow")


def _leading(old: Tensor, fresh: Tensor, inputs: Segments | None) -> Tensor:
    """The leading output channels of ``old`` and, for a conv weight, the leading channels of each input segment."""
    kept = old[:fresh.shape[0]]
    if inputs is not None:
        starts = [0]
        for _, w in inputs[:-1]:
            starts.append(starts[-1] + w)
        kept = torch.cat([kept[:, start:start + n] for start, (n, _) in zip(starts, inputs)], dim=1)
    return kept.clone()


def narrowed(wide_state: dict[str, Tensor], wide: ModelConfig, model: torch.nn.Module) -> dict[str, Tensor]:
    """The state dict that starts ``model`` (built with the narrow config) from the wide weights' leading channels."""
    return narrow_state(wide_state, wide, model.state_dict(), model.config, list(model.encoder.channels))

"""Self-describing checkpoints: the model config and format version travel inside the file."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from typing import TYPE_CHECKING

from .. import __version__
from .resolution import ResolutionBand

if TYPE_CHECKING:  # torch and the model load on first use: the cached-graph inference path needs neither
    from ..model import GVDepthModel

FORMAT = "gvdepth-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, not ours, of another format version, or of another architecture."""


#: Stated fallback for checkpoints that predate the band: the demo model's training band, 64-96 rows, run at 96.
LEGACY_BAND = (64, 96)


def resolution_band(data: dict[str, Any]) -> ResolutionBand:
    """The band a checkpoint records; for an older file, its training config's ``height_range`` (run at its top),
    else :data:`LEGACY_BAND`."""
    band = data.get("resolution")
    if band:
        return ResolutionBand(tuple(band["train_heights"]), band["inference_height"])
    heights = (data.get("extra") or {}).get("train_config", {}).get("height_range")
    if heights:
        return ResolutionBand(tuple(heights), int(heights[1]), "train_config.height_range")
    return ResolutionBand(LEGACY_BAND, LEGACY_BAND[1], "legacy default")


#: Model-config values of checkpoints written before the field existed (the config's default has changed since).
_LEGACY_CONFIG = {"vertical_row": "absolute"}


def save_checkpoint(path: str | Path, model: GVDepthModel, *, half: bool = False,
                    extra: dict[str, Any] | None = None, resolution: ResolutionBand | None = None) -> Path:
    """Write ``model`` with its config and resolution band (``resolution``, else the model's own).
    ``half`` stores float weights as fp16 (for the bundled model); ``extra`` holds training state (optimizer,
    step, ...) and metadata."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in model.state_dict().items()}
    band = resolution or model.resolution
    prior = model.layout_prior
    gate = model.recommended_gate
    torch.save({"format": FORMAT, "format_version": FORMAT_VERSION, "gvdepth_version": __version__,
                "config": model.config.to_dict(), "state_dict": state, "extra": extra or {},
                **({"resolution": band.to_dict()} if band else {}),
                **({"layout_prior": prior.to_dict()} if prior is not None else {}),
                **({"recommended_gate": float(gate)} if gate else {})}, path)
    return path


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint's contents, validated for format and version (weights not yet applied)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a corrupt or foreign file
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from err
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a GVDepth checkpoint (no '{FORMAT}' header)")
    if data.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format version {data.get('format_version')}, "
                              f"this GVDepth ({__version__}) reads version {FORMAT_VERSION}")
    return data


def load_checkpoint(path: str | Path, *, expect: dict[str, Any] | None = None) -> GVDepthModel:
    """Build the model the checkpoint describes and load its weights, in eval mode, float32.

    ``expect`` optionally names config values the caller needs (e.g. ``{"representation": "fusion"}``);
    a mismatch, or weights that do not fit the described architecture, raise :class:`CheckpointError`.
    """
    from ..model import GVDepthModel, ModelConfig

    data = read_checkpoint(path)
    try:
        config = ModelConfig.from_dict(checkpoint_model_config(data))
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: invalid model config: {err}") from err
    for key, value in (expect or {}).items():
        if getattr(config, key) != value:
            raise CheckpointError(f"{path}: checkpoint has {key}={getattr(config, key)!r}, expected {value!r}")
    model = GVDepthModel(config)
    state = float_state(data)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as err:  # missing, unexpected or mis-shaped weights
        raise CheckpointError(f"{path}: weights do not match the architecture in its config: {err}") from err
    model.resolution = resolution_band(data)
    model.layout_prior = checkpoint_layout_prior(data, path)
    model.recommended_gate = checkpoint_recommended_gate(data, path)
    return model.eval()


def float_state(data: dict[str, Any]) -> dict[str, Any]:
    """The read checkpoint's weights as float32 (the bundled file stores fp16)."""
    return {k: v.float() if v.is_floating_point() else v for k, v in data["state_dict"].items()}


def checkpoint_recommended_gate(data: dict[str, Any], path: str | Path = "checkpoint") -> float | None:
    """The σ/D gate the checkpoint recommends (None where it records none)."""
    gate = data.get("recommended_gate")
    if gate is None:
        return None
    if not isinstance(gate, (int, float)) or not gate > 0:
        raise CheckpointError(f"{path}: recommended_gate must be a positive σ/D, got {gate!r}")
    return float(gate)


def checkpoint_layout_prior(data: dict[str, Any], path: str | Path = "checkpoint"):
    """The read checkpoint's :class:`~gvdepth_core.inference.layout_prior.LayoutPrior`, None where it records none."""
    if not data.get("layout_prior"):
        return None
    from .layout_prior import LayoutPrior

    try:
        return LayoutPrior.from_dict(data["layout_prior"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: invalid layout prior: {err}") from err


def checkpoint_model_config(data: dict[str, Any]) -> dict[str, Any]:
    """The model section of a read checkpoint, with the values older files imply and no encoder download."""
    return {**_LEGACY_CONFIG, **data["config"], "encoder_weights": None}


#: The bundled model (its card: models/MODEL_CARD.md).
BUNDLED_CHECKPOINT = Path(__file__).resolve().parents[1] / "models" / "gvdepth_lite0_kitti.pt"


def bundled_checkpoint() -> Path | None:
    """The bundled trained model, or None while the package ships none."""
    return BUNDLED_CHECKPOINT if BUNDLED_CHECKPOINT.is_file() else None

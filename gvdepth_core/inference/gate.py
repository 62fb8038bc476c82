"""The σ/D gate: where the fused depth's relative uncertainty exceeds a threshold, the node publishes no depth.

Its settings (the node's ``points_max_relative_uncertainty`` and ``depth_max_relative_uncertainty``, the CLI's
flags of those names) are -1, the model's recommended gate (a checkpoint may record one, set from its accuracy
tables when it is bundled), 0, off, or a positive σ/D. Light to import: the settings module validates with it.
"""
from __future__ import annotations

#: A σ/D gate setting (the node's points/depth_max_relative_uncertainty, the CLI's flags) that means "the model's
#: recommended gate": the value its checkpoint records, or ungated where it records none.
MODEL_GATE = -1.0


def applied_gate(setting: float, recommended: float | None) -> float:
    """The σ/D gate a setting applies: :data:`MODEL_GATE` the model's ``recommended`` one (0, ungated, where it has
    none), 0 ungated, else the setting itself."""
    if setting == MODEL_GATE:
        return float(recommended or 0.0)
    if setting < 0:
        raise ValueError(f"a σ/D gate is -1 (the model's), 0 (off) or positive, got {setting}")
    return float(setting)

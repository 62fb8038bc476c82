"""Configs are data: dataclasses built from YAML/dict sections, with unknown keys named once, at load."""
from __future__ import annotations

from dataclasses import fields
from typing import Any, TypeVar

T = TypeVar("T")


def from_section(cls: type[T], data: dict[str, Any], section: str) -> T:
    """``cls(**data)``, raising ValueError that names every key ``cls`` does not know."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown {section} keys: {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    return cls(**data)

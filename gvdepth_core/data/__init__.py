"""Dataset readers, one class per format on :class:`~gvdepth_core.data.base.DepthDataset`, and the one registry
of them that training configs (``format:``) and the CLI (``FORMAT:PATH``) both read."""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from .base import DepthDataset

#: Readers registered from outside the core (the bag reader, from gvdepth_ros: the core does not import ROS code).
EXTRA_FORMATS: dict[str, Callable[..., DepthDataset]] = {}


def dataset_formats() -> dict[str, Callable[..., DepthDataset]]:
    """Every reader by its format name (``format_name``); each takes its path as the first argument."""
    from .ddad import DDADScene
    from .folder import DepthFolder, KittiDepth
    from .kitti import KittiObject, KittiRaw
    from .kitti360 import Kitti360
    from .synthetic import SyntheticWorld

    readers = (SyntheticWorld, KittiObject, KittiRaw, Kitti360, KittiDepth, DepthFolder, DDADScene)
    return {**{cls.format_name: cls for cls in readers}, **EXTRA_FORMATS}


def recognise_folder(folder) -> tuple[Callable[..., DepthDataset], Path] | None:
    """The reader whose layout ``folder`` has (each reader's ``recognise``, in registry order) and the path to open
    it with; None when none recognises it."""
    for cls in dataset_formats().values():
        recognise = getattr(cls, "recognise", None)  # registered extras may be plain callables
        root = recognise(Path(folder)) if recognise is not None else None
        if root is not None:
            return cls, root
    return None


def open_format(fmt: str, *args, **kwargs) -> DepthDataset:
    """``dataset_formats()[fmt](*args, **kwargs)``, naming the known formats when ``fmt`` is not one."""
    formats = dataset_formats()
    if fmt not in formats:
        raise ValueError(f"unknown data format {fmt!r}; formats: {', '.join(formats)}")
    return formats[fmt](*args, **kwargs)

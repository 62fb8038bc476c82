"""What the tools' source arguments name: bags, datasets (FORMAT:PATH or a recognised folder), folders of bags
and globs. One place, so that replay, evaluate, calibrate, convert and training configs read sources alike."""
from __future__ import annotations

import glob
from collections.abc import Iterable
from pathlib import Path

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def data_format_names() -> list[str]:
    """The registry's format names, with the bag reader that the CLI always registers."""
    from gvdepth_core.data import dataset_formats

    return [*dataset_formats(), *(["bag"] if "bag" not in dataset_formats() else [])]


def is_bag(path: Path) -> bool:
    """A rosbag1 file, a bare MCAP, or a rosbag2 folder (or one of its storage files)."""
    return (path.is_file() and path.suffix in BAG_SUFFIXES) or (path / "metadata.yaml").is_file()


def _bags_under(folder: Path) -> list[Path]:
    """Bags inside ``folder``, in name order; a rosbag2 folder is one bag (its storage files are not more)."""
    if is_bag(folder):
        return [folder]
    found = []
    for child in sorted(folder.iterdir()):
        if child.is_dir():
            found += _bags_under(child)
        elif child.suffix in (".bag", ".mcap"):  # .db3 files only ever live in rosbag2 folders
            found.append(child)
    return found


def _is_dataset_folder(folder: Path) -> bool:
    from gvdepth_core.data import recognise_folder

    return recognise_folder(folder) is not None


def expand_sources(items: Iterable[str], bags_only: bool = False) -> list[str]:
    """Sources, in the order given: a glob becomes its matches (sorted), a folder that is neither a bag nor a
    recognised dataset the bags inside it; FORMAT:PATH and anything else stay as given (and fail, with their
    reason, when opened). Duplicates are dropped."""
    out: list[str] = []
    for item in items:
        matches = sorted(glob.glob(item)) if any(c in item for c in "*?[") and not Path(item).exists() else [item]
        if not matches:
            raise FileNotFoundError(f"{item} matches no file")
        for match in matches:
            path = Path(match)
            if path.is_dir() and not is_bag(path) and (bags_only or not _is_dataset_folder(path)):
                bags = _bags_under(path)
                if not bags:
                    raise FileNotFoundError(f"{match} holds no bag" + ("" if bags_only else " and is no dataset folder"))
                out += [str(b) for b in bags]
            else:
                out.append(match)
    return list(dict.fromkeys(out))


def bag_path(source: str) -> str | None:
    """The bag a source names (``bag:PATH`` or a bag path), else None."""
    fmt, sep, path = source.partition(":")
    if sep and fmt == "bag":
        return path
    return source if is_bag(Path(source)) else None


def open_dataset(source: str, params: dict | None = None, span: tuple[int, int] | None = None, lidar: bool = True,
                 odom_topic: str | None = None, right: bool = False):
    """``FORMAT:PATH``, or a bag or a folder whose layout is recognised (KITTI object, KITTI raw, DGP scene).

    ``params`` (node parameter values, :func:`~gvdepth_ros.settings.camera_values`) give a bag's camera_height,
    camera_pitch and use_projection_matrix (the node's defaults where missing); the datasets carry their own.
    ``span``: a bag's receive-time shard. ``lidar=False``: a bag's camera only (its ego-motion from ``odom_topic``,
    else ``/tf``). ``right``: a dataset's right camera as ``Sample.right`` (KITTI raw's image_03).
    """
    from gvdepth_core.data import dataset_formats, recognise_folder

    readers = {k: v for k, v in dataset_formats().items() if k not in ("synthetic", "bag")}
    fmt, sep, path = source.partition(":")
    if sep and fmt == "synthetic":  # synthetic:PRESET[:COUNT], with a LiDAR-like scan and /odom
        from gvdepth_core.data.synthetic import SyntheticWorld

        preset, _, count = path.partition(":")
        return SyntheticWorld(preset, int(count or 20), lidar=True, pitch_oscillation_deg=0.5)
    bag = bag_path(source)
    if bag is not None:
        from .bags.frames import BagSamples
        from .settings import NodeSettings, camera_values

        camera = {**camera_values(NodeSettings()), **(params or {})}
        return BagSamples(bag, height_m=float(camera["camera_height"]), pitch_rad=float(camera["camera_pitch"]),
                          use_projection=bool(camera["use_projection_matrix"]),
                          rectified_input=bool(camera.get("rectified_input", False)), span=span,
                          ground_frame=str(camera.get("ground_frame") or ""), lidar=lidar, odom_topic=odom_topic)
    def opened(reader, root):
        import inspect

        if right and "right" not in inspect.signature(reader).parameters:
            raise ValueError(f"{source}: a {reader.format_name} dataset has no right camera (KITTI raw has: image_03)")
        return reader(root, right=True) if right else reader(root)
    if sep and fmt in readers:
        return opened(readers[fmt], path)
    found = recognise_folder(source) if Path(source).is_dir() else None
    if found is not None:
        return opened(*found)
    raise ValueError(f"cannot tell the format of {source}; use FORMAT:PATH with FORMAT one of "
                     f"{', '.join(data_format_names())}")


def frame_range(dataset, frames: str | None):
    """``--frames FIRST:LAST`` (inclusive, in time order) of a dataset, so that tools see the same split training does."""
    if not frames:
        return dataset
    from gvdepth_core.data.base import FrameRange, parse_frame_range

    try:
        return FrameRange(dataset, *parse_frame_range(frames))
    except ValueError as err:
        raise ValueError(f"--frames {frames}: {err}") from err

"""Shared fixtures. Real data is read by path from ../shared/data and skipped when absent."""
from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("GVDEPTH_SHARED_DATA", REPO.parent / "shared" / "data"))
KITTI_OBJECT = SHARED_DATA / "kitti_object" / "training"
#: the city drive with OXTS ego-motion and object tracks (110 frames)
KITTI_CITY_DRIVE = SHARED_DATA / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0005_sync"

# Tests are single-threaded and must not reach the network.
torch.set_num_threads(1)
os.environ.setdefault("HF_HUB_OFFLINE", "1")
# exported ONNX graphs are cached in a folder of the run's own (node subprocesses inherit it), not ~/.cache
os.environ.setdefault("GVDEPTH_CACHE_DIR", tempfile.mkdtemp(prefix="gvdepth-cache-"))


def load_bench(name: str) -> ModuleType:
    """A script of bench/ as a module (bench/ is no package): on sys.path, for the scripts that import each other
    by name, and in sys.modules, for the dataclasses that look their module up."""
    if str(REPO / "bench") not in sys.path:
        sys.path.insert(0, str(REPO / "bench"))
    spec = importlib.util.spec_from_file_location(f"{name}_bench", REPO / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def smoke_config(folder: Path, data: str) -> Path:
    """A 2-step training config for a tiny model on ``data`` (a YAML flow list); it trains into folder/run."""
    config = folder / "smoke.yaml"
    config.write_text(f"""model: {{backbone: tiny, encoder_weights: null}}
data: {data}
height_range: [32, 40]
batch_size: 1
accumulate: 1
steps: 2
out_dir: {folder / 'run'}
""")
    return config


#: where :func:`road_with_a_car` puts the two road returns the LiDAR saw over the car (row, column)
HIDDEN_BEHIND_CAR = ((170, 58), (190, 61))


def road_with_a_car():
    """A constructed frame: a camera 1.65 m up (f 720, horizon at row 100: the road about 1188 m / (row - 100)),
    the sparse LiDAR depth of a flat road, a car's rear at 10 m on rows 160-219, columns 40-79, and the two road
    returns of :data:`HIDDEN_BEHIND_CAR` that project inside the car (the road behind it, 17 m and 13 m).
    Returns (camera, depth [240, 160])."""
    import numpy as np

    from gvdepth_core.geometry.formulas import Camera

    camera = Camera(fx=720.0, fy=720.0, cx=80.0, cy=100.0, width=160, height=240, height_m=1.65, pitch_rad=0.0)
    ground = camera.ground_depth(np.arange(240))
    depth = np.full((240, 160), np.nan)
    rows = np.arange(104, 240, 2)
    depth[rows, ::3] = ground[rows, None]
    depth[160:220, 40:80] = np.nan
    depth[160:220:2, 40:80:3] = 10.0
    for v, u in HIDDEN_BEHIND_CAR:
        depth[v, u] = ground[v]
    return camera, depth


def require_shared(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real-data test: {path} is absent (../shared/data is not beside this checkout)")
    return path


@pytest.fixture(scope="session")
def kitti_object() -> Path:
    return require_shared(KITTI_OBJECT)


@pytest.fixture(scope="session")
def kitti_city_drive() -> Path:
    return require_shared(KITTI_CITY_DRIVE)


@pytest.fixture(scope="session")
def tiny_model():
    from gvdepth_core.model import build_model

    torch.manual_seed(0)
    return build_model(backbone="tiny", encoder_weights=None).eval()


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory, tiny_model) -> Path:
    from gvdepth_core.inference.checkpoint import save_checkpoint

    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", tiny_model)

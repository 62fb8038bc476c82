"""Shared fixtures. Real data is read by path from ../shared/data and skipped when absent."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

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
    from gvdepth_core.checkpoint import save_checkpoint

    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", tiny_model)

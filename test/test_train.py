import math
import os
import socket

import numpy as np
import pytest
import torch

from gvdepth_core.augment import consistency_grid, random_view
from gvdepth_core.checkpoint import read_checkpoint
from gvdepth_core.data.synthetic import SyntheticWorld
from gvdepth_core.geometry import project_points
from gvdepth_core.losses import consistency_loss, silog_loss, uncertainty_l1_loss
from gvdepth_core.model import REPRESENTATIONS
from gvdepth_core.train import TrainConfig, cosine_lr, train


def config(tmp_path, **overrides):
    base = dict(model={"backbone": "tiny", "encoder_weights": None},
                data=[{"format": "synthetic", "preset": "kitti", "count": 3, "width": 96}],
                height_range=(32, 40), batch_size=1, accumulate=2, steps=2, checkpoint_every=1,
                out_dir=str(tmp_path / "run"))
    return TrainConfig.from_dict({**base, **overrides})


def test_silog_matches_the_formula_and_ignores_a_global_scale_only_through_lambda():
    gt = torch.tensor([[2.0, 4.0, 8.0]])
    pred = gt * torch.tensor([[1.1, 0.9, 1.2]])
    mask = torch.ones_like(gt, dtype=torch.bool)
    e = torch.log(pred) - torch.log(gt)
    expected = 10 * torch.sqrt(e.var(unbiased=False) + 0.15 * e.mean() ** 2)
    assert float(silog_loss(pred, gt, mask)) == pytest.approx(float(expected), rel=1e-4)
    scaled = silog_loss(gt * 2.0, gt, mask)  # a pure scale error: only the lambda term remains
    assert float(scaled) == pytest.approx(10 * math.sqrt(0.15) * math.log(2.0), rel=1e-3)


def test_uncertainty_loss_is_lowest_when_sigma_equals_the_error():
    gt = torch.full((1, 1, 4, 4), 10.0)
    mask = torch.ones_like(gt, dtype=torch.bool)
    nan = torch.full_like(gt, math.nan)

    def loss(sigma):
        return float(uncertainty_l1_loss({"depth_focal": gt + 2.0, "sigma_focal": torch.full_like(gt, sigma),
                                          "depth_vertical": nan, "sigma_vertical": nan}, gt, mask))
    assert loss(2.0) < loss(1.0) and loss(2.0) < loss(4.0)
    assert loss(2.0) == pytest.approx(1.0 + math.log(2.0), rel=1e-5)


def test_views_have_exact_intrinsics_and_consistency_is_zero_between_identical_views():
    sample = SyntheticWorld("kitti", 1, width=160)[0]
    rng = np.random.default_rng(0)
    view = random_view(sample, (40, 120), (0.5, 0.9), rng)
    point = np.array([[1.5, 0.8, 12.0]])
    u, v, _ = project_points(point, sample.camera)
    uv, vv = view.to_view(u, v)
    pu, pv, _ = project_points(point, view.camera)
    assert abs(pu[0] - uv[0]) < 1e-9 and abs(pv[0] - vv[0]) < 1e-9
    grid, overlap = consistency_grid(view, view)
    assert overlap.all()
    depth = torch.from_numpy(np.nan_to_num(view.depth, nan=50.0))[None, None]
    assert float(consistency_loss(depth, depth, grid, overlap)) < 1e-4
    other = random_view(sample, (40, 120), (0.5, 0.9), rng)
    grid, overlap = consistency_grid(view, other)
    assert 0 < overlap.float().mean() < 1.0 or overlap.all()


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_one_training_step_per_representation_lowers_nothing_to_nan(tmp_path, representation):
    result = train(config(tmp_path, model={"backbone": "tiny", "encoder_weights": None,
                                           "representation": representation}, steps=1), progress=False)
    assert result.step == 1 and result.checkpoint.is_file()
    assert all(math.isfinite(v) for v in result.last_losses.values()), result.last_losses
    assert {"silog", "unc", "con"} <= set(result.last_losses)


def test_resume_continues_from_the_saved_step_and_weights(tmp_path):
    first = train(config(tmp_path, steps=2), progress=False)
    saved = read_checkpoint(first.checkpoint)
    assert saved["extra"]["step"] == 2
    resumed = train(config(tmp_path, steps=3), resume=first.checkpoint, progress=False)
    assert resumed.step == 3
    assert read_checkpoint(resumed.checkpoint)["extra"]["step"] == 3
    changed = [k for k, v in resumed.model.state_dict().items()
               if v.is_floating_point() and not torch.equal(v, saved["state_dict"][k])]
    assert changed, "the resumed run trained on"


def test_config_names_unknown_keys():
    with pytest.raises(ValueError, match="unknown training config keys: stepz"):
        TrainConfig.from_dict({"stepz": 3})
    with pytest.raises(ValueError, match="unknown model config keys"):
        TrainConfig.from_dict({"model": {"depth": 3}})
    assert cosine_lr(0, 10, 1e-4, 1e-5) == pytest.approx(1e-4)
    assert cosine_lr(10, 10, 1e-4, 1e-5) == pytest.approx(1e-5)


def _ddp_worker(rank, world, port, cfg_dict, out):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    result = train(TrainConfig.from_dict(cfg_dict), progress=False)
    torch.save(result.model.state_dict(), f"{out}/rank{rank}.pt")


def test_ddp_on_cpu_keeps_the_weights_identical_across_ranks(tmp_path):
    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = config(tmp_path, steps=2)
    cfg_dict = {k: getattr(cfg, k) for k in ("model", "data", "height_range", "batch_size", "accumulate", "steps",
                                             "checkpoint_every", "out_dir")}
    mp.spawn(_ddp_worker, args=(2, port, cfg_dict, str(tmp_path)), nprocs=2, join=True)
    a, b = torch.load(tmp_path / "rank0.pt"), torch.load(tmp_path / "rank1.pt")
    initial = train(config(tmp_path / "init", steps=0), progress=False).model.state_dict()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert any(not torch.equal(a[k], initial[k]) for k in a if a[k].is_floating_point()), "the ranks trained"


@pytest.mark.slow
def test_cross_camera_benchmark_quick_mode_writes_its_table(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    run = subprocess.run([sys.executable, str(repo / "bench" / "cross_camera.py"), "--quick", "--threads", "1",
                          "--train-presets", "kitti", "--out", str(tmp_path)], capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "cross_camera_quick.json").read_text())
    assert {r["test"] for r in report["runs"]} == {"kitti", "ddad", "waymo", "argoverse", "drivingstereo"}
    assert {r["representation"] for r in report["runs"]} == set(REPRESENTATIONS)
    assert all({"train", "test", "representation", "abs_rel", "rmse", "a1"} <= set(r) for r in report["runs"])
    assert "| ddad |" in (tmp_path / "cross_camera_quick.md").read_text()
    analysis = subprocess.run([sys.executable, str(repo / "bench" / "cross_camera.py"), "--quick", "--threads", "1",
                               "--analyse", report["checkpoints"], "--out", str(tmp_path)],
                              capture_output=True, text=True, timeout=600)
    assert analysis.returncode == 0, analysis.stderr[-3000:]
    rows = json.loads((tmp_path / "cross_camera_analysis.json").read_text())["rows"]
    assert {r["test"] for r in rows} == {"kitti", "ddad", "waymo", "argoverse", "drivingstereo"}
    assert all(0.0 <= r["sigma_picks_better_cue"] <= 1.0 for r in rows)

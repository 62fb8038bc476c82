import math
import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from gvdepth_core.training.augment import consistency_grid, random_view
from gvdepth_core.inference.checkpoint import load_checkpoint, read_checkpoint
from gvdepth_core.data.synthetic import SyntheticWorld
from gvdepth_core.geometry.formulas import project_points
from gvdepth_core.training.losses import consistency_loss, silog_loss, uncertainty_l1_loss
from gvdepth_core.model import REPRESENTATIONS
from gvdepth_core.training import TrainConfig, train
from gvdepth_core.training.loop import cosine_lr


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


def test_a_resumed_run_equals_the_uninterrupted_one_bit_for_bit(tmp_path):
    """Optimizer, schedule, random state and data order all continue: 2 + 2 steps give the 4-step run's weights."""
    data = [{"format": "synthetic", "preset": "kitti", "count": 4, "width": 96}]
    # an init whose architecture differs from the defaults in fields the config does not name (as v2's does)
    from gvdepth_core.inference.checkpoint import save_checkpoint
    from gvdepth_core.model import build_model

    torch.manual_seed(1)
    init_model = build_model(backbone="tiny", encoder_weights=None, focal_canonical=500.0, max_depth_m=150.0)
    init_model.recommended_gate = 0.3
    init = save_checkpoint(tmp_path / "init.pt", init_model)
    run = dict(steps=4, data=data, flip=True, photometric={}, checkpoint_every=4, init=str(init), model={})
    whole = train(config(tmp_path, **run, out_dir=str(tmp_path / "whole")), progress=False)
    part = train(config(tmp_path, **run, out_dir=str(tmp_path / "part")), progress=False, stop_at_step=2)
    assert part.step == 2 and read_checkpoint(part.checkpoint)["extra"]["step"] == 2  # saved where it stopped
    resumed = train(config(tmp_path, **run, out_dir=str(tmp_path / "part")), resume=part.checkpoint, progress=False)
    assert resumed.step == 4 and resumed.model.config == whole.model.config
    assert resumed.model.config.focal_canonical == 500.0
    assert resumed.model.recommended_gate == whole.model.recommended_gate == 0.3  # the init's gate carries over
    for name, value in whole.model.state_dict().items():
        assert torch.equal(value, resumed.model.state_dict()[name]), name
    with pytest.raises(ValueError, match="differs from the run it resumes in lr"):
        train(config(tmp_path, **{**run, "lr": 1e-3}), resume=part.checkpoint, progress=False)
    # a run recorded before a config field existed resumes while that field keeps its default
    from gvdepth_core.training.loop import check_resumable

    old = read_checkpoint(part.checkpoint)
    del old["extra"]["train_config"]["photo_region"]
    check_resumable(config(tmp_path, **run), old, "old.pt")
    with pytest.raises(ValueError, match="photo_region"):
        check_resumable(config(tmp_path, **run, photo_region="above_lidar"), old, "old.pt")
    stopped = train(config(tmp_path, **run, out_dir=str(tmp_path / "timed")), progress=False, stop_after_s=0.0)
    assert stopped.step == 1  # a time budget stops after the step that spent it, and saves


def test_a_compact_state_is_half_the_size_and_resumes(tmp_path):
    """fp16 weights and bfloat16 moments (what a long run keeps in git): the moments keep float32's range."""
    full = train(config(tmp_path, steps=2, out_dir=str(tmp_path / "full")), progress=False)
    compact = train(config(tmp_path, steps=2, state_precision="compact", out_dir=str(tmp_path / "compact")),
                    progress=False)
    assert compact.checkpoint.stat().st_size < 0.6 * full.checkpoint.stat().st_size
    moments = read_checkpoint(compact.checkpoint)["extra"]["optimizer"]["state"]
    assert all(entry["exp_avg_sq"].dtype == torch.bfloat16 for entry in moments.values())
    resumed = train(config(tmp_path, steps=3, state_precision="compact", out_dir=str(tmp_path / "compact")),
                    resume=compact.checkpoint, progress=False)
    assert resumed.step == 3 and all(math.isfinite(v) for v in resumed.last_losses.values())
    with pytest.raises(ValueError, match="state_precision"):
        config(tmp_path, state_precision="half")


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


def test_init_loads_weights_only_with_a_fresh_schedule_and_the_configs_model_keys_override(tmp_path):
    """--init: the checkpoint's weights (and architecture), a new optimizer and step 0; a key the config's model
    section names (here vertical_row) overrides the checkpoint's config."""
    first = train(config(tmp_path / "a", steps=2, model={"backbone": "tiny", "encoder_weights": None,
                                                          "vertical_row": "absolute"}), progress=False)
    saved = read_checkpoint(first.checkpoint)
    cfg = config(tmp_path / "b", steps=1, lr=0.0, lr_end=0.0, model={"vertical_row": "relative"},
                 init=str(first.checkpoint))
    tuned = train(cfg, progress=False)
    assert tuned.step == 1 and tuned.model.config.vertical_row == "relative"
    assert tuned.model.config.backbone == "tiny"
    state = tuned.model.state_dict()
    weights = [k for k, v in state.items() if v.is_floating_point() and "running" not in k
               and not k.startswith("vertical_branch.head")]
    assert weights and all(torch.equal(state[k], saved["state_dict"][k].float()) for k in weights), \
        "lr 0 from the init checkpoint leaves its weights as they were"
    # switching from absolute to relative C_Y restarts the row channel as "every pixel is ground"
    assert float(state["vertical_branch.head.weight"][0].abs().max()) == 0.0
    assert float(state["vertical_branch.head.bias"][0]) == pytest.approx(-0.3)
    torch.testing.assert_close(state["vertical_branch.head.weight"][1], saved["state_dict"]["vertical_branch.head.weight"][1].float())
    assert read_checkpoint(tuned.checkpoint)["extra"]["optimizer"]["state"][0]["step"] == 1, "a fresh optimizer"
    with pytest.raises(ValueError, match="do not fit"):
        train(config(tmp_path / "c", init=str(first.checkpoint), model={"tiny_width": 16}), progress=False)


def test_init_into_a_wider_decoder_starts_computing_what_the_init_did(tmp_path):
    """An init with narrower decoder / cue widths than the config's model is widened (model/widen.py): at lr 0 the
    wider model gives the init's outputs; a narrower config is refused with the checkpoint's path."""
    narrow = {"backbone": "tiny", "encoder_weights": None, "decoder_channels": [8, 8, 8, 8],
              "unet_channels": [8, 8, 8, 8]}
    first = train(config(tmp_path / "a", steps=1, model=narrow), progress=False)
    wide = train(config(tmp_path / "b", steps=1, lr=0.0, lr_end=0.0, init=str(first.checkpoint),
                        model={"decoder_channels": [16, 16, 8, 8], "unet_channels": [8, 16, 16, 16]}), progress=False)
    assert wide.model.config.unet_channels == (8, 16, 16, 16)
    image, camera = torch.rand(1, 3, 40, 96), torch.tensor([[60.0, 62.0, 48.0, 20.0, 1.65, 0.0]])
    with torch.no_grad():
        # lr 0 leaves the weights, but the step still moved BatchNorm's running statistics: take the init's
        first.model.eval(), wide.model.eval()
        state = wide.model.state_dict()
        for key, value in first.model.state_dict().items():
            if "running" in key:
                state[key][:value.shape[0]] = value
        wide.model.load_state_dict(state)
        a, b = first.model(image, camera), wide.model(image, camera)
    torch.testing.assert_close(b["depth"], a["depth"], rtol=1e-5, atol=1e-5)
    # narrower everywhere: a student pruned from it; wider here and narrower there: neither, refused
    pruned = train(config(tmp_path / "c", init=str(wide.checkpoint), model={"unet_channels": [8, 8, 8, 8]}),
                   progress=False)
    assert tuple(load_checkpoint(pruned.checkpoint).config.unet_channels) == (8, 8, 8, 8)
    with pytest.raises(ValueError, match="all grow .widening. or all shrink"):
        train(config(tmp_path / "d", init=str(wide.checkpoint), model={"unet_channels": [16, 8, 8, 8]}),
              progress=False)


def test_checkpoints_record_the_training_band_and_its_preferred_height(tmp_path):
    result = train(config(tmp_path, steps=1, height_range=(32, 48)), progress=False)
    band = read_checkpoint(result.checkpoint)["resolution"]
    assert band == {"train_heights": [32, 48], "inference_height": 48}  # 192 clamped into the band
    assert config(tmp_path, height_range=(96, 384)).band().inference_height == 192
    assert config(tmp_path, height_range=(96, 384), inference_height=256).band().inference_height == 256


def test_datasets_mix_by_weight_and_frame_ranges_split_by_time():
    from gvdepth_core.training import CachedSamples, build_dataset

    early = build_dataset({"format": "synthetic", "preset": "kitti", "count": 10, "width": 64, "frames": [0, 5]})
    late = build_dataset({"format": "synthetic", "preset": "kitti", "count": 10, "width": 64, "frames": [7, 9],
                          "weight": 3.0})
    full = build_dataset({"format": "synthetic", "preset": "kitti", "count": 10, "width": 64})
    assert early.names == full.names[:6] and late.names == full.names[7:]
    to_end = build_dataset({"format": "synthetic", "preset": "kitti", "count": 10, "width": 64, "frames": [7, None]})
    assert to_end.names == late.names
    assert not set(early.names) & set(late.names)
    np.testing.assert_array_equal(late[0].image, full[7].image)  # a range keeps the frames themselves
    samples = CachedSamples([early, late], [1.0, 3.0])
    drawn = samples.draw(np.random.default_rng(0), 4000)
    assert 0.72 < (drawn >= 6).mean() < 0.78  # weight 3 of 4
    assert drawn.min() >= 0 and drawn.max() < 9 and len(np.unique(drawn[drawn < 6])) == 6
    uniform = CachedSamples([early, late]).draw(np.random.default_rng(0), 4000)
    assert 0.30 < (uniform >= 6).mean() < 0.37  # no weights: each sample alike (3 of 9)
    with pytest.raises(ValueError, match="beyond the dataset"):
        build_dataset({"format": "synthetic", "count": 10, "width": 64, "frames": [5, 10]})
    with pytest.raises(ValueError, match="first <= last"):
        build_dataset({"format": "synthetic", "count": 10, "width": 64, "frames": [5, 2]})
    with pytest.raises(ValueError, match="positive 'weight'"):
        TrainConfig.from_dict({"data": [{"format": "synthetic", "weight": 0}]})


def test_a_flip_mirrors_c_x_so_every_point_projects_onto_its_mirrored_pixel():
    from gvdepth_core.training.augment import mirrored

    sample = SyntheticWorld("kitti", count=1, width=96).load("kitti_0_00000")
    flipped = mirrored(sample)
    assert flipped.camera.cx == pytest.approx(sample.camera.width - 1 - sample.camera.cx)
    np.testing.assert_array_equal(flipped.image, sample.image[:, ::-1])
    np.testing.assert_array_equal(flipped.sky, sample.sky[:, ::-1])
    # a 3D point seen at column u in the original is seen at W-1-u once the world is mirrored (x -> -x)
    v, u = np.nonzero(np.isfinite(sample.depth))
    d = sample.depth[v, u]
    cam = sample.camera
    points = np.stack([(u - cam.cx) / cam.fx * d, (v - cam.cy) / cam.fy * d, d], 1)
    points[:, 0] *= -1
    u2, v2, z2 = project_points(points, flipped.camera)
    np.testing.assert_allclose(u2, cam.width - 1 - u, atol=1e-6)
    np.testing.assert_allclose(flipped.depth[v, np.rint(u2).astype(int)], z2, rtol=1e-6)


def test_photometric_augmentation_changes_colour_only_and_validates_its_ranges():
    from gvdepth_core.training.augment import PhotometricConfig, photometric

    rgb = np.random.default_rng(0).random((40, 60, 3)).astype(np.float32)
    cfg = PhotometricConfig(probability=1.0, blur_probability=1.0, jpeg_probability=1.0)
    out = photometric(rgb, cfg, np.random.default_rng(1))
    assert out.shape == rgb.shape and out.dtype == np.float32 and 0 <= out.min() and out.max() <= 1
    assert np.abs(out - rgb).mean() > 0.01
    assert photometric(rgb, PhotometricConfig(probability=0.0), np.random.default_rng(1)) is rgb
    for bad in ({"probability": 1.5}, {"gamma": 1.0}, {"jpeg_quality": (90, 10)}):
        with pytest.raises(ValueError):
            PhotometricConfig(**bad)
    with pytest.raises(ValueError, match="unknown photometric keys: hue"):
        TrainConfig.from_dict({"photometric": {"hue": 0.1}})


def test_the_sky_loss_pushes_sky_beyond_the_published_range_and_is_zero_there():
    from gvdepth_core.training.losses import sky_loss

    sky = torch.tensor([[True, True, False]]).reshape(1, 1, 1, 3)
    near = torch.tensor([10.0, 50.0, 5.0]).reshape(1, 1, 1, 3).requires_grad_()
    outputs = {name: near for name in ("depth", "depth_focal", "depth_vertical")}
    loss = sky_loss(outputs, sky, 100.0)
    assert float(loss) == pytest.approx(np.mean([np.log(100 / 10), np.log(100 / 50)]))
    loss.backward()
    assert (near.grad.reshape(-1)[:2] < 0).all() and near.grad.reshape(-1)[2] == 0  # farther on sky, nothing else
    far = torch.tensor([150.0, 120.0, 5.0]).reshape(1, 1, 1, 3)
    assert float(sky_loss({n: far for n in outputs}, sky, 100.0)) == 0.0
    assert float(sky_loss(outputs, torch.zeros_like(sky), 100.0)) == 0.0


def test_training_on_synthetic_sky_and_a_pixel_budget_runs(tmp_path):
    """The sky term appears in the losses when weighted; a pixel budget shrinks the micro-batch at large sizes."""
    from gvdepth_core.training.data import CachedSamples, build_dataset, micro_batch

    result = train(config(tmp_path, steps=1, flip=True, photometric={}, encoder_lr_scale=0.5,
                          loss_weights={"silog": 1.0, "unc": 0.5, "con": 0.1, "sky": 0.2}), progress=False)
    assert "sky" in result.last_losses and math.isfinite(result.last_losses["sky"])
    samples = CachedSamples([build_dataset(config(tmp_path).data[0])])
    width = round(64 * samples[0].image.shape[1] / samples[0].image.shape[0])
    cfg = config(tmp_path, batch_size=4, height_range=(64, 64), pixels_per_batch=int(64 * width * 2.5))
    batch = micro_batch(samples, cfg, np.random.default_rng(0))
    assert batch.images.shape[0] == 2 and batch.images.shape[2] == 64 and batch.sky.shape == batch.gt.shape
    assert batch.sky.any() and not batch.video  # no video sources, no photometric targets


def test_an_aspect_range_narrows_the_views_and_leaves_the_random_stream_alone_when_unset(tmp_path):
    from gvdepth_core.training.data import CachedSamples, build_dataset, micro_batch

    samples = CachedSamples([build_dataset(config(tmp_path).data[0])])
    aspect = samples[0].image.shape[1] / samples[0].image.shape[0]
    whole = dict(height_range=(64, 64), crop_range=(1.0, 1.0))
    plain = micro_batch(samples, config(tmp_path, **whole), np.random.default_rng(0))
    assert plain.images.shape[-1] == round(64 * aspect)
    half = micro_batch(samples, config(tmp_path, **whole, aspect_range=(0.5, 0.5)), np.random.default_rng(0))
    assert half.images.shape[-1] == round(64 * aspect * 0.5) and half.gt.shape[-1] == half.images.shape[-1]
    # a narrower crop of the whole height: the same focal length, c_x within the narrower view
    assert torch.allclose(half.cameras[:, 0], plain.cameras[:, 0]) and (half.cameras[:, 2] < half.images.shape[-1]).all()
    drawn = [micro_batch(samples, config(tmp_path, height_range=(64, 64), aspect_range=(0.4, 1.0)),
                         np.random.default_rng(seed)).images.shape[-1] for seed in range(8)]
    assert min(drawn) >= round(64 * aspect * 0.4) and max(drawn) <= round(64 * aspect) and len(set(drawn)) > 2
    again = micro_batch(samples, config(tmp_path, **whole), np.random.default_rng(0))
    assert torch.equal(again.images, plain.images)
    for bad in ((0.0, 1.0), (0.8, 0.5), (0.5, 1.2)):
        with pytest.raises(ValueError, match="aspect_range"):
            config(tmp_path, aspect_range=bad)


def test_the_obstacle_term_scores_only_pixels_above_the_ground_plane():
    from gvdepth_core.training.losses import total_loss

    gt = torch.tensor([10.0, 20.0, 5.0, 8.0]).reshape(1, 1, 1, 4)
    mask = torch.ones_like(gt, dtype=torch.bool)
    obstacles = torch.tensor([False, False, True, True]).reshape(1, 1, 1, 4)
    pred = gt.clone()
    pred[..., 2:] *= 2.0  # wrong on the obstacles only
    out = {"depth": pred, "depth_focal": pred, "depth_vertical": pred,
           "sigma_focal": torch.ones_like(gt), "sigma_vertical": torch.ones_like(gt)}
    weights = {"silog": 1.0, "unc": 0.5, "obstacle": 1.0}
    _, parts = total_loss(out, None, gt, mask, None, None, weights, obstacles=obstacles)
    on = mask & obstacles
    assert parts["obstacle"] == pytest.approx(float(silog_loss(pred, gt, on) + uncertainty_l1_loss(out, gt, on)))
    out_right = {**out, "depth": gt, "depth_focal": gt, "depth_vertical": gt}
    _, right = total_loss(out_right, None, gt, mask, None, None, weights, obstacles=obstacles)
    assert right["obstacle"] < parts["obstacle"]
    _, none = total_loss(out, None, gt, mask, None, None, weights, obstacles=torch.zeros_like(obstacles))
    assert none["obstacle"] == 0.0
    _, unweighted = total_loss(out, None, gt, mask, None, None, {"silog": 1.0}, obstacles=obstacles)
    assert "obstacle" not in unweighted


def test_the_ground_term_is_the_vertical_cues_offset_from_each_ground_pixels_own_row():
    from gvdepth_core.geometry import formulas as geometry
    from gvdepth_core.training.losses import ground_loss, total_loss

    cam = torch.tensor([[200.0, 200.0, 32.0, 16.0, 1.65, 0.0]])
    analytic = geometry.ground_depth_map(cam, 32, 64)  # rows 17-31 see the ground
    ground = torch.zeros(1, 1, 32, 64, dtype=torch.bool)
    ground[..., 24:, :] = True
    exact = analytic.clone()
    exact[..., :17, :] = 50.0  # above the horizon: not ground, never scored
    assert float(ground_loss(exact, analytic, ground)) == pytest.approx(0.0, abs=1e-6)
    nearer = torch.where(ground, exact * 0.8, exact * 3.0)  # a contact row lower: 25% of h/d on ground pixels
    assert float(ground_loss(nearer, analytic, ground)) == pytest.approx(0.25, rel=1e-5)
    gt = torch.where(ground, analytic, torch.full_like(analytic, 30.0))
    out = {"depth": nearer, "depth_focal": nearer, "depth_vertical": nearer,
           "sigma_focal": torch.ones_like(gt), "sigma_vertical": torch.ones_like(gt)}
    mask = torch.ones_like(ground)
    mask[..., 28:, :] = False  # no GT there: not scored even though it is ground
    _, parts = total_loss(out, None, gt, mask, None, None, {"silog": 1.0, "ground": 1.0}, ground=ground,
                          ground_depth=analytic)
    assert parts["ground"] == pytest.approx(0.25, rel=1e-5)
    _, none = total_loss(out, None, gt, mask, None, None, {"silog": 1.0}, ground=ground, ground_depth=analytic)
    assert "ground" not in none
    # ground_fused scores the fused depth on the same pixels: an exact vertical cue does not hide a wrong fusion
    fused_wrong = {**out, "depth_vertical": exact}
    _, parts = total_loss(fused_wrong, None, gt, mask, None, None, {"silog": 1.0, "ground": 1.0, "ground_fused": 1.0},
                          ground=ground, ground_depth=analytic)
    assert parts["ground"] == pytest.approx(0.0, abs=1e-6)
    assert parts["ground_fused"] == pytest.approx(0.25, rel=1e-5)
    assert "ground_fused" not in none
    # ground_sigma: softplus(log σ_Y - log σ_F) on the scored GT ground pixels only
    sigmas = {**out, "sigma_vertical": torch.where(ground, torch.exp(torch.tensor(-1.0)), torch.tensor(50.0)),
              "sigma_focal": torch.ones_like(gt)}
    _, parts = total_loss(sigmas, None, gt, mask, None, None, {"silog": 1.0, "ground_sigma": 1.0}, ground=ground)
    assert parts["ground_sigma"] == pytest.approx(math.log1p(math.exp(-1.0)), rel=1e-5)
    _, parts = total_loss(out, None, gt, mask, None, None, {"silog": 1.0, "ground_sigma": 1.0}, ground=ground)
    assert parts["ground_sigma"] == pytest.approx(math.log(2.0), rel=1e-5)  # equal σ
    # obstacle_sigma, its mirror: the focal cue preferred on the GT obstacle pixels (here the rows above the ground)
    obstacles = ~ground
    _, parts = total_loss(sigmas, None, gt, mask, None, None, {"silog": 1.0, "obstacle_sigma": 1.0},
                          obstacles=obstacles, ground=ground)
    assert parts["obstacle_sigma"] == pytest.approx(math.log1p(math.exp(math.log(1.0 / 50.0))), rel=1e-5)
    assert "ground_sigma" not in parts
    with pytest.raises(ValueError, match="ground_band_m"):
        TrainConfig.from_dict({"ground_band_m": 0.5, "data": [{"format": "synthetic"}]})


def test_training_labels_the_no_return_sky_of_real_frames_and_records_the_layout_prior(tmp_path, kitti_object):
    from gvdepth_core.training.data import CachedSamples, build_dataset, label_real_sky

    spec = {"format": "kitti-object", "root": str(kitti_object.parent)}
    samples = CachedSamples([build_dataset(spec)], prepare=label_real_sky)
    sample = samples[0]
    assert sample.sky is not None and sample.sky.any() and not (sample.sky & np.isfinite(sample.depth)).any()
    synthetic = SyntheticWorld("kitti", 1, width=96, seed=0)[0]
    assert label_real_sky(synthetic) is synthetic  # the synthetic world keeps its own sky
    # sky replacement adds to the no-return label of the same real frames (it once skipped every labelled frame)
    from gvdepth_core.training.data import micro_batch

    views = dict(height_range=(64, 64), crop_range=(1.0, 1.0), batch_size=1, real_sky=True)
    plain = micro_batch(samples, config(tmp_path, **views), np.random.default_rng(0)).sky
    painted = micro_batch(samples, config(tmp_path, sky_replacement=1.0, **views), np.random.default_rng(0)).sky
    assert painted.sum() > 2 * plain.sum() and (painted | plain).sum() == painted.sum()
    result = train(config(tmp_path, steps=1, real_sky=True, data=[{**spec, "frames": [0, 1]}],
                          loss_weights={"silog": 1.0, "unc": 0.5, "sky": 0.5, "obstacle": 1.0,
                                        "ground": 1.0}), progress=False)
    assert {"sky", "obstacle", "ground"} <= set(result.last_losses)
    assert all(math.isfinite(v) for v in result.last_losses.values())
    prior = load_checkpoint(result.checkpoint).layout_prior
    assert prior is not None and prior.frames == 2


def test_copy_paste_trains_on_labelled_frames_and_says_when_there_are_none(tmp_path, kitti_object):
    from gvdepth_core.training.data import CachedSamples, build_dataset, object_bank

    spec = {"format": "kitti-object", "root": str(kitti_object.parent), "frames": [2, 4]}
    bank = object_bank(CachedSamples([build_dataset(spec)]))
    assert bank and {c.kind for c in bank} <= {"Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram"}
    # beside synthetic frames: the same bank, and not one synthetic frame rendered for it (they render when drawn)
    mixed = CachedSamples([build_dataset({"format": "synthetic", "preset": "kitti", "count": 4, "width": 96,
                                          "frames": [0, 3]}), build_dataset(spec)])
    assert [(c.kind, c.contact_uv, c.contact_depth_m) for c in object_bank(mixed)] == \
        [(c.kind, c.contact_uv, c.contact_depth_m) for c in bank]
    assert sorted(mixed._cache) == [4, 5, 6]
    result = train(config(tmp_path, steps=1, data=[spec], copy_paste={"probability": 1.0, "max_objects": 2}),
                   progress=False)
    assert all(math.isfinite(v) for v in result.last_losses.values())
    with pytest.raises(ValueError, match="no training frame has labelled objects"):
        train(config(tmp_path, steps=1, copy_paste={}), progress=False)
    with pytest.raises(ValueError, match="copy_paste"):
        TrainConfig.from_dict({"copy_paste": {"probability": 2.0}})


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml")),
                         ids=lambda p: p.stem)
def test_every_shipped_training_config_parses_and_validates(path):
    """Configs are data: a misspelt key or an out-of-range value fails here, not an hour into a run."""
    cfg = TrainConfig.load(path)
    assert cfg.data and cfg.steps > 0
    with pytest.raises(ValueError):
        TrainConfig.from_dict({**yaml.safe_load(path.read_text()), "copy_paste": {"max_truncated": 1.5}})


def test_video_frames_train_with_the_photometric_terms_and_flips_keep_the_motion_consistent(tmp_path, kitti_city_drive):
    """A drive with ego-motion trains with ``photo`` and ``smooth``; a mirrored frame's mirrored motion still warps
    its LiDAR depth onto its mirrored neighbour (better than no motion)."""
    from gvdepth_core.data.base import VideoFrames
    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.training.augment import mirrored
    from gvdepth_core.training.warp import synthesize

    spec = {"format": "kitti-raw", "drive": str(kitti_city_drive), "frames": [0, 3], "video": [-1, 1]}
    result = train(config(tmp_path, steps=1, data=[spec], flip=True, copy_paste=None,
                          loss_weights={"silog": 1.0, "unc": 0.5, "photo": 1.0, "smooth": 0.001}), progress=False)
    assert {"photo", "smooth"} <= set(result.last_losses) and all(math.isfinite(v) for v in result.last_losses.values())
    flipped = mirrored(VideoFrames(KittiRaw(kitti_city_drive), (1,))[20])
    source = flipped.sources[0]
    as_tensor = (lambda rgb: torch.from_numpy(rgb.transpose(2, 0, 1)[None].astype(np.float32) / 255))
    target, image = as_tensor(flipped.image), as_tensor(source.image)
    depth, cam = torch.from_numpy(flipped.depth)[None, None], flipped.camera.tensor()[None]

    def error(motion):
        warped, valid = synthesize(image, depth, cam, torch.from_numpy(motion).float()[None], source.camera.tensor()[None])
        ok = valid & torch.isfinite(depth)
        return float((warped - target).abs().mean(1, keepdim=True)[ok].median())
    assert error(source.source_from_target) < 0.8 * error(np.eye(4))
    with pytest.raises(ValueError, match="loss_weights"):
        config(tmp_path, loss_weights={"photometric": 1.0})
    # photo_region: above_lidar keeps the photometric term to the rows above the scan's top row
    from gvdepth_core.training.sky import scan_top_row
    from gvdepth_core.training.data import CachedSamples, build_dataset, micro_batch

    samples = CachedSamples([build_dataset(spec)])
    views = dict(height_range=(64, 64), crop_range=(1.0, 1.0), batch_size=1, loss_weights={"silog": 1.0, "photo": 1.0})
    everywhere = micro_batch(samples, config(tmp_path, **views), np.random.default_rng(0))
    above = micro_batch(samples, config(tmp_path, photo_region="above_lidar", **views), np.random.default_rng(0))
    top = scan_top_row(np.isfinite(above.gt[0, 0].numpy()))
    keep = above.video[0].keep[0, 0].numpy()
    assert everywhere.video[0].keep.all() and keep[:int(top)].all() and not keep[int(np.ceil(top)):].any()
    with pytest.raises(ValueError, match="photo_region"):
        config(tmp_path, photo_region="sky")


def test_validation_points_make_a_learning_curve_that_survives_a_resume_and_leaves_training_alone(tmp_path):
    data = [{"format": "synthetic", "preset": "kitti", "count": 3, "width": 96}]
    validation = [{"name": "held_out", "format": "synthetic", "preset": "kitti", "count": 2, "width": 96, "seed": 7}]
    run = dict(steps=4, data=data, checkpoint_every=4, validate_every=2)
    plain = train(config(tmp_path, **run, out_dir=str(tmp_path / "plain")), progress=False)
    part = train(config(tmp_path, **run, validation=validation, out_dir=str(tmp_path / "curve")), progress=False,
                 stop_at_step=2)
    whole = train(config(tmp_path, **run, validation=validation, out_dir=str(tmp_path / "curve")),
                  resume=part.checkpoint, progress=False)
    curve = read_checkpoint(whole.checkpoint)["extra"]["curve"]
    assert [p["step"] for p in curve] == [2, 4] and all(0 < p["held_out"]["abs_rel"] < 10 for p in curve)
    lines = (tmp_path / "curve" / "curve.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [2, 4]
    for name, value in plain.model.state_dict().items():  # scoring the held-out set touches no weight or draw
        assert torch.equal(value, whole.model.state_dict()[name]), name
    with pytest.raises(ValueError, match="validation entry"):
        config(tmp_path, validation=[{"name": "x"}])


def test_train_only_fits_the_ground_head_on_frozen_features_and_it_learns_the_ground(tmp_path):
    from gvdepth_core.inference.checkpoint import save_checkpoint
    from gvdepth_core.model import build_model

    torch.manual_seed(0)
    trained = save_checkpoint(tmp_path / "trained.pt", build_model(backbone="tiny", encoder_weights=None))
    cfg = config(tmp_path, init=str(trained), model={"ground_head": True}, train_only=["ground_head"], steps=60,
                 lr=3e-2, lr_end=3e-2, checkpoint_every=60, batch_size=2, accumulate=1,
                 loss_weights={"silog": 1.0, "unc": 0.5, "ground_head": 1.0})
    result = train(cfg, progress=False)
    before, after = read_checkpoint(trained)["state_dict"], read_checkpoint(result.checkpoint)["state_dict"]
    for name, value in before.items():  # frozen: weights and BatchNorm statistics as they were
        assert torch.equal(after[name].float(), value.float()), name
    assert float(after["ground_head.mix.2.bias"]) != pytest.approx(-4.0)  # the head moved from its start
    assert result.last_losses["ground_head"] < 1.0  # from 2.0 (p = 0.018 on the ground) at the start
    with pytest.raises(ValueError, match="train_only: the model has no"):
        train(config(tmp_path, train_only=["ground_head"], steps=1), progress=False)


class _OneLidarFrame:
    """A stand-in reader: one constructed LiDAR frame (conftest.road_with_a_car) or, with ``lidar=False``, the same
    depth as if rendered."""

    format_name, labelled = "constructed", False

    def __init__(self, lidar: bool = True):
        from conftest import road_with_a_car

        self.camera, self.depth = road_with_a_car()
        self.names, self.lidar = ["0"], lidar

    def __len__(self):
        return 1

    def ego_motion(self):
        return None

    def load(self, name):
        from gvdepth_core.data.base import Sample

        image = np.zeros((*self.depth.shape, 3), np.uint8)
        return Sample(name, image, self.camera, self.depth.astype(np.float32),
                      lidar=np.zeros((1, 4), np.float32) if self.lidar else None)


def test_hidden_returns_are_dropped_from_lidar_labels_and_nothing_else():
    from conftest import HIDDEN_BEHIND_CAR

    from gvdepth_core.training.data import HiddenReturnsDropped

    reader = _OneLidarFrame()
    screened = HiddenReturnsDropped(reader).load("0")
    before = reader.depth
    dropped = np.isfinite(before) & ~np.isfinite(screened.depth)
    assert all(dropped[v, u] for v, u in HIDDEN_BEHIND_CAR)  # the road seen over the car's roof
    assert not dropped[160:220, 40:80][before[160:220, 40:80] == 10.0].any()  # the car's own returns stay
    kept = np.isfinite(screened.depth)
    np.testing.assert_array_equal(screened.depth[kept], before[kept].astype(np.float32))
    assert dropped.sum() < 0.05 * np.isfinite(before).sum()  # beside the car only
    with pytest.raises(ValueError, match="drop_hidden_returns needs LiDAR depth"):
        HiddenReturnsDropped(_OneLidarFrame(lidar=False)).load("0")


def test_a_wider_window_drops_the_road_farther_beside_the_car():
    from gvdepth_core.training.data import HiddenReturnsDropped

    before = _OneLidarFrame().depth
    assert np.isfinite(before[170, 33]) and before[170, 33] > 1.5 * 10.0  # road 7 px left of the car, 17 m
    default = HiddenReturnsDropped(_OneLidarFrame()).load("0").depth
    wide = HiddenReturnsDropped(_OneLidarFrame(), window_px=8).load("0").depth
    assert np.isfinite(default[170, 33]) and not np.isfinite(wide[170, 33])
    assert not np.isfinite(default[170, 36]) and not np.isfinite(wide[170, 36])  # 4 px: both
    assert np.isfinite(wide[170, 30])  # 10 px away: neither
    assert (np.isfinite(wide) <= np.isfinite(default)).all()  # the wider window drops a superset
    for bad in (0, 2.5, True, "8"):
        with pytest.raises(ValueError, match="must be whole numbers of pixels"):
            HiddenReturnsDropped(_OneLidarFrame(), window_px=bad)
    with pytest.raises(ValueError, match="must be whole numbers of pixels"):
        HiddenReturnsDropped(_OneLidarFrame(), rows_above_px=-1)


def test_more_rows_above_drop_the_road_seen_deeper_inside_a_car():
    """A sparse LiDAR hits a car's rear on few rows: road seen over the roof can project 6 rows below the car's
    nearest return above it, beyond the default window's 4 rows."""
    from gvdepth_core.training.data import HiddenReturnsDropped

    reader = _OneLidarFrame()
    reader.depth[161:220, 40:80] = np.nan  # the car's returns on its top row (160) only
    reader.depth[166, 43] = reader.depth[170, 46] = 13.0  # road behind it, 6 and 10 rows down
    default = HiddenReturnsDropped(reader).load("0").depth
    tall = HiddenReturnsDropped(reader, rows_above_px=8).load("0").depth
    assert np.isfinite(default[166, 43]) and not np.isfinite(tall[166, 43])
    assert np.isfinite(tall[170, 46])  # 10 rows below the car's return: neither
    assert np.isfinite(tall[170, 33])  # road 7 px beside the car: the columns stay at 4 either side
    assert (np.isfinite(tall) <= np.isfinite(default)).all()


def test_a_data_entry_drops_hidden_returns_under_every_other_wrapper(kitti_city_drive):
    from gvdepth_core.evaluation.scoring import hidden_returns
    from gvdepth_core.training import build_dataset

    entry = {"format": "kitti-raw", "drive": str(kitti_city_drive), "frames": [10, 11], "ego_motion": "none"}
    plain = build_dataset(entry)[0]
    screened = build_dataset({**entry, "drop_hidden_returns": True, "stereo": {"views": True}})[0]
    hidden = hidden_returns(plain.depth)
    assert hidden.sum() > 100  # a city street: cars, a van
    np.testing.assert_array_equal(np.isfinite(screened.depth), np.isfinite(plain.depth) & ~hidden)
    assert [s.name for s in screened.sources] == ["right"]
    with pytest.raises(ValueError, match="drop_hidden_returns needs LiDAR depth"):
        build_dataset({"format": "synthetic", "count": 1, "width": 64, "drop_hidden_returns": True})[0]
    wide = build_dataset({**entry, "drop_hidden_returns": {"window_px": 8}})[0]
    np.testing.assert_array_equal(np.isfinite(wide.depth), np.isfinite(plain.depth) & ~hidden_returns(plain.depth, 8))
    tall = build_dataset({**entry, "drop_hidden_returns": {"rows_above_px": 8}})[0]
    np.testing.assert_array_equal(np.isfinite(tall.depth),
                                  np.isfinite(plain.depth) & ~hidden_returns(plain.depth, rows_above_px=8))
    for bad in ({"window": 8}, "yes", 8):
        with pytest.raises(ValueError, match="'drop_hidden_returns' takes true or"):
            build_dataset({**entry, "drop_hidden_returns": bad})

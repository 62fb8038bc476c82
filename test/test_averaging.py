import pytest
import torch

from gvdepth_core.inference.checkpoint import CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint
from gvdepth_core.model import build_model
from gvdepth_core.training import TrainConfig
from gvdepth_core.training.averaging import average_checkpoints, write_average
from gvdepth_core.training.loop import check_resumable
from gvdepth_ros.cli import main

TINY = dict(backbone="tiny", encoder_weights=None)


def _run_checkpoint(path, seed, step, **config):
    torch.manual_seed(seed)
    model = build_model(**{**TINY, **config})
    with torch.no_grad():  # BatchNorm statistics of their own, so that they are averaged too
        for name, buffer in model.named_buffers():
            if name.endswith("running_var"):
                buffer.uniform_(0.5, 2.0)
            elif name.endswith("num_batches_tracked"):
                buffer.fill_(step)
    save_checkpoint(path, model, extra={"step": step, "train_config": {"steps": 10 * step}})
    return model


def test_the_average_is_the_mean_of_every_weight_and_statistic(tmp_path):
    models = [_run_checkpoint(tmp_path / f"s{i}.pt", seed=i, step=100 * (i + 1)) for i in range(3)]
    averaged, extra = average_checkpoints([tmp_path / f"s{i}.pt" for i in (2, 0, 1)])  # order does not matter
    states = [m.state_dict() for m in models]
    for name, value in averaged.state_dict().items():
        if value.is_floating_point():
            expected = sum(s[name].double() for s in states) / 3
            assert torch.allclose(value.double(), expected, atol=1e-6), name
        else:  # batch counts: the newest checkpoint's (step 300)
            assert torch.equal(value, states[2][name]), name
    assert any(not torch.equal(averaged.state_dict()[n], states[0][n]) for n in states[0])
    assert [entry["step"] for entry in extra["averaged_from"]] == [300, 100, 200]
    assert extra["train_config"] == {"steps": 3000}  # the newest one's recipe


def test_averaging_copies_of_one_checkpoint_gives_its_outputs(tmp_path):
    model = _run_checkpoint(tmp_path / "a.pt", seed=5, step=7).eval()
    (tmp_path / "b.pt").write_bytes((tmp_path / "a.pt").read_bytes())
    out = write_average([tmp_path / "a.pt", tmp_path / "b.pt"], tmp_path / "avg.pt", half=False)
    loaded = load_checkpoint(out)
    image, camera = torch.rand(1, 3, 32, 96), torch.tensor([[80.0, 80.0, 48.0, 16.0, 1.65, 0.0]])
    with torch.no_grad():
        expected, got = model(image, camera), loaded(image, camera)
    for name in expected:
        assert torch.allclose(expected[name], got[name], atol=1e-5), name


def test_an_average_is_a_model_not_a_resumable_state(tmp_path):
    for i in range(2):
        _run_checkpoint(tmp_path / f"s{i}.pt", seed=i, step=i + 1)
    out = write_average([tmp_path / "s0.pt", tmp_path / "s1.pt"], tmp_path / "avg.pt")
    with pytest.raises(ValueError, match="not a training state"):
        check_resumable(TrainConfig(), read_checkpoint(out), out)


def test_checkpoints_of_different_architectures_or_too_few_are_refused(tmp_path):
    _run_checkpoint(tmp_path / "a.pt", seed=0, step=1)
    _run_checkpoint(tmp_path / "b.pt", seed=1, step=2, decoder_channels=[8, 8, 8, 8])
    with pytest.raises(CheckpointError, match="another architecture"):
        average_checkpoints([tmp_path / "a.pt", tmp_path / "b.pt"])
    with pytest.raises(ValueError, match="at least two"):
        average_checkpoints([tmp_path / "a.pt"])


def test_cli_average_writes_the_model_and_reports_a_missing_file(tmp_path, capsys):
    for i in range(2):
        _run_checkpoint(tmp_path / f"s{i}.pt", seed=i, step=i + 1)
    assert main(["average", str(tmp_path / "s0.pt"), str(tmp_path / "s1.pt"), "--out", str(tmp_path / "avg.pt")]) == 0
    assert load_checkpoint(tmp_path / "avg.pt").config.backbone == "tiny"
    assert main(["average", str(tmp_path / "s0.pt"), str(tmp_path / "nope.pt"), "--out", str(tmp_path / "x.pt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err


def test_a_run_keeps_weights_every_keep_every_steps_for_averaging(tmp_path):
    from gvdepth_core.training import train

    cfg = TrainConfig.from_dict({"model": TINY, "data": [{"format": "synthetic", "preset": "kitti", "count": 3, "width": 96}],
                                 "height_range": (32, 40), "batch_size": 1, "steps": 4, "checkpoint_every": 4,
                                 "keep_every": 2, "out_dir": str(tmp_path / "run")})
    result = train(cfg, progress=False)
    kept = sorted((tmp_path / "run").glob("step*.pt"))
    assert [p.name for p in kept] == ["step000002.pt", "step000004.pt"]
    last = result.model.state_dict()
    newest = load_checkpoint(kept[1]).state_dict()
    for name, value in newest.items():  # the kept weights are the run's, to fp16
        assert torch.allclose(value.float(), last[name].float(), rtol=1e-3, atol=1e-3), name
    assert "optimizer" not in read_checkpoint(kept[0])["extra"]
    averaged, extra = average_checkpoints(kept)
    assert [e["step"] for e in extra["averaged_from"]] == [2, 4]
    with pytest.raises(ValueError, match="keep_every"):
        TrainConfig.from_dict({"data": cfg.data, "keep_every": -1})


def test_a_resumed_run_may_start_keeping_weights(tmp_path):
    from gvdepth_core.training import train

    cfg = TrainConfig.from_dict({"model": TINY, "data": [{"format": "synthetic", "preset": "kitti", "count": 3, "width": 96}],
                                 "height_range": (32, 40), "batch_size": 1, "steps": 4, "checkpoint_every": 1,
                                 "out_dir": str(tmp_path / "run")})
    first = train(cfg, progress=False, stop_at_step=2)
    assert not list((tmp_path / "run").glob("step*.pt"))
    assert main(["train", "--resume", str(first.checkpoint), "--keep-every", "1", "--out-dir", str(tmp_path / "run")]) == 0
    assert [p.name for p in sorted((tmp_path / "run").glob("step*.pt"))] == ["step000003.pt", "step000004.pt"]
    with pytest.raises(SystemExit, match="keep-every"):
        main(["train", "--resume", str(first.checkpoint), "--keep-every", "-2"])


def test_a_resumed_run_may_change_its_thread_count(tmp_path, monkeypatch):
    from gvdepth_core.training import loop

    cfg = TrainConfig.from_dict({"model": TINY, "data": [{"format": "synthetic", "preset": "kitti", "count": 3, "width": 96}],
                                 "height_range": (32, 40), "batch_size": 1, "steps": 3, "checkpoint_every": 1,
                                 "out_dir": str(tmp_path / "run")})
    first = loop.train(cfg, progress=False, stop_at_step=1)
    seen = []
    real_set = torch.set_num_threads
    monkeypatch.setattr(loop.torch, "set_num_threads", lambda n: (seen.append(n), real_set(n)))
    assert main(["train", "--resume", str(first.checkpoint), "--threads", "2", "--until-step", "2"]) == 0
    assert seen and seen[0] == 2
    assert read_checkpoint(tmp_path / "run" / "last.pt")["extra"]["train_config"]["threads"] == 2
    with pytest.raises(SystemExit, match="threads"):
        main(["train", "--resume", str(first.checkpoint), "--threads", "0"])

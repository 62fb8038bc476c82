import pytest
import torch

from gvdepth_core.inference.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from gvdepth_core.geometry.formulas import Camera
from gvdepth_core.model import build_model
from gvdepth_core.model.network import WIDTHS

CAM = Camera(200.0, 200.0, 64.0, 32.0, 128, 64, 1.65, -0.01).tensor()[None]


def test_checkpoint_round_trip_needs_only_the_path(tmp_path, tiny_model):
    path = save_checkpoint(tmp_path / "m.pt", tiny_model, extra={"step": 7})
    loaded = load_checkpoint(path)
    assert loaded.config == tiny_model.config
    x = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        assert torch.equal(loaded(x, CAM)["depth"], tiny_model(x, CAM)["depth"])


def test_a_checkpoint_carries_its_recommended_gate_and_a_bad_one_is_refused(tmp_path, tiny_model):
    assert load_checkpoint(save_checkpoint(tmp_path / "none.pt", tiny_model)).recommended_gate is None
    tiny_model.recommended_gate = 0.2
    try:
        path = save_checkpoint(tmp_path / "gated.pt", tiny_model)
    finally:
        tiny_model.recommended_gate = None
    assert load_checkpoint(path).recommended_gate == 0.2
    data = torch.load(path, weights_only=True)
    data["recommended_gate"] = -0.2
    torch.save(data, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="recommended_gate must be a positive"):
        load_checkpoint(tmp_path / "bad.pt")


def test_fp16_checkpoint_loads_close_to_float(tmp_path, tiny_model):
    loaded = load_checkpoint(save_checkpoint(tmp_path / "half.pt", tiny_model, half=True))
    x = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x, CAM)["depth"], tiny_model(x, CAM)["depth"], rtol=2e-2, atol=0)


def test_missing_foreign_and_mismatched_checkpoints_fail_clearly(tmp_path, tiny_model):
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "nope.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="is not a GVDepth checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        load_checkpoint(tmp_path / "garbage.pt")

    path = save_checkpoint(tmp_path / "v.pt", tiny_model)
    data = torch.load(path, weights_only=True)
    data["format_version"] = 99
    torch.save(data, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="format version 99"):
        load_checkpoint(tmp_path / "future.pt")

    other = build_model(backbone="tiny", encoder_weights=None, decoder_channels=(8, 8, 8, 8))
    data = torch.load(path, weights_only=True)
    data["state_dict"] = other.state_dict()
    torch.save(data, tmp_path / "wrong_arch.pt")
    with pytest.raises(CheckpointError, match="do not match the architecture"):
        load_checkpoint(tmp_path / "wrong_arch.pt")

    with pytest.raises(CheckpointError, match="representation='fusion', expected 'vertical'"):
        load_checkpoint(path, expect={"representation": "vertical"})


def test_the_bundled_model_loads_offline_and_runs(monkeypatch):
    """Only that it is there, fp16, the documented architecture and runnable: never its accuracy."""
    import socket

    from gvdepth_core.inference.checkpoint import BUNDLED_CHECKPOINT, bundled_checkpoint

    if bundled_checkpoint() is None:
        pytest.skip("no bundled model in this checkout")
    monkeypatch.setattr(socket.socket, "connect", lambda *a, **k: (_ for _ in ()).throw(AssertionError("network")))
    data = torch.load(BUNDLED_CHECKPOINT, weights_only=True)
    assert all(v.dtype == torch.float16 for v in data["state_dict"].values() if v.is_floating_point())
    assert BUNDLED_CHECKPOINT.stat().st_size < 10_000_000
    model = load_checkpoint(BUNDLED_CHECKPOINT, expect={"representation": "fusion", "backbone": "tf_efficientnet_lite0",
                                                        **WIDTHS["wide"]})
    assert model.recommended_gate == 0.2, "the card's and README's gate"
    with torch.no_grad():
        out = model(torch.rand(1, 3, 96, 320), CAM)
    assert torch.isfinite(out["depth"]).all() and (out["depth"] > 0).all()
    assert (BUNDLED_CHECKPOINT.parent / "MODEL_CARD.md").is_file()


def test_a_checkpoint_records_its_resolution_band_and_older_files_get_the_stated_fallback(tmp_path, tiny_model):
    from gvdepth_core.inference.checkpoint import LEGACY_BAND, read_checkpoint
    from gvdepth_core.inference.resolution import ResolutionBand

    band = ResolutionBand((96, 384), 192)
    loaded = load_checkpoint(save_checkpoint(tmp_path / "banded.pt", tiny_model, resolution=band))
    assert loaded.resolution == band and loaded.resolution.source == "checkpoint"
    assert loaded.resolution.contains(375) and not loaded.resolution.contains(400)

    # a file from before the field: the band of its training config, else the legacy default
    data = read_checkpoint(tmp_path / "banded.pt")
    del data["resolution"]
    data["extra"] = {"train_config": {"height_range": [64, 128]}}
    torch.save(data, tmp_path / "old_with_config.pt")
    old = load_checkpoint(tmp_path / "old_with_config.pt").resolution
    assert (old.train_heights, old.inference_height, old.source) == ((64, 128), 128, "train_config.height_range")
    data["extra"] = {}
    torch.save(data, tmp_path / "old_bare.pt")
    bare = load_checkpoint(tmp_path / "old_bare.pt").resolution
    assert (bare.train_heights, bare.inference_height, bare.source) == (LEGACY_BAND, LEGACY_BAND[1], "legacy default")
    with pytest.raises(ValueError, match="increasing"):
        ResolutionBand((200, 100), 150)


def test_a_checkpoint_from_before_relative_vertical_rows_keeps_its_absolute_parameterisation(tmp_path):
    """Files written before ``vertical_row`` existed were trained with the absolute C_Y sigmoid: loading one
    must give that model (same outputs), not reinterpret its head as relative offsets."""
    from gvdepth_core.inference.checkpoint import read_checkpoint

    torch.manual_seed(0)
    absolute = build_model(backbone="tiny", encoder_weights=None, vertical_row="absolute").eval()
    data = read_checkpoint(save_checkpoint(tmp_path / "abs.pt", absolute))
    del data["config"]["vertical_row"]
    torch.save(data, tmp_path / "old.pt")
    loaded = load_checkpoint(tmp_path / "old.pt")
    assert loaded.config.vertical_row == "absolute"
    x = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        assert torch.equal(loaded(x, CAM)["depth_vertical"], absolute(x, CAM)["depth_vertical"])
    assert build_model(backbone="tiny", encoder_weights=None).config.vertical_row == "relative"

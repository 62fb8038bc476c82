import socket

import pytest
import torch

from gvdepth_core.model.encoders import (build_encoder, import_timm, lite0_weights_path, load_lite0_imagenet_state,
                                         remap_lite0_state_dict)


@pytest.fixture(scope="module")
def reference_lite0():
    lite = pytest.importorskip("efficientnet_lite_pytorch", reason="reference EfficientNet-Lite package not installed")
    return lite.EfficientNet.from_pretrained("efficientnet-lite0", weights_path=str(lite0_weights_path())).eval()


def test_remapped_timm_lite0_gives_the_original_imagenet_logits(reference_lite0):
    timm = import_timm()
    model = timm.create_model("tf_efficientnet_lite0", pretrained=False).eval()
    model.load_state_dict(load_lite0_imagenet_state(model), strict=True)
    torch.manual_seed(0)
    x = torch.randn(2, 3, 224, 224)
    with torch.no_grad():
        expected, got = reference_lite0(x), model(x)
    assert expected.abs().max() > 1.0, "reference logits look untrained"
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=0)
    # a natural-ish input gives the same top classes
    assert torch.equal(got.topk(5).indices, expected.topk(5).indices)


def test_features_only_encoder_carries_the_imagenet_weights(reference_lite0):
    """The decoder's encoder (features_only) gets the same weights: its stem output equals the reference's."""
    encoder = build_encoder("tf_efficientnet_lite0", "imagenet").eval()
    x = torch.randn(1, 3, 192, 640)
    with torch.no_grad():
        feats = encoder(x)
        expected = reference_lite0._swish(reference_lite0._bn0(reference_lite0._conv_stem(x)))
        stem = encoder.body.bn1(encoder.body.conv_stem(x))  # timm's bn1 includes the activation
    assert [f.shape[1] for f in feats] == [16, 24, 40, 112, 320]
    torch.testing.assert_close(stem, expected, atol=1e-5, rtol=0)


def test_remap_rejects_weights_of_another_layout():
    with pytest.raises(KeyError, match="block 20"):
        remap_lite0_state_dict({"_blocks.20._bn0.weight": torch.zeros(1)}, [1, 2, 2, 3, 3, 4, 1])


def test_building_encoders_never_touches_the_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("an encoder tried to open a network connection")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    build_encoder("tf_efficientnet_lite0", "imagenet")
    build_encoder("tiny")


def test_convnext_loads_a_local_checkpoint(tmp_path):
    """The paper's ConvNeXt family: weights come from a user-given local file, checked by value."""
    timm = import_timm()
    source = timm.create_model("convnext_atto", pretrained=False, features_only=True)
    path = tmp_path / "convnext_atto.pth"
    torch.save({"state_dict": source.state_dict()}, path)
    encoder = build_encoder("convnext_atto", str(path))
    for key, value in source.state_dict().items():
        assert torch.equal(encoder.body.state_dict()[key], value), key
    assert encoder.reductions == [2, 4, 8, 16, 32]
    with pytest.raises(FileNotFoundError, match="encoder weights not found"):
        build_encoder("convnext_atto", str(tmp_path / "missing.pth"))
    with pytest.raises(ValueError, match="only bundled for tf_efficientnet_lite0"):
        build_encoder("convnext_atto", "imagenet")


@pytest.mark.slow
def test_convnext_large_builds_from_a_local_checkpoint(tmp_path):
    timm = import_timm()
    source = timm.create_model("convnext_large", pretrained=False, features_only=True)
    path = tmp_path / "convnext_large.pth"
    torch.save(source.state_dict(), path)
    encoder = build_encoder("convnext_large", str(path))
    key = "stages_3.blocks.2.conv_dw.weight"
    assert torch.equal(encoder.body.state_dict()[key], source.state_dict()[key])


def test_static_same_padding_matches_timm_on_even_inputs():
    timm = import_timm()
    torch.manual_seed(0)
    reference = timm.create_model("tf_efficientnet_lite0", pretrained=False, features_only=True).eval()
    encoder = build_encoder("tf_efficientnet_lite0").eval()
    encoder.body.load_state_dict(reference.state_dict())
    assert sum(type(m).__name__ == "EvenInputSameConv2d" for m in encoder.modules()) == 5
    x = torch.randn(1, 3, 96, 320)
    with torch.no_grad():
        for got, expected in zip(encoder(x), reference(x)):
            torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)

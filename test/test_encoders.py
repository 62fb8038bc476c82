import socket

import pytest
import torch

from gvdepth_core.model.encoders import (LITE_IMAGENET, build_encoder, import_timm, lite_weights_path,
                                         load_lite_imagenet_state, remap_lite_state_dict)


def reference_lite(backbone):
    lite = pytest.importorskip("efficientnet_lite_pytorch", reason="reference EfficientNet-Lite package not installed")
    name = f"efficientnet-lite{LITE_IMAGENET[backbone]}"
    return lite.EfficientNet.from_pretrained(name, weights_path=str(lite_weights_path(backbone))).eval()


@pytest.mark.parametrize("backbone", sorted(LITE_IMAGENET))
def test_remapped_timm_lite_gives_the_original_imagenet_logits(backbone):
    reference = reference_lite(backbone)
    timm = import_timm()
    model = timm.create_model(backbone, pretrained=False).eval()
    model.load_state_dict(load_lite_imagenet_state(model, backbone), strict=True)
    torch.manual_seed(0)
    size = reference._global_params.image_size  # its static 'same' padding is computed for this size
    x = torch.randn(2, 3, size, size)
    with torch.no_grad():
        expected, got = reference(x), model(x)
    assert expected.abs().max() > 1.0, "reference logits look untrained"
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=0)
    # a natural-ish input gives the same top classes
    assert torch.equal(got.topk(5).indices, expected.topk(5).indices)


@pytest.mark.parametrize("backbone, channels", [("tf_efficientnet_lite0", [16, 24, 40, 112, 320]),
                                                ("tf_efficientnet_lite1", [16, 24, 40, 112, 320]),
                                                ("tf_efficientnet_lite2", [16, 24, 48, 120, 352])])
def test_features_only_encoder_carries_the_imagenet_weights(backbone, channels):
    """The decoder's encoder (features_only) gets the same weights: its stem output equals the reference's."""
    reference = reference_lite(backbone)
    encoder = build_encoder(backbone, "imagenet").eval()
    x = torch.randn(1, 3, 192, 640)
    with torch.no_grad():
        feats = encoder(x)
        expected = reference._swish(reference._bn0(reference._conv_stem(x)))
        stem = encoder.body.bn1(encoder.body.conv_stem(x))  # timm's bn1 includes the activation
    assert [f.shape[1] for f in feats] == channels
    torch.testing.assert_close(stem, expected, atol=1e-5, rtol=0)


def test_remap_rejects_weights_of_another_layout():
    with pytest.raises(KeyError, match="block 20"):
        remap_lite_state_dict({"_blocks.20._bn0.weight": torch.zeros(1)}, [1, 2, 2, 3, 3, 4, 1])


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
    with pytest.raises(ValueError, match="only bundled for tf_efficientnet_lite0, tf_efficientnet_lite1, tf_efficientnet_lite2"):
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

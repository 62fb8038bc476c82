"""The one inference-height rule: parsing, resolving against a band, and the band's own checks."""
from __future__ import annotations

import pytest

from gvdepth_core.inference.resolution import MIN_ROWS, InferenceHeight, ResolutionBand, network_size


def test_the_band_checks_its_heights_and_the_training_config_uses_it():
    from gvdepth_core.training import TrainConfig

    assert ResolutionBand((96, 384), 192).contains(96) and not ResolutionBand((96, 384), 192).contains(385)
    for heights, preferred in (((16, 96), 64), ((96, 64), 64), ((96, 384), 16)):
        with pytest.raises(ValueError, match=f"at least {MIN_ROWS}|>= {MIN_ROWS}"):
            ResolutionBand(heights, preferred)
    with pytest.raises(ValueError, match="height_range"):
        TrainConfig.from_dict({"height_range": [16, 64], "data": [{"format": "synthetic"}]})
    with pytest.raises(ValueError, match="inference_height"):
        TrainConfig.from_dict({"inference_height": 8, "data": [{"format": "synthetic"}]})


def test_the_model_height_resolves_to_the_band_or_native_and_describes_itself():
    band = ResolutionBand((96, 384), 192)
    model, native, rows = InferenceHeight(), InferenceHeight.parse("native"), InferenceHeight.parse("256")
    assert (model.rows(band, 375), model.rows(None, 375), native.rows(band, 375), rows.rows(band, 375)) == (192, 375, 375, 256)
    assert (model.describe(band), model.describe(None), native.describe(band), rows.describe(band)) == \
        ("192", "native", "native", "256")
    assert InferenceHeight.parse(InferenceHeight(64)) == InferenceHeight(64)


def test_every_entry_point_takes_the_same_encoding(tmp_path):
    """The node parameter, the CLI flag and the Predictor accept and refuse the same values."""
    import argparse

    from gvdepth_ros import settings
    from gvdepth_ros.cli import _inference_height

    for good in (-1, 0, 32, 512):
        assert settings.validate("inference_height", good) is None
        assert _inference_height(str(good)) == good
    assert "outside [-1, 4096]" in settings.validate("inference_height", -2)
    for bad in (-2, 1, 31):
        if bad > 0:
            assert "inference height must be" in settings.validate("inference_height", bad)
        with pytest.raises(argparse.ArgumentTypeError, match="inference height"):
            _inference_height(str(bad))
    assert _inference_height("model") == -1 and _inference_height("native") == 0


def test_network_size_keeps_the_aspect_ratio_and_the_native_size():
    assert network_size(192, 375, 1242) == (192, 636)  # a KITTI frame at the default height
    assert network_size(160, 375, 1242) == (160, 530)
    assert network_size(375, 375, 1242) == (375, 1242)
    assert network_size(32, 1000, 10) == (32, 1)  # never zero columns

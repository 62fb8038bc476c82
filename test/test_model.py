import math
from pathlib import Path

import pytest
import torch

from gvdepth_core.geometry.formulas import Camera
from gvdepth_core.model import OUTPUT_NAMES, REPRESENTATIONS, ModelConfig, build_model

REPO = Path(__file__).resolve().parents[1]

CAM = Camera(300.0, 300.0, 160.0, 45.0, 333, 101, 1.65, math.radians(-0.66))


def run(model, height=101, width=333, camera=CAM, seed=0):
    torch.manual_seed(seed)
    image = torch.rand(1, 3, height, width)
    with torch.no_grad():
        return model(image, camera.tensor()[None])


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_every_representation_gives_positive_depth_at_an_odd_input_size(representation):
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None, representation=representation).eval()
    out = run(model)
    assert set(out) == set(OUTPUT_NAMES)
    for name in OUTPUT_NAMES:
        assert out[name].shape == (1, 1, 101, 333), name
    depth = out["depth"]
    assert torch.isfinite(depth).all() and (depth > 0).all()
    has_focal = representation in ("baseline", "focal", "fusion", "gedepth")
    has_vertical = representation in ("vertical", "fusion", "gedepth")
    assert torch.isfinite(out["depth_focal"]).all() == has_focal
    assert torch.isfinite(out["depth_vertical"]).all() == has_vertical


def test_fusion_weights_each_cue_by_the_other_cues_uncertainty():
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None).eval()
    with torch.no_grad():  # off the ground (a fresh head calls every pixel ground: see the test of that rule)
        model.vertical_branch.head.bias[0] = 1.0
    out = run(model)
    sf, sy = out["sigma_focal"], out["sigma_vertical"]
    # the fusion happens at H/2 before upsampling, so compare at the low-resolution grid through the same formula
    fused = (sy * out["depth_focal"] + sf * out["depth_vertical"]) / (sf + sy)
    lo = torch.minimum(out["depth_focal"], out["depth_vertical"])
    hi = torch.maximum(out["depth_focal"], out["depth_vertical"])
    assert ((out["depth"] >= lo - 1e-4) & (out["depth"] <= hi + 1e-4)).all()
    assert torch.allclose(out["depth"], fused, rtol=0.05)
    assert (sf > 0).all() and (sy > 0).all()


def test_vertical_cue_scales_exactly_with_camera_height():
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None).eval()
    low = run(model, camera=CAM.with_pose(height_m=1.2))
    high = run(model, camera=CAM.with_pose(height_m=2.4))
    torch.testing.assert_close(high["depth_vertical"], 2.0 * low["depth_vertical"], rtol=1e-5, atol=0)
    torch.testing.assert_close(high["canonical_vertical"], low["canonical_vertical"], rtol=0, atol=1e-4)
    torch.testing.assert_close(high["depth_focal"], low["depth_focal"], rtol=1e-6, atol=0)


def test_the_ground_embedding_reaches_the_output():
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None).eval()
    a = run(model, camera=CAM.with_pose(pitch_rad=-0.05))
    b = run(model, camera=CAM.with_pose(pitch_rad=0.03))
    assert not torch.allclose(a["canonical_focal"], b["canonical_focal"])
    torch.manual_seed(0)
    blind = build_model(backbone="tiny", encoder_weights=None, ground_embedding=False).eval()
    a = run(blind, camera=CAM.with_pose(pitch_rad=-0.05))
    b = run(blind, camera=CAM.with_pose(pitch_rad=0.03))
    assert torch.equal(a["canonical_focal"], b["canonical_focal"])


def test_eval_mode_is_deterministic_and_batch_independent():
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None).eval()
    first, second = run(model), run(model)
    for name in OUTPUT_NAMES:
        assert torch.equal(first[name], second[name]), name
    torch.manual_seed(0)
    image = torch.rand(2, 3, 64, 96)
    cams = torch.stack([CAM.tensor(), CAM.with_pose(height_m=2.0).tensor()])
    with torch.no_grad():
        both = model(image, cams)
        one = model(image[1:], cams[1:])
    torch.testing.assert_close(both["depth"][1:], one["depth"], rtol=1e-5, atol=1e-5)


def test_config_validates_and_round_trips():
    cfg = ModelConfig(backbone="tiny", decoder_channels=[8, 8, 8, 8])
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="representation must be one of"):
        ModelConfig(representation="stereo")
    with pytest.raises(ValueError, match="unknown model config keys: colour"):
        ModelConfig.from_dict({"colour": "red"})
    with pytest.raises(ValueError, match="decoder_channels needs 4 widths"):
        ModelConfig(decoder_channels=(8, 8))


def test_default_model_is_sized_for_a_cpu():
    from torch.utils.flop_counter import FlopCounterMode

    model = build_model(encoder_weights=None).eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        run(model, 192, 640, CAM.resize(640, 192))
    assert 3.0e9 < counter.get_total_flops() < 4.5e9


def test_the_wide_widths_are_the_bundled_recipes():
    """WIDTHS['wide'] names the widths the bundled model's config trains (configs are data; this keeps them one)."""
    import yaml

    from gvdepth_core.model.network import WIDTHS

    config = yaml.safe_load((REPO / "configs" / "gvdepth_lite0_kitti_wide_mixed.yaml").read_text())
    assert {k: tuple(v) for k, v in config["model"].items()} == WIDTHS["wide"]
    assert WIDTHS["default"] == {"decoder_channels": ModelConfig().decoder_channels,
                                 "unet_channels": ModelConfig().unet_channels}


def test_the_absolute_vertical_head_starts_at_the_depth_prior_for_any_camera():
    """With its head's weights zeroed, D_Y is the prior depth (20 m at the reference height) everywhere: the
    canonical cue starts where the direct heads do, whatever the camera."""
    for height_m, fy in ((1.65, 300.0), (2.2, 800.0)):
        torch.manual_seed(0)
        model = build_model(backbone="tiny", encoder_weights=None, representation="vertical",
                            vertical_row="absolute").eval()
        with torch.no_grad():
            model.vertical_branch.head.weight.zero_()
        cam = Camera(fy, fy, 160.0, 45.0, 333, 101, height_m, 0.0)
        depth = run(model, camera=cam)["depth_vertical"]
        torch.testing.assert_close(depth, torch.full_like(depth, 20.0 * height_m / 1.65), rtol=1e-4, atol=0)


def _ground_and_above(cam: Camera, model) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    from gvdepth_core.geometry.formulas import ground_depth_map

    depth = run(model, camera=cam)["depth_vertical"]
    ground = ground_depth_map(cam.tensor()[None], cam.height, cam.width)
    far = model.config.max_depth_m * cam.height_m / model.config.reference_height_m
    below = torch.isfinite(ground) & (ground < far) & (ground > cam.height_m / model.config.near_ratio)
    return depth, ground, below


@pytest.mark.parametrize("height_m,fy,pitch", [(1.65, 300.0, 0.0), (2.2, 800.0, -0.03), (0.4, 150.0, 0.02)])
def test_a_relative_vertical_row_of_zero_gives_the_analytic_ground_depth_on_any_camera(height_m, fy, pitch):
    """The relative C_Y parameterisation: an offset of zero (a head output far below zero) makes a pixel its own
    contact point, so D_Y is the ground-plane depth exactly at every output pixel below the far row, and the far
    bound above it; a positive offset is nearer (a point above its contact row)."""
    cam = Camera(fy, fy, 160.0, 45.0, 333, 101, height_m, pitch)
    model = build_model(backbone="tiny", encoder_weights=None, representation="vertical").eval()
    with torch.no_grad():
        model.vertical_branch.head.weight.zero_()
        model.vertical_branch.head.bias[0] = -40.0
    depth, ground, below = _ground_and_above(cam, model)
    assert below.sum() > 1000
    torch.testing.assert_close(depth[below], ground[below], rtol=1e-5, atol=0)
    far = model.config.max_depth_m * height_m / model.config.reference_height_m
    # above the far row the contact point is the far row: the far bound (exactly so at zero pitch)
    assert torch.allclose(depth[~below & ~(ground <= cam.height_m / model.config.near_ratio)], torch.tensor(far), rtol=1e-2)
    with torch.no_grad():
        model.vertical_branch.head.bias[0] = 0.0  # offset softplus(0)/20 = 0.035 in h/d: nearer everywhere
    nearer = run(model, camera=cam)["depth_vertical"]
    assert (nearer[below] < ground[below]).all()


def test_a_fresh_relative_vertical_head_starts_near_the_ground_plane():
    """At initialisation (zeroed weights, the default bias) every ground pixel is within 10% of its analytic
    depth: the vertical cue is right on the road from the first training step."""
    cam = Camera(300.0, 300.0, 160.0, 45.0, 333, 101, 1.65, 0.0)
    model = build_model(backbone="tiny", encoder_weights=None, representation="vertical").eval()
    with torch.no_grad():
        model.vertical_branch.head.weight.zero_()
    depth, ground, below = _ground_and_above(cam, model)
    ratio = depth[below] / ground[below]
    assert ratio.max() <= 1.0 and ratio.min() > 0.9


def test_a_fraction_vertical_row_moves_the_contact_a_fraction_of_the_way_to_the_near_bound():
    """``fraction`` C_Y: σ(y) → 0 is the pixel's own ground row (the analytic depth below the far row), σ(y) → 1
    the near bound, and in between h/d moves that fraction of the room left below the pixel; it starts 2% of the
    way."""
    from gvdepth_core.geometry.formulas import inverse_ground_ratio, pixel_grid, vct, vct_bounds

    cam = Camera(300.0, 300.0, 160.0, 45.0, 333, 101, 1.65, -0.02)
    model = build_model(backbone="tiny", encoder_weights=None, representation="vertical", vertical_row="fraction").eval()
    near = 1.0 / model.config.near_ratio
    with torch.no_grad():
        model.vertical_branch.head.weight.zero_()
    assert float(model.vertical_branch.head.bias[0].detach()) == pytest.approx(math.log(0.02 / 0.98))
    depth, ground, below = _ground_and_above(cam, model)
    _, v = pixel_grid(cam.height, cam.width, like=depth)
    own = inverse_ground_ratio(v, cam.tensor()[None]).expand_as(depth)[below]
    ratio_start = cam.height_m / depth[below]  # h/d = own + (near - own)·0.02 off the ground (no snap: > 3% of own)
    torch.testing.assert_close(ratio_start, own + (near - own) * 0.02, rtol=2e-3, atol=1e-5)
    for bias, expect in ((-40.0, "own"), (40.0, "near")):
        with torch.no_grad():
            model.vertical_branch.head.bias[0] = bias
        depth = run(model, camera=cam)["depth_vertical"]
        if expect == "own":
            torch.testing.assert_close(depth[below], ground[below], rtol=1e-5, atol=0)
        else:
            _, v_near = vct_bounds(cam.tensor()[None], model.config.far_ratio, model.config.near_ratio)
            torch.testing.assert_close(depth[below], vct(v_near, v, cam.tensor()[None]).expand_as(depth)[below],
                                       rtol=1e-4, atol=0)


def test_fusion_takes_the_vertical_cue_where_it_calls_the_pixel_ground_and_is_the_surer_cue():
    from gvdepth_core.model.network import fuse

    depth_f = torch.tensor([10.0, 10.0, 10.0, 10.0])
    depth_y = torch.tensor([20.0, 20.0, 20.0, 20.0])
    sigma_f = torch.tensor([1.0, 1.0, 1.0, 1.0])
    sigma_y = torch.tensor([0.5, 2.0, 0.5, 2.0])
    on_ground = torch.tensor([True, True, False, False])
    weighted = (sigma_y * depth_f + sigma_f * depth_y) / (sigma_f + sigma_y)
    fused = fuse(depth_f, sigma_f, depth_y, sigma_y, on_ground)
    assert fused[0] == 20.0  # ground, and the vertical cue is surer: exactly D_Y
    assert torch.equal(fused[1:], weighted[1:])  # the focal cue surer, or not ground: the weighted mean
    assert torch.equal(fuse(depth_f, sigma_f, depth_y, sigma_y), weighted)


def test_a_model_whose_vertical_cue_calls_everything_ground_publishes_the_vertical_depth_there():
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None).eval()  # fresh: every offset ≈ 1.2e-4 (ground)
    out = run(model)
    surer = out["sigma_vertical"] <= out["sigma_focal"]
    assert surer.any() and (~surer).any()
    assert torch.equal(out["depth"][surer], out["depth_vertical"][surer])
    with torch.no_grad():
        model.vertical_branch.head.bias[0] = 1.0  # offset softplus(20)/20 ≈ 1: nothing is ground any more
    out = run(model)
    sf, sy = out["sigma_focal"], out["sigma_vertical"]
    assert torch.allclose(out["depth"], (sy * out["depth_focal"] + sf * out["depth_vertical"]) / (sf + sy))


def test_pixels_the_vertical_cue_calls_ground_get_the_exact_ground_depth_and_still_train():
    from gvdepth_core.geometry.formulas import ground_depth_map

    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None).train()
    with torch.no_grad():
        model.vertical_branch.head.bias[0] = -0.2  # offset softplus(-4)/20 ≈ 9e-4: near ground, not on it
    image = torch.rand(1, 3, 101, 333)
    camera = CAM.tensor()[None]
    out = model(image, camera)
    ground = ground_depth_map(camera, 101, 333)
    below = torch.isfinite(ground) & (ground < 40.0)  # where 9e-4 is under 3% of the pixel's own h/d
    assert torch.allclose(out["depth_vertical"][below], ground[below], rtol=1e-5)
    # straight through: the depth loss still reaches the row channel, so training can lift obstacles off the ground
    out["depth_vertical"][below].sum().backward()
    assert model.vertical_branch.head.bias.grad[0].abs() > 0


def test_a_confident_ground_head_gives_the_analytic_ground_depth_and_a_fresh_one_changes_nothing():
    from gvdepth_core.geometry.formulas import ground_depth_map
    from gvdepth_core.model import network

    torch.manual_seed(0)
    plain = build_model(backbone="tiny", encoder_weights=None).eval()
    model = build_model(backbone="tiny", encoder_weights=None, ground_head=True).eval()
    model.load_state_dict(plain.state_dict(), strict=False)  # the same network, a head added
    before, fresh = run(plain), run(model)
    assert torch.equal(before["depth"], fresh["depth"])  # p = 0.018 at the start: below the threshold everywhere
    assert fresh["ground_logit"].shape == fresh["depth"].shape
    with torch.no_grad():
        model.ground_head.mix[-1].bias.fill_(10.0)  # sure everywhere
    out = run(model)
    ground = ground_depth_map(CAM.tensor()[None], 101, 333)
    below = torch.isfinite(ground) & (ground < 0.99 * 80.0)  # below the far row: the analytic depth is in range
    agrees = (before["depth"] / ground - 1).abs() <= network.GROUND_HEAD_AGREEMENT
    snapped, kept = below & agrees, ~(below & agrees)
    assert snapped.sum() > 1000 and (below & ~agrees).sum() > 1000  # both kinds of pixel are in the image
    assert torch.allclose(out["depth"][snapped], ground[snapped], rtol=1e-5)
    # above the far row, and where the fused depth is far from the plane's (a raised embankment), it is kept
    assert torch.equal(out["depth"][kept], before["depth"][kept])
    with pytest.raises(ValueError, match="ground_head needs the fusion"):
        build_model(backbone="tiny", encoder_weights=None, ground_head=True, representation="focal")

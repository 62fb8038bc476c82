import pytest
import torch

from gvdepth_core.model import OUTPUT_NAMES, build_model
from gvdepth_core.model.widen import check_widening, widen_state

NARROW = {"decoder_channels": (8, 8, 8, 8), "unet_channels": (8, 8, 8, 16)}
WIDE = {"decoder_channels": (16, 12, 8, 8), "unet_channels": (8, 12, 16, 24)}
CAMERA = torch.tensor([[60.0, 62.0, 48.0, 20.0, 1.65, 0.02]])


def narrow_model(representation="fusion"):
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None, representation=representation, **NARROW)
    with torch.no_grad():  # trained-looking weights: no zero biases, no unit BatchNorm statistics
        for name, tensor in model.state_dict().items():
            if tensor.is_floating_point():
                tensor.add_(0.1 * torch.randn_like(tensor))
                if "running_var" in name:
                    tensor.abs_().add_(0.5)
    return model.eval()


def wide_model(narrow, **overrides):
    torch.manual_seed(1)
    wide = build_model({**narrow.config.to_dict(), **WIDE, **overrides})
    state = widen_state(narrow.state_dict(), narrow.config, wide.state_dict(), wide.config, list(wide.encoder.channels))
    wide.load_state_dict(state)
    return wide.eval()


@pytest.mark.parametrize("representation", ["fusion", "gedepth"])
def test_a_widened_model_computes_what_the_narrow_one_did(representation):
    narrow = narrow_model(representation)
    wide = wide_model(narrow)
    assert sum(p.numel() for p in wide.parameters()) > 1.3 * sum(p.numel() for p in narrow.parameters())
    image = torch.rand(1, 3, 40, 96)
    with torch.no_grad():
        a, b = narrow(image, CAMERA), wide(image, CAMERA)
    for name in OUTPUT_NAMES:
        torch.testing.assert_close(b[name], a[name], rtol=1e-5, atol=1e-5, equal_nan=True, msg=name)


def test_the_new_channels_learn_from_the_first_step():
    narrow = narrow_model()
    wide = wide_model(narrow).train()
    wide(torch.rand(2, 3, 40, 96), CAMERA.repeat(2, 1))["depth"].mean().backward()
    # block 1 reads [block 0: 8 old + 8 new channels, lateral 1: 8 old + 4 new]; its old outputs' weights on the new
    # channels start at zero and get a gradient
    conv = wide.decoder.blocks[1][0]
    assert float(conv.weight.detach()[:8, 8:16].abs().max()) == 0.0
    assert float(conv.weight.grad[:8, 8:16].abs().sum()) > 0.0


def test_only_the_decoder_and_cue_widths_may_grow():
    narrow = narrow_model()
    with pytest.raises(ValueError, match="narrower"):
        check_widening(narrow.config, build_model({**narrow.config.to_dict(), "unet_channels": (8, 8, 4, 16)}).config)
    with pytest.raises(ValueError, match="backbone differs"):
        check_widening(narrow.config, build_model(**WIDE, encoder_weights=None).config)


def test_narrowing_a_widened_model_gives_the_narrow_model_back():
    """narrowed() keeps the leading channels: for a model just widened, the narrow one exactly (its outputs too)."""
    from gvdepth_core.model.widen import narrowed

    narrow = narrow_model()
    wide = wide_model(narrow)
    torch.manual_seed(5)
    student = build_model(narrow.config.to_dict())
    student.load_state_dict(narrowed(wide.state_dict(), wide.config, student))
    for key, tensor in narrow.state_dict().items():
        torch.testing.assert_close(student.state_dict()[key], tensor, msg=key)
    image = torch.rand(1, 3, 40, 96)
    with torch.no_grad():
        a, b = narrow.eval()(image, CAMERA), student.eval()(image, CAMERA)
    torch.testing.assert_close(b["depth"], a["depth"], rtol=1e-5, atol=1e-5, equal_nan=True)
    with pytest.raises(ValueError, match="narrower"):  # "narrowing" to a wider model is widening's job
        narrowed(narrow.state_dict(), narrow.config, wide)


def test_training_starts_a_narrower_model_from_a_wider_init(tmp_path):
    """A config with narrower widths than its init prunes the init (the student of a wider model)."""
    from gvdepth_core.inference.checkpoint import load_checkpoint, save_checkpoint
    from gvdepth_core.training import TrainConfig, train

    narrow = narrow_model()
    init = save_checkpoint(tmp_path / "wide.pt", wide_model(narrow))
    cfg = TrainConfig(model={"backbone": "tiny", "encoder_weights": None, **NARROW}, init=str(init),
                      data=[{"format": "synthetic", "preset": "kitti", "count": 2, "width": 96, "seed": 0}],
                      height_range=(32, 40), batch_size=1, accumulate=1, steps=1, lr=0.0, out_dir=str(tmp_path / "run"))
    result = train(cfg, progress=False)
    student = load_checkpoint(result.checkpoint)
    assert tuple(student.config.decoder_channels) == NARROW["decoder_channels"]
    conv = student.decoder.blocks[0][0].weight
    torch.testing.assert_close(conv, narrow.decoder.blocks[0][0].weight.to(conv.dtype), rtol=1e-3, atol=1e-3)

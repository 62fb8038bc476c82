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

import pytest

from gvdepth_core.inference.gate import MODEL_GATE, applied_gate


def test_minus_one_is_the_models_gate_zero_is_off_and_a_positive_value_is_itself():
    assert applied_gate(MODEL_GATE, 0.2) == 0.2
    assert applied_gate(MODEL_GATE, None) == 0.0, "a model without a recommendation publishes all"
    assert applied_gate(0.0, 0.2) == 0.0, "0 turns the model's gate off"
    assert applied_gate(0.5, 0.2) == 0.5, "an explicit value wins"
    with pytest.raises(ValueError, match="-1 .* 0 .* or positive"):
        applied_gate(-0.5, 0.2)

"""INT8 calibration and the onnxruntime-int8 backend (gvdepth_core/inference/quantize.py)."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from gvdepth_core.inference.checkpoint import BUNDLED_CHECKPOINT
from gvdepth_core.data import open_format
from gvdepth_core.inference.predictor import Predictor
from gvdepth_core.inference.quantize import (CALIBRATION_VERSION, CalibrationError, calibrate, calibration_path, int8_nodes,
                                   quantize_graph, read_calibration, spread_frames)
from gvdepth_core.training.data import training_frames


@pytest.fixture(scope="module")
def synthetic_frames():
    return open_format("synthetic", preset="kitti", count=3, width=320, seed=5)


@pytest.fixture()
def calibrated_tiny(tmp_path, tiny_checkpoint, synthetic_frames):
    checkpoint = shutil.copy(tiny_checkpoint, tmp_path / "tiny.pt")
    calibrate(checkpoint, [synthetic_frames[0], synthetic_frames[1]], rows=64, described=["a", "b"])
    return checkpoint


def test_the_calibration_lies_beside_the_checkpoint():
    assert calibration_path("/models/v2.pt").as_posix() == "/models/v2.int8.json"


def test_calibrate_records_its_checkpoint_frames_and_a_range_for_every_quantized_input(calibrated_tiny):
    record = read_calibration(calibrated_tiny)
    assert record["version"] == CALIBRATION_VERSION and record["rows"] == 64 and record["frames"] == ["a", "b"]
    assert record["checkpoint"] == "tiny.pt"
    import onnx

    from gvdepth_core.inference.checkpoint import load_checkpoint
    from gvdepth_core.inference.export import export_graph
    from gvdepth_core.model.graph import PredictionGraph

    graph = onnx.load_from_string(export_graph(PredictionGraph(load_checkpoint(calibrated_tiny), 80.0), ("maps",)))
    quantized, encoder = int8_nodes(graph)
    assert quantized and encoder and not set(quantized) & set(encoder)
    assert all("/encoder/" in name for name in encoder)
    int8 = onnx.load_from_string(quantize_graph(graph.SerializeToString(), record))
    ops = [n.op_type for n in int8.graph.node]
    assert ops.count("QuantizeLinear") > 0 and "DequantizeLinear" in ops


def test_the_encoder_stays_in_fp32(calibrated_tiny):
    """Every encoder convolution reads a float tensor that no DequantizeLinear produced (fp32 weights too)."""
    import onnx

    from gvdepth_core.inference.checkpoint import load_checkpoint
    from gvdepth_core.inference.export import export_graph
    from gvdepth_core.model.graph import PredictionGraph

    fp32 = export_graph(PredictionGraph(load_checkpoint(calibrated_tiny), 80.0), ("maps",))
    int8 = onnx.load_from_string(quantize_graph(fp32, read_calibration(calibrated_tiny)))
    dequantized = {o for n in int8.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    convs = [n for n in int8.graph.node if n.op_type == "Conv"]
    encoder = [n for n in convs if "/encoder/" in n.name]
    others = [n for n in convs if "/encoder/" not in n.name]
    assert encoder and not any(set(n.input[:2]) & dequantized for n in encoder)
    assert others and all(set(n.input[:2]) <= dequantized for n in others)


def test_a_missing_calibration_says_how_to_make_it(tmp_path, tiny_checkpoint):
    checkpoint = shutil.copy(tiny_checkpoint, tmp_path / "alone.pt")
    with pytest.raises(CalibrationError, match="gvdepth quantize"):
        read_calibration(checkpoint)
    with pytest.raises(CalibrationError, match="alone.int8.json"):
        Predictor(checkpoint, backend="onnxruntime-int8")


def test_a_calibration_of_another_checkpoint_or_format_is_refused(tmp_path, calibrated_tiny):
    other = tmp_path / "other.pt"
    other.write_bytes(calibrated_tiny.read_bytes() + b"\0")  # another file: its calibration must be its own
    shutil.copy(calibration_path(calibrated_tiny), calibration_path(other))
    with pytest.raises(CalibrationError, match="another checkpoint"):
        read_calibration(other)
    record = json.loads(calibration_path(calibrated_tiny).read_text())
    calibration_path(calibrated_tiny).write_text(json.dumps({**record, "version": 0}))
    with pytest.raises(CalibrationError, match="another format"):
        read_calibration(calibrated_tiny)
    calibration_path(calibrated_tiny).write_text("{not json")
    with pytest.raises(CalibrationError, match="not a calibration file"):
        read_calibration(calibrated_tiny)


def test_ranges_of_another_export_are_refused(calibrated_tiny):
    from gvdepth_core.inference.checkpoint import load_checkpoint
    from gvdepth_core.inference.export import export_graph
    from gvdepth_core.model.graph import PredictionGraph

    record = read_calibration(calibrated_tiny)
    record["ranges"]["data"] = {f"renamed_{k}": v for k, v in record["ranges"]["data"].items()}
    fp32 = export_graph(PredictionGraph(load_checkpoint(calibrated_tiny), 80.0), ("maps",))
    with pytest.raises(CalibrationError, match="another export"):
        quantize_graph(fp32, record)


def test_int8_needs_a_checkpoint_path_on_the_cpu(tiny_model, calibrated_tiny):
    with pytest.raises(ValueError, match="checkpoint path"):
        Predictor(tiny_model, backend="onnxruntime-int8")
    with pytest.raises(ValueError, match="CPU"):
        Predictor(calibrated_tiny, backend="onnxruntime-int8", device="cuda")


def test_spread_frames_spans_every_dataset(synthetic_frames):
    samples, described = spread_frames([synthetic_frames, synthetic_frames], 4, ["first", "second"])
    assert len(samples) == 4 and described[0] == "first frame 0" and described[-1] == "second frame 2"
    with pytest.raises(CalibrationError, match="no frames"):
        spread_frames([], 3)


def test_training_frames_refuse_a_recipe_of_synthetic_frames_only(tiny_checkpoint):
    with pytest.raises(CalibrationError, match="--data"):
        training_frames(tiny_checkpoint)


def test_the_bundled_calibration_is_the_bundled_models_and_int8_agrees_with_fp32():
    """The shipped calibration (measured on the bundled model's own KITTI training frames) belongs to the bundled
    checkpoint, and its INT8 graph moves the fused depth of a fixed synthetic frame by under 2% (median; the probe
    measured 0.6-0.7% on held-out city frames) and under 10% at the 95th percentile, with the same valid pixels
    within 1%."""
    if not BUNDLED_CHECKPOINT.is_file():
        pytest.skip("no bundled model in this checkout")
    record = read_calibration(BUNDLED_CHECKPOINT)
    assert record["rows"] == 192 and len(record["frames"]) >= 8
    sample = open_format("synthetic", preset="kitti", count=1, width=640, seed=3)[0]
    fp32 = Predictor(BUNDLED_CHECKPOINT, backend="onnxruntime").predict(sample.image, sample.camera).depth
    int8 = Predictor(BUNDLED_CHECKPOINT, backend="onnxruntime-int8").predict(sample.image, sample.camera).depth
    both = np.isfinite(fp32) & np.isfinite(int8)
    change = np.abs(int8[both] - fp32[both]) / fp32[both]
    assert np.median(change) < 0.02 and np.percentile(change, 95) < 0.10
    assert abs(np.isfinite(int8).mean() - np.isfinite(fp32).mean()) < 0.01
    assert np.median(change) > 0  # it is a different graph, not fp32 again


def test_quantize_command_writes_a_calibration(tmp_path, tiny_checkpoint):
    from gvdepth_ros.cli import main

    checkpoint = shutil.copy(tiny_checkpoint, tmp_path / "cli.pt")
    assert main(["quantize", str(checkpoint), "--data", "synthetic:kitti:2", "--count", "2", "--rows", "64"]) == 0
    record = read_calibration(checkpoint)
    assert record["rows"] == 64 and len(record["frames"]) == 2
    assert main(["quantize", str(tmp_path / "missing.pt")]) == 2

import pytest

from gvdepth_core.evaluation.benchmark import compare_latency, pareto_front
from gvdepth_core.model import build_model


def tiny(**widths):
    return build_model(backbone="tiny", encoder_weights=None, **widths)


def test_compare_latency_times_each_model_side_by_side_against_the_reference():
    models = {"narrow": tiny(), "wide": tiny(decoder_channels=(64, 64, 32, 16), unet_channels=(16, 32, 64, 64))}
    report = compare_latency(models, height=64, width=128, threads=1, rounds=2, runs=2)
    assert list(report) == ["narrow", "wide"]
    assert report["narrow"]["ratio"] == 1.0
    assert report["wide"]["gflops"] > report["narrow"]["gflops"] and report["wide"]["params"] > report["narrow"]["params"]
    assert all(r["median_ms"] > 0 and r["rounds"] == 2 for r in report.values())
    with pytest.raises(ValueError, match="reference 'other'"):
        compare_latency(models, reference="other")


def test_compare_latency_times_a_model_at_its_own_input_size():
    models = {"full": tiny(), "low": tiny()}
    report = compare_latency(models, height=64, width=128, sizes={"low": (32, 64)}, threads=1, rounds=1, runs=1)
    assert (report["full"]["height"], report["full"]["width"]) == (64, 128)
    assert (report["low"]["height"], report["low"]["width"]) == (32, 64)
    # the same weights at a quarter of the pixels: a quarter of the FLOPs
    assert report["low"]["gflops"] == pytest.approx(report["full"]["gflops"] / 4, rel=0.05)
    with pytest.raises(ValueError, match="not compared"):
        compare_latency(models, sizes={"other": (32, 64)})


def test_pareto_front_keeps_exactly_the_undominated_points():
    points = {"fast": (10.0, 0.30), "slow_better": (20.0, 0.20), "dominated": (25.0, 0.25), "tie_cost_worse": (10.0, 0.31),
              "best_and_slowest": (40.0, 0.10)}
    assert pareto_front(points) == ["fast", "slow_better", "best_and_slowest"]
    assert pareto_front({"a": (1.0, 1.0), "b": (1.0, 1.0)}) == ["a", "b"], "equal points do not dominate each other"


def test_compare_latency_times_a_calibrated_model_in_int8(tmp_path, tiny_checkpoint):
    """An INT8 row runs the quantized graph (and says so); asking for INT8 without a calibration is refused."""
    import shutil

    from gvdepth_core.evaluation.benchmark import run_model_benchmark
    from gvdepth_core.inference.checkpoint import load_checkpoint
    from gvdepth_core.data import open_format
    from gvdepth_core.inference.quantize import calibrate, read_calibration

    checkpoint = shutil.copy(tiny_checkpoint, tmp_path / "tiny.pt")
    calibrate(checkpoint, list(open_format("synthetic", preset="kitti", count=2, width=256, seed=2)), rows=64)
    model = load_checkpoint(checkpoint)
    models = {"fp32": model, "int8": model}
    report = compare_latency(models, height=64, width=128, calibrations={"int8": read_calibration(checkpoint)},
                             threads=1, rounds=1, runs=1)
    assert report["fp32"]["backend"] == "onnxruntime" and report["int8"]["backend"] == "onnxruntime-int8"
    assert report["int8"]["median_ms"] > 0
    with pytest.raises(ValueError, match="calibration"):
        run_model_benchmark(model, resolutions=[(64, 128)], backends=["onnxruntime-int8"], runs=1, threads=1)

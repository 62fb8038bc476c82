import numpy as np
import onnxruntime as ort
import torch

from gvdepth_core.inference.export import export_onnx
from gvdepth_core.geometry.formulas import Camera
from gvdepth_core.model import OUTPUT_NAMES, build_model


import pytest


@pytest.mark.parametrize("ground_head", [False, True])
def test_one_onnx_file_serves_two_cameras_and_sizes(tmp_path, ground_head):
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None, ground_head=ground_head).eval()
    if ground_head:  # sure of the ground everywhere: the snap to the analytic depth is in the graph too
        with torch.no_grad():
            model.ground_head.mix[-1].bias.fill_(10.0)
    path = tmp_path / "gvdepth.onnx"
    export_onnx(model, path, sample_height=96, sample_width=320)
    assert not model.training, "export must leave the model in eval mode"
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["image", "camera"]
    cameras = [Camera(721.0, 721.0, 609.0, 172.0, 1242, 375, 1.65, -0.0116).resize(320, 97),
               Camera(2180.0, 2180.0, 968.0, 608.0, 1936, 1216, 1.46, -0.009).resize(250, 157)]
    outputs = []
    for cam in cameras:
        image = torch.rand(1, 3, cam.height, cam.width)
        cam_t = cam.tensor()[None]
        got = session.run(None, {"image": image.numpy(), "camera": cam_t.numpy()})
        with torch.no_grad():
            expected = model(image, cam_t)
        for name, array in zip(OUTPUT_NAMES, got):
            np.testing.assert_allclose(array, expected[name].numpy(), rtol=1e-4, atol=1e-4 * float(expected[name].abs().max()))
        outputs.append(got[0])
    assert outputs[0].shape != outputs[1].shape


def test_the_exported_graph_is_cached_by_content_and_a_corrupt_cache_is_rebuilt(tmp_path, tiny_checkpoint, monkeypatch,
                                                                               caplog):
    import numpy as np

    from gvdepth_core.inference import export
    from gvdepth_core.geometry.formulas import Camera
    from gvdepth_core.inference.predictor import Predictor

    monkeypatch.setenv("GVDEPTH_CACHE_DIR", str(tmp_path / "cache"))
    image = np.random.default_rng(0).integers(0, 256, (48, 160, 3), dtype=np.uint8)
    camera = Camera(150.0, 150.0, 80.0, 24.0, 160, 48, 1.65, 0.0)
    first = Predictor(tiny_checkpoint, backend="onnxruntime", inference_height=0).predict(image, camera).depth
    [cached] = list((tmp_path / "cache").glob("*.onnx"))  # kept by the checkpoint's bytes, its facts beside it
    assert cached.with_suffix(".json").is_file()

    def no_export(*args, **kwargs):
        raise AssertionError("exported again although the cache holds the graph")
    monkeypatch.setattr(export, "export_graph", no_export)
    again = Predictor(tiny_checkpoint, backend="onnxruntime", inference_height=0).predict(image, camera).depth
    np.testing.assert_array_equal(np.nan_to_num(first), np.nan_to_num(again))
    monkeypatch.undo()
    monkeypatch.setenv("GVDEPTH_CACHE_DIR", str(tmp_path / "cache"))

    # another setting baked into the graph (max_depth) is another graph
    Predictor(tiny_checkpoint, backend="onnxruntime", inference_height=0, max_depth_m=30.0)
    assert len(list((tmp_path / "cache").glob("*.onnx"))) == 2

    cached.write_bytes(cached.read_bytes()[:1000])  # cut short
    with caplog.at_level("WARNING", logger="gvdepth.export"):
        rebuilt = Predictor(tiny_checkpoint, backend="onnxruntime", inference_height=0).predict(image, camera).depth
    assert "does not load" in caplog.text and cached.stat().st_size > 1000
    np.testing.assert_array_equal(np.nan_to_num(first), np.nan_to_num(rebuilt))


def test_a_cache_that_cannot_be_written_is_skipped_with_a_log_line(tmp_path, tiny_model, caplog):
    from gvdepth_core.inference.export import cached_graph
    from gvdepth_core.model import OnnxWrapper, OUTPUT_NAMES

    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    with caplog.at_level("WARNING", logger="gvdepth.export"):
        graph = cached_graph(OnnxWrapper(tiny_model), OUTPUT_NAMES, lambda data: data, directory=blocked)
    assert isinstance(graph, bytes) and len(graph) > 1000 and "cannot keep" in caplog.text

import numpy as np
import onnxruntime as ort
import torch

from gvdepth_core.export import export_onnx
from gvdepth_core.geometry import Camera
from gvdepth_core.model import OUTPUT_NAMES, build_model


def test_one_onnx_file_serves_two_cameras_and_sizes(tmp_path):
    torch.manual_seed(0)
    model = build_model(backbone="tiny", encoder_weights=None).eval()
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

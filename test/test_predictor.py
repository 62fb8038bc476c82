import numpy as np
import pytest

from gvdepth_core.geometry.formulas import Camera
from gvdepth_core.inference.predictor import InputError, Predictor, image_to_rgb

CAM = Camera(240.0, 240.0, 160.0, 50.0, 320, 100, 1.65, -0.01)


@pytest.fixture(scope="module")
def predictor(tiny_checkpoint):
    return Predictor(tiny_checkpoint, threads=1)


def frame(seed=0, shape=(100, 320, 3)):
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def test_prediction_maps_are_float32_at_input_resolution(predictor):
    pred = predictor.predict(frame(), CAM, "rgb8")
    for name in ("depth", "depth_focal", "depth_vertical", "sigma_focal", "sigma_vertical"):
        arr = getattr(pred, name)
        assert arr.dtype == np.float32 and arr.shape == (100, 320), name
    valid = np.isfinite(pred.depth)
    assert valid.mean() > 0.5 and (pred.depth[valid] > 0).all()


def test_encodings_agree(predictor):
    rgb = frame()
    a = predictor.predict(rgb, CAM, "rgb8").depth
    b = predictor.predict(np.ascontiguousarray(rgb[..., ::-1]), CAM, "bgr8").depth
    np.testing.assert_array_equal(a, b)
    grey = rgb[..., 0]
    c = predictor.predict(grey, CAM, "mono8").depth
    d = predictor.predict(grey.astype(np.uint16) * 257, CAM, "mono16").depth
    np.testing.assert_allclose(c, d, rtol=1e-4)  # the two scalings agree to float32 rounding only


@pytest.mark.parametrize("image, encoding, message", [
    (frame(), "rgba8", "unsupported encoding"),
    (frame(), "mono8", "must be H x W"),
    (frame().astype(np.uint16), "rgb8", "must be uint8"),
    (frame(shape=(1, 1, 3)), "rgb8", "outside 2x2"),
    (frame(shape=(90, 320, 3)), "rgb8", "but the camera is 320x100"),
])
def test_bad_input_is_rejected_with_a_reason(predictor, image, encoding, message):
    with pytest.raises(InputError, match=message):
        predictor.predict(image, CAM, encoding)


def test_inference_height_maps_intrinsics_and_returns_input_resolution(tiny_checkpoint):
    pred = Predictor(tiny_checkpoint, inference_height=48)
    cam = pred.inference_camera(CAM)
    assert (cam.width, cam.height) == (154, 48)
    assert cam.fy == pytest.approx(240.0 * 48 / 100)
    out = pred.predict(frame(), CAM)
    assert out.depth.shape == (100, 320)
    assert np.isfinite(out.depth).mean() > 0.5


def test_deterministic_and_backends_agree(tiny_checkpoint, predictor):
    ort = Predictor(tiny_checkpoint, backend="onnxruntime", threads=1)
    a, b = predictor.predict(frame(1), CAM), predictor.predict(frame(1), CAM)
    c = ort.predict(frame(1), CAM)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_allclose(c.depth, a.depth, rtol=1e-4)
    np.testing.assert_allclose(c.sigma_vertical, a.sigma_vertical, rtol=1e-4)


def test_max_depth_marks_far_pixels_invalid(tiny_checkpoint, predictor):
    limit = float(np.nanmedian(predictor.predict(frame(), CAM).depth))
    near = Predictor(tiny_checkpoint, max_depth_m=limit).predict(frame(), CAM)
    assert 0.2 < np.isnan(near.depth).mean() < 0.8
    assert np.nanmax(near.depth) <= limit


def test_image_to_rgb_scales_to_unit_range():
    rgb = image_to_rgb(np.full((4, 4), 65535, np.uint16), "mono16")
    assert rgb.shape == (4, 4, 3) and rgb.dtype == np.float32 and rgb.max() == 1.0


def test_full_resolution_maps_are_resampled_only_when_read(tiny_checkpoint):
    camera = Camera(fx=200.0, fy=200.0, cx=80.0, cy=30.0, width=160, height=60, height_m=1.6, pitch_rad=0.0)
    image = np.random.default_rng(0).integers(0, 255, (60, 160, 3), dtype=np.uint8)
    pred = Predictor(tiny_checkpoint, inference_height=32).predict(image, camera)
    assert pred.resampled_maps == ()
    assert pred.network_map("depth").shape == (32, pred.network_camera.width)
    assert pred.depth.shape == (60, 160) and pred.resampled_maps == ("depth",)
    assert pred.depth is pred.depth  # kept, not resampled again
    assert pred.sigma_vertical.shape == (60, 160) and pred.resampled_maps == ("depth", "sigma_vertical")
    pred.depth = np.ones((60, 160), np.float32)  # a caller may substitute a map
    assert (pred.depth == 1).all()


@pytest.mark.parametrize("backend", ["torch", "onnxruntime"])
def test_non_finite_non_positive_and_too_far_outputs_become_nan(backend):
    import torch

    values = torch.tensor([[np.inf, -1.0, 0.0, np.nan, 100.0, 5.0]] * 2)

    class Crafted(torch.nn.Module):  # a model whose every map is ``values``, whatever the input
        resolution = layout_prior = None  # a GVDepthModel's fields: no band, no prior

        def forward(self, image, camera):
            tie = 1.0 + 0.0 * (image.mean() + camera.sum())  # keeps both inputs in the exported graph
            return {name: (values * tie).expand(image.shape[0], 1, 2, 6) for name in
                    ("depth", "depth_focal", "depth_vertical", "sigma_focal", "sigma_vertical")}

    camera = Camera(fx=10.0, fy=10.0, cx=3.0, cy=0.5, width=6, height=2, height_m=1.6, pitch_rad=0.0)
    pred = Predictor(Crafted(), backend=backend, max_depth_m=80.0).predict(np.zeros((2, 6, 3), np.uint8), camera)
    nan = np.nan
    for name in ("depth", "depth_focal", "depth_vertical"):
        np.testing.assert_array_equal(pred.network_map(name)[0], [nan, nan, nan, nan, nan, 5.0])
    for name in ("sigma_focal", "sigma_vertical"):  # Σ has no max_depth
        np.testing.assert_array_equal(pred.network_map(name)[0], [nan, nan, nan, nan, 100.0, 5.0])


def test_image_to_rgb8_for_every_encoding():
    from gvdepth_core.inference.predictor import image_to_rgb8

    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    assert image_to_rgb8(rgb, "rgb8") is rgb
    np.testing.assert_array_equal(image_to_rgb8(rgb[..., ::-1], "bgr8"), rgb)
    mono16 = np.array([[0, 255], [256, 65535]], np.uint16)
    out = image_to_rgb8(mono16, "mono16")
    assert out.dtype == np.uint8 and out.shape == (2, 2, 3)
    np.testing.assert_array_equal(out[..., 1], [[0, 0], [1, 255]])
    np.testing.assert_array_equal(image_to_rgb8(np.array([[7, 9]], np.uint8), "mono8")[0, 1], [9, 9, 9])


def test_a_predictor_caps_numpys_blas_pool_at_one_thread(tiny_checkpoint):
    threadpoolctl = pytest.importorskip("threadpoolctl")

    def blas_threads():
        return [pool["num_threads"] for pool in threadpoolctl.threadpool_info() if pool["user_api"] == "blas"]

    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):  # restores the pools afterwards
        if not blas_threads() or max(blas_threads()) < 2:
            pytest.skip("numpy's BLAS has no thread pool of 2 here")
        Predictor(tiny_checkpoint, threads=1)
        assert blas_threads() and max(blas_threads()) == 1


def test_the_default_inference_height_is_the_models_and_a_height_outside_its_band_is_said_once(tmp_path, tiny_model):
    from gvdepth_core.inference.checkpoint import save_checkpoint
    from gvdepth_core.inference.resolution import InferenceHeight, ResolutionBand

    path = save_checkpoint(tmp_path / "banded.pt", tiny_model, resolution=ResolutionBand((48, 96), 64))
    said = []
    default = Predictor(path, warn=said.append)
    assert default.inference_height == InferenceHeight(-1) and default.inference_height.describe(default.band) == "64"
    pred = default.predict(frame(), CAM)
    assert pred.network_camera.height == 64 and pred.depth.shape == (100, 320)
    assert default.out_of_band is None and said == []

    native = Predictor(path, inference_height=0, warn=said.append)  # explicit native: 100 rows, outside
    assert native.inference_height.describe(native.band) == "native"
    native.predict(frame(), CAM)
    native.predict(frame(1), CAM)
    assert len(said) == 1 and "100 rows is outside the model's training band 48-96" in said[0]
    assert native.out_of_band == said[0]

    # one encoding everywhere: -1 = the model's, 0 = native, else rows (at least 32); words for the first two
    band = ResolutionBand((48, 96), 64)
    assert [InferenceHeight.parse(v).rows(band, 375) for v in (-1, "model", 0, "native", "256", 256)] == \
        [64, 64, 375, 375, 256, 256]
    for bad in (16, -2, "tall", 1.5, True):
        with pytest.raises((ValueError, TypeError), match="inference height"):
            InferenceHeight.parse(bad)
    with pytest.raises(ValueError, match="at least 32"):
        Predictor(path, inference_height=16)
    # a model without a band (built, never trained) runs at native size by default
    built = Predictor(tiny_model)
    assert built.band is None and built.inference_camera(CAM).height == CAM.height


def test_fused_sigma_lies_below_both_cues_and_gating_masks_by_relative_uncertainty(predictor):
    from gvdepth_core.inference.predictor import fused_sigma

    np.testing.assert_allclose(fused_sigma(np.array([1.0, 2.0, np.nan]), np.array([1.0, 6.0, 3.0])), [0.5, 1.5, 3.0])
    pred = predictor.predict(frame(), CAM)
    valid = np.isfinite(pred.depth)
    assert (pred.sigma[valid] <= np.minimum(pred.sigma_focal, pred.sigma_vertical)[valid] + 1e-6).all()
    threshold = float(np.nanmedian(pred.relative_uncertainty))
    gated = pred.gated_depth(threshold)
    kept = np.isfinite(gated)
    assert 0.4 < kept.sum() / valid.sum() < 0.6
    assert (pred.relative_uncertainty[kept] <= threshold).all()
    np.testing.assert_array_equal(pred.gated_depth(0.0), pred.depth)


@pytest.mark.parametrize("backend", ["onnxruntime", "onnxruntime-int8"])
def test_a_cached_graph_runs_without_importing_torch(tmp_path, tiny_checkpoint, backend):
    """Once a checkpoint's graph is exported (and quantized, for INT8), a new process predicts (and builds the node's
    modules and every per-frame output) without torch or timm, with the checkpoint's band and gate, and the same depth
    as the first start."""
    import json
    import os
    import shutil
    import subprocess
    import sys

    if backend == "onnxruntime-int8":
        from gvdepth_core.data import open_format
        from gvdepth_core.inference.quantize import calibrate

        tiny_checkpoint = shutil.copy(tiny_checkpoint, tmp_path / "tiny.pt")
        calibrate(tiny_checkpoint, list(open_format("synthetic", preset="kitti", count=2, width=320, seed=1)), rows=64)
    script = f"""
import json, sys
import numpy as np
import gvdepth_ros.node  # everything the node imports
from gvdepth_core.geometry.camera import Camera
from gvdepth_core.inference.predictor import Predictor
p = Predictor({str(tiny_checkpoint)!r}, backend={backend!r}, inference_height=64)
image = np.random.default_rng(0).integers(0, 256, (96, 320, 3), dtype=np.uint8)
pred = p.predict(image, Camera(300.0, 300.0, 160.0, 48.0, 320, 96, 1.65, 0.0))
depth = pred.depth
# every per-frame output the node makes: points (gated), the scan, the preview, the scan frame's transform
from gvdepth_core.inference.colour import colorize_depth
from gvdepth_core.inference.scan import ScanConfig, ground_from_optical, obstacle_scan
from gvdepth_core.geometry.transforms import quaternion_from_matrix
from gvdepth_ros.conversions import prediction_points
prediction_points(pred, image, "rgb8", max_relative_uncertainty=0.2, rgb=True)
obstacle_scan(pred.network_gated_depth(0.2), pred.network_camera, ScanConfig())
colorize_depth(depth)
quaternion_from_matrix(ground_from_optical(pred.camera)[:3, :3])
print(json.dumps({{"torch": "torch" in sys.modules, "timm": "timm" in sys.modules, "uses_torch": p.uses_torch,
                  "band": list(p.band.train_heights) if p.band else None, "depth": float(np.nanmean(depth))}}))
"""
    env = {**os.environ, "GVDEPTH_CACHE_DIR": str(tmp_path / "cache")}
    runs = [json.loads(subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                                      check=True).stdout.strip().splitlines()[-1]) for _ in range(2)]
    first, second = runs
    assert first["uses_torch"] and first["torch"]  # the first start exports the graph
    assert not second["uses_torch"] and not second["torch"] and not second["timm"]
    assert second["band"] == first["band"] and second["depth"] == pytest.approx(first["depth"], rel=1e-6)
    assert len(list((tmp_path / "cache").glob("checkpoint-*.json"))) == 1


def test_the_fused_sigma_is_kept_until_a_cue_sigma_is_substituted():
    from gvdepth_core.geometry.camera import Camera
    from gvdepth_core.inference.predictor import Prediction

    camera = Camera(100.0, 100.0, 4.0, 3.0, 8, 6, 1.65, 0.0)
    maps = {name: np.full((6, 8), value, np.float32) for name, value in
            (("depth", 10.0), ("depth_focal", 10.0), ("depth_vertical", 10.0), ("sigma_focal", 1.0), ("sigma_vertical", 1.0))}
    pred = Prediction(maps, camera, camera, 1.0)
    first = pred.sigma
    assert pred.sigma is first and np.allclose(first, 0.5)
    np.testing.assert_allclose(pred.relative_uncertainty, 0.05)
    pred.sigma_vertical = np.full((6, 8), 3.0, np.float32)
    np.testing.assert_allclose(pred.sigma, 0.75)
    pred.depth = np.full((6, 8), np.nan, np.float32)  # a substituted depth changes σ/D, not Σ
    assert np.isnan(pred.relative_uncertainty).all() and np.allclose(pred.sigma, 0.75)

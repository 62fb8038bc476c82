"""Real lenses (gvdepth_core/inference/rectify.py): a pinhole render distorted with known coefficients rectifies back."""
import numpy as np
import pytest

from gvdepth_core.inference.rectify import Lens, LensError, Rectifier, RectifierCache, distort_image

WIDTH, HEIGHT = 320, 200
K = [250.0, 0.0, 160.0, 0.0, 252.0, 98.0, 0.0, 0.0, 1.0]
P = [230.0, 0.0, 158.0, 0.0, 0.0, 231.0, 101.0, 0.0, 0.0, 0.0, 1.0, 0.0]
LENSES = {
    "plumb_bob": [-0.30, 0.10, 0.001, -0.001, 0.0],
    "rational_polynomial": [-0.30, 0.10, 0.001, -0.001, 0.01, 0.05, 0.01, 0.001],
    "equidistant": [0.05, 0.01, -0.01, 0.002],
}


def lens(model: str, R=None) -> Lens:
    return Lens.from_arrays(model, LENSES[model], K, R, P, WIDTH, HEIGHT)


@pytest.mark.parametrize("model", list(LENSES))
def test_a_distorted_pinhole_render_rectifies_back_to_half_a_pixel(model):
    # images whose values are their own pixel coordinates: after the round trip, value - coordinate is the error in px
    u, v = np.meshgrid(np.arange(WIDTH, dtype=np.float32), np.arange(HEIGHT, dtype=np.float32))
    rectifier = Rectifier(lens(model))
    distorted_u, distorted_v = distort_image(u, lens(model)), distort_image(v, lens(model))
    assert np.abs(distorted_u - u).max() > 5, "the lens moves pixels: otherwise the test proves nothing"
    back_u, back_v = rectifier.rectify(distorted_u), rectifier.rectify(distorted_v)
    # pixels whose samples reached outside the pinhole render (black there) are left out: a ones image tells them
    coverage = rectifier.rectify(distort_image(np.ones_like(u), lens(model)))
    inside = rectifier.valid & (coverage > 0.9999)
    assert inside.mean() > 0.8
    error = np.hypot(back_u - u, back_v - v)[inside]
    assert error.max() < 0.5 and np.median(error) < 0.1


def test_the_rectified_camera_is_p_and_the_rotation_r():
    angle = np.radians(2.0)
    R = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    rectifier = Rectifier(lens("plumb_bob", R.ravel()))
    camera = rectifier.camera(1.5, -0.02)
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (230.0, 231.0, 158.0, 101.0)
    assert (camera.height_m, camera.pitch_rad) == (1.5, -0.02)
    np.testing.assert_allclose(rectifier.rotation, R)


def test_a_smaller_image_of_the_same_camera_scales_k_and_p():
    full, half = Rectifier(lens("plumb_bob")), Rectifier(lens("plumb_bob"), WIDTH // 2, HEIGHT // 2)
    camera = half.camera(1.5, 0.0)
    assert (camera.width, camera.height) == (WIDTH // 2, HEIGHT // 2)
    assert camera.fx == pytest.approx(115.0) and camera.cx == pytest.approx((158.0 + 0.5) / 2 - 0.5)
    assert full.rectify(np.zeros((HEIGHT, WIDTH), np.uint8)).shape == (HEIGHT, WIDTH)
    with pytest.raises(LensError, match="image is 320x200"):
        half.rectify(np.zeros((HEIGHT, WIDTH), np.uint8))


def test_no_distortion_and_identity_r_is_no_lens_and_zero_r_or_p_fall_back():
    plain = Lens.from_arrays("plumb_bob", [0.0] * 5, K, [0.0] * 9, [0.0] * 12, WIDTH, HEIGHT)
    assert not plain.distorted
    assert plain.P == plain.K  # no rectified camera given: K's
    assert Lens.from_arrays("", [], K, None, None, WIDTH, HEIGHT).distorted is False


@pytest.mark.parametrize("model, d, match", [
    ("fisheye_kannala", [0.1, 0.0, 0.0, 0.0], "not supported"),
    ("plumb_bob", [0.1, 0.0, 0.0], "takes 4 or 5 or 8 coefficients"),
    ("equidistant", [0.1, 0.0, 0.0, 0.0, 0.0], "takes 4 coefficients"),
    ("plumb_bob", [float("nan"), 0, 0, 0, 0], "NaN"),
])
def test_a_lens_that_cannot_be_rectified_is_a_clear_error(model, d, match):
    with pytest.raises(LensError, match=match):
        Rectifier(Lens.from_arrays(model, d, K, None, P, WIDTH, HEIGHT))


@pytest.mark.parametrize("k, r, match", [([0.0] * 9, None, "positive focal"), (K, [2.0] + [0.0] * 8, "not a rotation")])
def test_a_bad_k_or_r_is_a_clear_error(k, r, match):
    with pytest.raises(LensError, match=match):
        Lens.from_arrays("plumb_bob", LENSES["plumb_bob"], k, r, P, WIDTH, HEIGHT)


def test_the_cache_builds_each_lens_once_and_keeps_the_newest():
    cache = RectifierCache(size=2)
    first = cache.get(lens("plumb_bob"), WIDTH, HEIGHT)
    assert cache.get(lens("plumb_bob"), WIDTH, HEIGHT) is first
    cache.get(lens("equidistant"), WIDTH, HEIGHT)
    cache.get(lens("rational_polynomial"), WIDTH, HEIGHT)
    assert cache.get(lens("plumb_bob"), WIDTH, HEIGHT) is not first  # the oldest went

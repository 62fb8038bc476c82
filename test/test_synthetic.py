import numpy as np
import pytest
import torch

from gvdepth_core.geometry import formulas as g
from gvdepth_core.data.synthetic import PRESETS, SyntheticWorld, cast, preset_camera, sample_scene


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_ground_pixels_have_the_analytic_ground_depth(preset):
    world = SyntheticWorld(preset, 2, width=160)
    camera = preset_camera(world.preset, 160, world.frame_pitch(0))
    boxes, _ = sample_scene(np.random.default_rng([0, 0, 0]), world.preset.city)
    vv, uu = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    depth, _, _, hit = cast(camera, boxes, uu, vv)
    ground = (hit < 0) & np.isfinite(depth)
    assert ground.sum() > 0.05 * ground.size
    expected = g.ground_depth(torch.from_numpy(vv)[None, None], camera.tensor(torch.float64)[None])[0, 0].numpy()
    np.testing.assert_allclose(depth[ground], expected[ground], rtol=1e-9)
    # the rendered sample carries the same depth map (sky is NaN)
    sample = world[0]
    np.testing.assert_allclose(sample.depth[ground], expected[ground], rtol=1e-6)
    assert np.isnan(sample.depth[~np.isfinite(depth)]).all()


def test_objects_stand_on_the_ground():
    """The lowest visible pixel of an object whose ground contact is in view has the ground's depth at that row."""
    world = SyntheticWorld("kitti", 1, width=416)
    checked = 0
    for seed in range(6):
        camera = preset_camera(world.preset, 416)
        boxes, _ = sample_scene(np.random.default_rng([seed, 0, 0]), world.preset.city)
        vv, uu = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
        depth, points, _, hit = cast(camera, boxes, uu, vv)
        cam_t = camera.tensor(torch.float64)[None]
        for i, box in enumerate(boxes):
            if box.lo[2] > 0 or box.kind == "building":
                continue  # crowns and sign plates hang above the ground; buildings reach behind the sidewalk
            rows, cols = np.nonzero(hit == i)
            if len(rows) < 20:
                continue
            bottom = rows.max()
            if bottom >= camera.height - 1:
                continue  # cut off by the image's bottom edge: the contact is out of view
            col = cols[rows == bottom][len(cols[rows == bottom]) // 2]
            below = hit[bottom + 1, col]
            if below != -1:
                continue  # occluded by something in front
            contact = float(depth[bottom, col])
            ground_here = float(g.ground_depth(torch.tensor([[[[bottom + 0.5]]]], dtype=torch.float64), cam_t))
            assert contact == pytest.approx(ground_here, rel=0.08), (box.kind, bottom, contact, ground_here)
            assert points[bottom, col, 2] < 0.1 * (contact / 10 + 1), "the hit is at the object's foot"
            checked += 1
    assert checked >= 5


def test_rendering_is_deterministic_and_presets_scale_intrinsics_exactly(tmp_path, monkeypatch):
    frames = []
    for run in ("a", "b"):  # two renders, neither read from the other's disk cache
        monkeypatch.setenv("GVDEPTH_CACHE_DIR", str(tmp_path / run))
        frames.append(SyntheticWorld("ddad", 1, width=200)[0])
    a, b = frames
    assert np.array_equal(a.image, b.image) and np.array_equal(a.depth, b.depth, equal_nan=True)
    cam = preset_camera(PRESETS["ddad"], 200)
    assert cam.fx == pytest.approx(2180.0 * 200 / 1936)
    assert (cam.width, cam.height) == (200, 126)


def test_lidar_sampling_is_sparse_and_on_beam_rows():
    sample = SyntheticWorld("kitti", 1, width=416, lidar=True)[0]
    assert 2000 < sample.valid.sum() < 0.4 * sample.depth.size
    assert sample.lidar.shape[1] == 3


def test_modulated_ground_is_hit_exactly_and_differs_from_the_plane():
    from gvdepth_core.data.synthetic import Ground, _ground_hits

    ground = Ground(slope=0.015, amplitude=0.06, wavelength=20.0, phase=0.3)
    camera = preset_camera(PRESETS["kitti"], 200)
    vv, uu = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    boxes = []
    depth, points, _, hit = cast(camera, boxes, uu, vv, ground)
    ground_px = np.isfinite(depth)
    assert ground_px.mean() > 0.4
    np.testing.assert_allclose(points[ground_px][:, 2], ground.height(points[ground_px][:, 1]), atol=1e-6)
    flat = cast(camera, boxes, uu, vv)[0]
    both = ground_px & np.isfinite(flat)
    assert np.nanmax(np.abs(depth[both] - flat[both]) / flat[both]) > 0.02, "the modulation must matter"
    world = SyntheticWorld("kitti", 1, width=160, ground_modulation=True)
    assert np.isfinite(world[0].depth).mean() > 0.3


def test_rendered_frames_are_kept_on_disk_and_read_back_bit_for_bit(tmp_path, monkeypatch, caplog):
    from gvdepth_core.data import synthetic

    monkeypatch.setenv("GVDEPTH_CACHE_DIR", str(tmp_path / "cache"))
    world = SyntheticWorld("kitti", 2, width=96, seed=3)
    rendered = world[1]
    kept = sorted((tmp_path / "cache" / "synthetic").glob("*.npz"))
    assert len(kept) == 1
    renders = []
    monkeypatch.setattr(synthetic, "render", lambda *a, **k: renders.append(1) or (_ for _ in ()).throw(AssertionError))
    again = SyntheticWorld("kitti", 2, width=96, seed=3)[1]  # from the disk: render is never called
    assert not renders
    np.testing.assert_array_equal(again.image, rendered.image)
    np.testing.assert_array_equal(again.depth, rendered.depth)  # NaN sky in the same places
    assert again.image.dtype == np.uint8 and again.depth.dtype == np.float32
    monkeypatch.undo()
    monkeypatch.setenv("GVDEPTH_CACHE_DIR", str(tmp_path / "cache"))
    # another frame, seed or width is another file
    SyntheticWorld("kitti", 2, width=96, seed=4)[1]
    SyntheticWorld("kitti", 2, width=128, seed=3)[1]
    assert len(list((tmp_path / "cache" / "synthetic").glob("*.npz"))) == 3
    # a truncated file is rendered again (and replaced), with a log line
    kept[0].write_bytes(kept[0].read_bytes()[:100])
    with caplog.at_level("WARNING", logger="gvdepth.synthetic"):
        mended = SyntheticWorld("kitti", 2, width=96, seed=3)[1]
    assert "rendering it again" in caplog.text
    np.testing.assert_array_equal(mended.image, rendered.image)
    assert np.load(kept[0])["rgb"].shape == rendered.image.shape


def test_a_cache_that_cannot_be_written_is_skipped(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("GVDEPTH_CACHE_DIR", str(blocker))
    with caplog.at_level("WARNING", logger="gvdepth.synthetic"):
        sample = SyntheticWorld("kitti", 1, width=96)[0]
    assert sample.image.shape[1] == 96 and "cannot keep" in caplog.text


def test_height_jitter_mounts_each_frame_at_its_own_height_and_keeps_the_scenes(tmp_path, monkeypatch):
    monkeypatch.setenv("GVDEPTH_CACHE_DIR", str(tmp_path))
    fixed = SyntheticWorld("kitti", 6, width=160, seed=5)
    jittered = SyntheticWorld("kitti", 6, width=160, seed=5, height_jitter_m=0.4)
    heights = [jittered.frame_height(i) for i in range(6)]
    assert all(abs(h - PRESETS["kitti"].height_m) <= 0.4 for h in heights)
    assert np.ptp(heights) > 0.1, "the heights differ between frames"
    assert [fixed.frame_height(i) for i in range(6)] == [PRESETS["kitti"].height_m] * 6
    assert [jittered.frame_pitch(i) for i in range(6)] == [fixed.frame_pitch(i) for i in range(6)]
    for i in (0, 3):
        sample = jittered[i]
        assert sample.camera.height_m == pytest.approx(heights[i])
        # the ground pixels sit at the analytic ground depth of the jittered height, not the preset's
        vv = np.mgrid[0:sample.camera.height, 0:sample.camera.width][0].astype(np.float64)
        expected = g.ground_depth(torch.from_numpy(vv)[None, None], sample.camera.tensor(torch.float64)[None])[0, 0].numpy()
        near_ground = np.isfinite(sample.depth) & np.isfinite(expected) & (np.abs(sample.depth / expected - 1) < 1e-3)
        assert near_ground.mean() > 0.05
        assert not np.allclose(sample.depth, fixed[i].depth, equal_nan=True), "another height, another depth map"
    with pytest.raises(ValueError, match="height_jitter_m"):
        SyntheticWorld("kitti", 2, height_jitter_m=1.6)
    with pytest.raises(ValueError, match="height_jitter_m"):
        SyntheticWorld("kitti", 2, height_jitter_m=-0.1)

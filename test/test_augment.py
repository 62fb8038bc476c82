"""Rotation homographies (gvdepth_core/training/augment.py): another pitch and roll of a real camera, exactly."""
import math

import numpy as np
import pytest

from gvdepth_core.geometry.camera import Camera
from gvdepth_core.data.base import Sample, SourceFrame
from gvdepth_core.training.augment import camera_rotation, rotated_view

CAMERA = Camera(400.0, 400.0, 319.5, 100.0, 640, 200, 1.6, math.radians(-1.0))


def ground_row(camera: Camera, depth: float) -> float:
    """The image row (from the top) at which the ground is ``depth`` away: the inverse of the analytic ground depth
    ``f h / ((v - c_y) cos θ - f sin θ)``."""
    return camera.cy + (camera.fy * camera.height_m / depth + camera.fy * math.sin(camera.pitch_rad)) / \
        math.cos(camera.pitch_rad)


def ground_sample() -> Sample:
    """GT on a column of ground points at 9-30 m, a textured image, one video source."""
    depth = np.full((CAMERA.height, CAMERA.width), np.nan, np.float32)
    for z in np.linspace(9, 30, 11):
        depth[int(round(ground_row(CAMERA, z))), 320] = z
    # the row is rounded: the GT is the depth of the point on that pixel's ray, which is on the ground only where the
    # ray meets it; use the exact ground depth of the rounded row instead
    rows, cols = np.nonzero(np.isfinite(depth))
    c, s = math.cos(CAMERA.pitch_rad), math.sin(CAMERA.pitch_rad)
    depth[rows, cols] = CAMERA.fy * CAMERA.height_m / ((rows - CAMERA.cy) * c - CAMERA.fy * s)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (CAMERA.height, CAMERA.width, 3), dtype=np.uint8)
    motion = np.eye(4)
    motion[2, 3] = -0.8
    source = SourceFrame(image.copy(), CAMERA, motion, 1, "next")
    return Sample("f", image, CAMERA, depth, 1, sources=[source])


@pytest.mark.parametrize("change_deg", [-2.0, 1.5, 3.0])
def test_a_ground_point_lands_on_the_analytic_row_of_the_new_pitch_with_its_depth(change_deg):
    sample = ground_sample()
    turned = rotated_view(sample, math.radians(change_deg))
    assert turned.camera.pitch_rad == pytest.approx(CAMERA.pitch_rad + math.radians(change_deg))
    rows, cols = np.nonzero(np.isfinite(turned.depth))
    assert len(rows) == 11 and (cols == 320).all()
    for row, depth in zip(rows, turned.depth[rows, cols]):
        # the point's depth moved with it: in the rotated camera it is the analytic ground at its new row (to the
        # rounding of the row: half a pixel of a ground row's depth)
        analytic = ground_row(turned.camera, float(depth))
        assert abs(analytic - row) <= 0.5 + 1e-6, (row, analytic)
    # a camera looking up sees the ground lower in the image
    before = np.nonzero(np.isfinite(sample.depth))[0]
    assert (np.sign(rows.mean() - before.mean()) == np.sign(change_deg))


def test_the_image_moves_by_the_rotation_homography_and_the_motion_turns_with_it():
    sample = ground_sample()
    change = math.radians(2.0)
    turned = rotated_view(sample, change)
    # a pitch by δ moves the principal point's content f tan δ rows down (to first order): look at the middle column
    shift = CAMERA.fy * math.tan(change)
    middle = sample.image[60:140, 300:340].astype(float)
    moved = turned.image[60 + int(round(shift)):140 + int(round(shift)), 300:340].astype(float)
    assert np.abs(moved - middle).mean() < np.abs(turned.image[60:140, 300:340].astype(float) - middle).mean() / 2
    R = camera_rotation(change)
    expected = sample.sources[0].source_from_target.copy()
    expected[:3, :3] = expected[:3, :3] @ R.T
    np.testing.assert_allclose(turned.sources[0].source_from_target, expected)
    # the ground normal [0, -cos θ, sin θ] in the old frame is the new pitch's in the rotated frame
    normal = np.array([0.0, -math.cos(CAMERA.pitch_rad), math.sin(CAMERA.pitch_rad)])
    new = CAMERA.pitch_rad + change
    np.testing.assert_allclose(R @ normal, [0.0, -math.cos(new), math.sin(new)], atol=1e-12)


def test_a_roll_turns_the_ground_across_the_image_and_leaves_the_pitch():
    sample = ground_sample()
    turned = rotated_view(sample, 0.0, math.radians(2.0))
    assert turned.camera.pitch_rad == CAMERA.pitch_rad
    rows, cols = np.nonzero(np.isfinite(turned.depth))
    # the column of ground points under the principal point tilts: farther points (higher rows) move sideways less
    assert cols.max() - cols.min() >= 2
    # REP-103 roll, positive lifts the camera's left: the up vector leans to the image's left (negative x)
    up = camera_rotation(0.0, math.radians(2.0)) @ np.array([0.0, -1.0, 0.0])
    assert up[0] < 0


def test_the_data_mix_turns_real_frames_and_leaves_synthetic_ones():
    from gvdepth_core.data.base import DepthDataset
    from gvdepth_core.training.config import TrainConfig
    from gvdepth_core.training.data import CachedSamples, micro_batch

    class Real(DepthDataset):
        format_name = "kitti-object"
        names = ["f"]

        def load(self, name):
            sample = ground_sample()
            sample.sources = None
            return sample

    class Rendered(Real):
        format_name = "synthetic"

    cfg = TrainConfig(batch_size=4, height_range=(64, 64), crop_range=(1.0, 1.0), rotation_deg=(3.0, 1.0),
                      rotation_probability=1.0, photometric=None, copy_paste=None)
    rng = np.random.default_rng(0)
    for dataset, turned in ((Real(), True), (Rendered(), False)):
        batch = micro_batch(CachedSamples([dataset], [1.0]), cfg, rng, None)
        pitches = batch.cameras[:, 5].numpy()
        assert (np.abs(pitches - CAMERA.pitch_rad) > 1e-6).all() == turned
        assert (np.abs(pitches - CAMERA.pitch_rad) <= math.radians(3.0) + 1e-6).all()


# ---- re-rendering at another mounting height (raised_view) ----
WALL_M, WALL_TOP_M, WALL_COLUMNS = 8.0, 1.2, (280, 360)


def world_texture(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """A smooth colour painted on the ground at (x, z) metres, so that a re-rendered pixel's colour says which
    ground point it shows."""
    return np.stack([128 + 100 * np.sin(x / 0.7), 128 + 100 * np.sin(z / 1.3), 128 + 60 * np.cos((x + z) / 2.1)], -1)


def ground_depth_of_rows(camera: Camera, rows: np.ndarray) -> np.ndarray:
    c, s = math.cos(camera.pitch_rad), math.sin(camera.pitch_rad)
    g = (rows - camera.cy) / camera.fy * c - s
    return np.where(g > 1e-6, camera.height_m / np.maximum(g, 1e-6), np.inf)


def wall_scene() -> Sample:
    """The ground everywhere below the horizon (textured by :func:`world_texture`) and a grey wall 8 m ahead,
    1.2 m high, over columns 280-360; the sky above. The surface depth is exact and dense (to 200 m); the GT is a
    LiDAR-like subset (every 4th row and 5th column)."""
    v, u = np.mgrid[0:CAMERA.height, 0:CAMERA.width].astype(np.float64)
    ground = ground_depth_of_rows(CAMERA, v)
    normal = np.array([0.0, -math.cos(CAMERA.pitch_rad), math.sin(CAMERA.pitch_rad)])
    wall_y = (v - CAMERA.cy) / CAMERA.fy * WALL_M
    wall_height = normal[1] * wall_y + normal[2] * WALL_M + CAMERA.height_m
    wall = (u >= WALL_COLUMNS[0]) & (u < WALL_COLUMNS[1]) & (wall_height >= 0) & (wall_height <= WALL_TOP_M)
    surface = np.where(wall, WALL_M, np.where(ground < 200, ground, np.nan)).astype(np.float32)
    finite = np.where(np.isfinite(ground), ground, 0.0)
    image = np.where(wall[..., None], 90.0, world_texture((u - CAMERA.cx) / CAMERA.fx * finite, finite))
    sky = ~np.isfinite(ground) & ~wall
    image[sky] = (200, 220, 255)
    depth = np.full(surface.shape, np.nan, np.float32)
    depth[::4, ::5] = surface[::4, ::5]
    return Sample("wall", np.clip(image, 0, 255).astype(np.uint8), CAMERA, depth, 1, sky=sky, surface_depth=surface)


def wall_depth(camera: Camera) -> float:
    """The wall's depth from ``camera`` (the scene's camera moved along the ground's normal, which the pitch tilts)."""
    return WALL_M - (camera.height_m - CAMERA.height_m) * math.sin(camera.pitch_rad)


def wall_rows(camera: Camera) -> tuple[float, float]:
    """The rows of the wall's top edge and of its foot in ``camera``."""
    normal = np.array([0.0, -math.cos(camera.pitch_rad), math.sin(camera.pitch_rad)])
    z = wall_depth(camera)
    # a point of the wall at height t: n·p + h = t with p = (0, y, z)  ->  y = (t - h - n_z z) / n_y
    rows = [camera.cy + camera.fy * (t - camera.height_m - normal[2] * z) / normal[1] / z for t in (WALL_TOP_M, 0.0)]
    return rows[0], rows[1]


@pytest.mark.parametrize("change_m", [-0.4, 0.3, 0.6])
def test_a_raised_camera_sees_each_ground_point_on_the_analytic_row_of_its_new_height(change_m):
    from gvdepth_core.training.augment import raised_view

    raised = raised_view(wall_scene(), change_m)
    assert raised.camera.height_m == pytest.approx(CAMERA.height_m + change_m)
    assert raised.camera.pitch_rad == CAMERA.pitch_rad and raised.sources is None
    rows, cols = np.nonzero(np.isfinite(raised.depth))
    on_ground = (cols < WALL_COLUMNS[0] - 3) | (cols >= WALL_COLUMNS[1] + 3)
    assert on_ground.sum() > 500
    depth = raised.depth[rows, cols].astype(np.float64)
    # each GT point's depth moved with it: in the new camera it is the analytic ground of its new row (to the
    # rounding of the row: half a pixel of the ground's depth there)
    analytic_rows = np.array([ground_row(raised.camera, d) for d in depth[on_ground]])
    assert np.abs(analytic_rows - rows[on_ground]).max() <= 0.5 + 1e-6
    # and the wall's points stay 8 m ahead, between its top edge and its foot in the new camera
    top, foot = wall_rows(raised.camera)
    wall = ~on_ground & (np.abs(depth - wall_depth(raised.camera)) < 1e-4)
    assert wall.sum() > 20 and (rows[wall] >= top - 1).all() and (rows[wall] <= foot + 1).all()
    # the colour of a seen ground pixel is the texture of the ground point the new camera looks at
    seen = np.isfinite(raised.surface_depth) & (np.abs(np.arange(CAMERA.width) - 320)[None, :] > 60)
    seen[:, :10] = seen[:, -10:] = False
    v, u = np.nonzero(seen & (np.arange(CAMERA.height)[:, None] > raised.camera.cy + 20))
    z = ground_depth_of_rows(raised.camera, v.astype(float))
    expected = world_texture((u - CAMERA.cx) / CAMERA.fx * z, z)
    assert np.abs(raised.image[v, u].astype(float) - expected).mean() < 6.0


def test_what_the_raised_camera_sees_behind_the_wall_is_masked_not_labelled():
    from gvdepth_core.training.augment import raised_view

    scene = wall_scene()
    raised = raised_view(scene, 0.3)
    # from 1.6 m the wall's top hides the ground 8-32 m ahead; from 1.9 m only 8-21.7 m: 21.7-32 m is new
    top = wall_rows(raised.camera)[0]
    hidden_until = ground_row(raised.camera, WALL_M * CAMERA.height_m / (CAMERA.height_m - WALL_TOP_M))
    rows = np.arange(int(math.ceil(hidden_until)) + 1, int(math.floor(top)) - 1)
    assert len(rows) >= 3
    new = np.ix_(rows, np.arange(WALL_COLUMNS[0] + 10, WALL_COLUMNS[1] - 10))
    assert not np.isfinite(raised.surface_depth[new]).any()
    assert not np.isfinite(raised.depth[new]).any() and not raised.sky[new].any()
    # the sky stays where it was, with its colour
    assert raised.sky[:5].all() and (raised.image[:5] == scene.image[:5]).all()


def test_a_lowered_camera_has_no_depth_below_the_old_images_bottom_edge():
    from gvdepth_core.training.augment import raised_view

    lowered = raised_view(wall_scene(), -0.4)
    # the new bottom rows look at ground nearer than the old bottom row saw
    nearest_seen = ground_depth_of_rows(CAMERA, np.array([CAMERA.height - 0.5]))[0]
    first_unseen = int(math.ceil(ground_row(lowered.camera, nearest_seen)))
    assert first_unseen < CAMERA.height - 3
    band = slice(first_unseen + 1, CAMERA.height)
    assert not np.isfinite(lowered.surface_depth[band]).any() and not np.isfinite(lowered.depth[band]).any()
    assert not lowered.sky[band].any()
    assert np.isfinite(lowered.surface_depth[first_unseen - 5, :WALL_COLUMNS[0]]).all()


def test_re_rendering_needs_a_surface_and_a_camera_above_the_ground():
    from dataclasses import replace

    from gvdepth_core.training.augment import raised_view

    with pytest.raises(ValueError, match="surface depth"):
        raised_view(replace(wall_scene(), surface_depth=None), 0.2)
    with pytest.raises(ValueError, match="under the ground"):
        raised_view(wall_scene(), -1.5)


def test_the_data_mix_re_renders_frames_with_a_surface_and_leaves_the_others():
    from gvdepth_core.data.base import DepthDataset
    from gvdepth_core.training.config import TrainConfig
    from gvdepth_core.training.data import CachedSamples, micro_batch

    class Surfaced(DepthDataset):
        format_name = "kitti-raw"
        names = ["wall"]

        def load(self, name):
            return wall_scene()

    class Sparse(Surfaced):
        def load(self, name):
            from dataclasses import replace
            return replace(wall_scene(), surface_depth=None)

    cfg = TrainConfig(batch_size=4, height_range=(64, 64), crop_range=(1.0, 1.0), height_change_m=(-0.3, 0.3),
                      height_change_probability=1.0, photometric=None, copy_paste=None)
    rng = np.random.default_rng(0)
    for dataset, raised in ((Surfaced(), True), (Sparse(), False)):
        heights = micro_batch(CachedSamples([dataset], [1.0]), cfg, rng, None).cameras[:, 4].numpy()
        assert (np.abs(heights - CAMERA.height_m) > 1e-6).all() == raised
        assert (np.abs(heights - CAMERA.height_m) <= 0.3 + 1e-6).all()
    with pytest.raises(ValueError, match="surfaces: true"):
        TrainConfig.from_dict({"data": [{"format": "kitti-raw", "drive": "d"}], "height_change_m": [-0.3, 0.3]})


def test_warped_and_filled_in_pixels_are_synthesised_and_no_photometric_target():
    from gvdepth_core.data.base import DepthDataset
    from gvdepth_core.training.augment import raised_view
    from gvdepth_core.training.config import TrainConfig
    from gvdepth_core.training.data import CachedSamples, micro_batch

    turned = rotated_view(ground_sample(), math.radians(3.0))
    # a camera pitched up sees above the old image's top edge: those rows are black and synthesised
    shift = int(CAMERA.fy * math.tan(math.radians(3.0)))
    middle = turned.synthesised[:, 300:340]  # (a homography: the corners move a little more)
    assert middle[:shift - 1].all() and not middle[shift + 2:].any()
    # everywhere: synthesised where the inverse homography falls outside the old image (to a pixel of its edge)
    K = CAMERA.K
    back = K @ camera_rotation(math.radians(3.0)).T @ np.linalg.inv(K)
    v, u = np.mgrid[0:CAMERA.height, 0:CAMERA.width]
    source = np.einsum("ij,jhw->ihw", back, np.stack([u, v, np.ones_like(u)]).astype(float))
    col, row = source[0] / source[2], source[1] / source[2]
    inside = (col > 0.5) & (col < CAMERA.width - 1.5) & (row > 0.5) & (row < CAMERA.height - 1.5)
    outside = (col < -1.5) | (col > CAMERA.width + 0.5) | (row < -1.5) | (row > CAMERA.height + 0.5)
    assert turned.synthesised[outside].all() and not turned.synthesised[inside].any()
    assert (turned.image[outside] == 0).all()
    raised = raised_view(wall_scene(), 0.3)
    np.testing.assert_array_equal(raised.synthesised, ~np.isfinite(raised.surface_depth) & ~raised.sky)

    class Video(DepthDataset):
        format_name = "kitti-raw"
        names = ["f"]

        def load(self, name):
            return ground_sample()

    keeps = {}
    for probability in (0.0, 1.0):
        cfg = TrainConfig(batch_size=1, height_range=(64, 64), crop_range=(1.0, 1.0), rotation_deg=(3.0, 0.0),
                          rotation_probability=probability, photometric=None, copy_paste=None,
                          loss_weights={"silog": 1.0, "photo": 1.0})
        batch = micro_batch(CachedSamples([Video()], [1.0]), cfg, np.random.default_rng(1), None)
        keeps[probability] = batch.video[0].keep.numpy()
    assert keeps[0.0].all() and 0.01 < 1 - keeps[1.0].mean() < 0.2


def test_a_raised_view_moves_its_video_motion_to_the_new_mounting():
    from dataclasses import replace

    from gvdepth_core.training.augment import raised_view

    motion = np.eye(4)
    motion[:3, 3] = (0.1, 0.0, -0.8)
    scene = replace(wall_scene(), sources=[SourceFrame(wall_scene().image, CAMERA, motion, 1, "next")])
    raised = raised_view(scene, 0.3)
    # a wall point in the new camera and in the old one: the source sees it at the same place either way
    old_point = np.array([0.2, 0.5, WALL_M, 1.0])
    normal = np.array([0.0, -math.cos(CAMERA.pitch_rad), math.sin(CAMERA.pitch_rad)])
    new_point = old_point.copy()
    new_point[:3] -= 0.3 * normal
    np.testing.assert_allclose(raised.sources[0].source_from_target @ new_point, motion @ old_point, atol=1e-12)

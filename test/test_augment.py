"""Rotation homographies (gvdepth_core/training/augment.py): another pitch and roll of a real camera, exactly."""
import math

import numpy as np
import pytest

from gvdepth_core.camera import Camera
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

"""gvdepth_core.training.warp and the photometric losses: a constructed scene (a ground plane and a box) seen from
two cameras under a known motion, ray-cast independently in each."""
import math

import numpy as np
import pytest
import torch

from gvdepth_core.geometry.poses import interpolate_pose
from gvdepth_core.geometry.formulas import Camera, rigid_transform
from gvdepth_core.training.losses import (UNSEEN_ERROR, ViewSynthesisConfig, photometric_error, reprojection_errors,
                                         smoothness_loss, view_synthesis_loss)
from gvdepth_core.training.warp import source_pixels, synthesize

CAMERA = Camera(120.0, 120.0, 79.5, 47.5, 160, 96, 1.5, 0.0)
#: the scene's surfaces in the target camera's optical frame: (normal, offset, bounds on the hit point)
GROUND = (np.array([0.0, -1.0, 0.0]), 1.5)  # n·X + d = 0: y = 1.5 (y points down)
BOX_FRONT = (np.array([0.0, 0.0, -1.0]), 9.0)  # z = 9, for |x| < 1.2 and 0 <= y <= 1.5
BOX_SIDE = (np.array([1.0, 0.0, 0.0]), -1.2)  # x = 1.2, for 9 <= z <= 12 and 0 <= y <= 1.5


def _inside(name, p):
    if name == "front":
        return (np.abs(p[..., 0]) <= 1.2) & (p[..., 1] >= 0) & (p[..., 1] <= 1.5)
    if name == "side":
        return (p[..., 2] >= 9) & (p[..., 2] <= 12) & (p[..., 1] >= 0) & (p[..., 1] <= 1.5)
    return np.ones(p.shape[:-1], bool)


def raycast(origin, directions):
    """The nearest scene point along rays (target frame): [..., 3] and the ray parameter (inf: no hit)."""
    best = np.full(directions.shape[:-1], np.inf)
    for name, (n, d) in (("ground", GROUND), ("front", BOX_FRONT), ("side", BOX_SIDE)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(origin @ n + d) / (directions @ n)
        hit = origin + t[..., None] * directions
        ok = (t > 1e-6) & _inside(name, hit)
        best = np.where(ok & (t < best), t, best)
    return origin + np.where(np.isfinite(best), best, 0)[..., None] * directions, best


def rays(camera, u, v):
    return np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)


def target_depth(camera=CAMERA):
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    points, t = raycast(np.zeros(3), rays(camera, u, v))
    return np.where(np.isfinite(t), points[..., 2], np.nan), u, v


#: the source camera 0.6 m ahead, 0.1 m to the right, turned 3° and pitched 1°: source_from_target
MOTION = np.linalg.inv(rigid_transform([0.1, 0.02, 0.6], [math.sin(math.radians(0.5)), math.sin(math.radians(1.5)), 0.0,
                                                          math.cos(math.radians(1.5))]))


def test_every_scene_pixel_lands_where_the_source_camera_sees_the_same_point():
    """To 1e-3 px: the warp's source pixel, ray-cast from the source camera (independently, in the target frame),
    hits the very point the target pixel sees, whenever nothing hides it from the source."""
    depth, u, v = target_depth()
    d = torch.from_numpy(np.nan_to_num(depth, nan=1.0))[None, None]
    cam = CAMERA.tensor(torch.float64)[None]
    us, vs, zs = (x[0, 0].numpy() for x in source_pixels(d, cam, torch.from_numpy(MOTION)[None], cam))
    target_from_source = np.linalg.inv(MOTION)
    origin = target_from_source[:3, 3]
    directions = rays(CAMERA, us, vs) @ target_from_source[:3, :3].T
    seen, _ = raycast(origin, directions)
    back_u = CAMERA.fx * seen[..., 0] / seen[..., 2] + CAMERA.cx
    back_v = CAMERA.fy * seen[..., 1] / seen[..., 2] + CAMERA.cy
    valid = np.isfinite(depth) & (zs > 0)
    error = np.hypot(back_u - u, back_v - v)[valid]
    visible = error < 0.5  # the rest is hidden from the source (behind the box) or outside its view
    assert visible.mean() > 0.9
    assert np.max(error[visible]) < 1e-3
    box = valid & (np.abs(depth - 9.0) < 1e-9)
    assert box.sum() > 100 and np.max(np.hypot(back_u - u, back_v - v)[box]) < 1e-3  # the box's front, every pixel


def _texture(points):
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    far = np.log(np.maximum(z, 1e-3))  # wavelengths that grow with distance: no aliasing on the far ground
    return np.stack([0.5 + 0.4 * np.sin(6 * far + 2.1 * x), 0.5 + 0.4 * np.cos(5 * far - 1.7 * y),
                     0.5 + 0.3 * np.sin(1.5 * x + 2.0 * y)], -1)


def render(camera, camera_from_target):
    """The textured scene seen by a camera at ``camera_from_target``: [1, 3, H, W]."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    target_from_camera = np.linalg.inv(camera_from_target)
    points, t = raycast(np.broadcast_to(target_from_camera[:3, 3], (3,)).copy(),
                        rays(camera, u, v) @ target_from_camera[:3, :3].T)
    image = np.where(np.isfinite(t)[..., None], _texture(points), 0.9)  # a pale sky
    return torch.from_numpy(image.transpose(2, 0, 1)[None].astype(np.float32))


def test_the_photometric_loss_is_least_at_the_true_metric_depth():
    depth, _, _ = target_depth()
    target, source = render(CAMERA, np.eye(4)), render(CAMERA, MOTION)
    cam = CAMERA.tensor()[None]
    sky = np.isnan(depth)
    d = torch.from_numpy(np.where(sky, 1e4, depth).astype(np.float32))[None, None]
    sources = [(source, cam, torch.from_numpy(MOTION).float()[None])]
    losses = {scale: float(view_synthesis_loss(d * scale, target, cam, sources, config=ViewSynthesisConfig(automask=False))[0])
              for scale in (0.8, 0.9, 1.0, 1.1, 1.25)}
    assert min(losses, key=losses.get) == 1.0, losses
    assert losses[1.0] < 0.92 * min(losses[0.8], losses[1.25])
    warped, valid = synthesize(source, d, cam, torch.from_numpy(MOTION).float()[None], cam)
    error = photometric_error(warped, target)[valid]
    assert float(error.median()) < 0.02  # bilinear resampling of a smooth texture, nothing more


def test_an_identity_motion_gives_back_the_image_and_automasking_drops_what_did_not_move():
    image = render(CAMERA, np.eye(4))
    cam = CAMERA.tensor()[None]
    same, valid = synthesize(image, torch.full((1, 1, 96, 160), 5.0), cam, torch.eye(4)[None], cam)
    assert valid.all() and torch.allclose(same, image, atol=1e-4)  # float32 back-projection round trip
    # a source identical to the target (a stopped car): every pixel is explained without motion, so none is used
    depth = torch.full((1, 1, 96, 160), 5.0)
    loss, used = view_synthesis_loss(depth, image, cam, [(image, cam, torch.from_numpy(MOTION).float()[None])])
    assert not used.any() and float(loss) == 0.0
    with pytest.raises(ValueError, match="4, 4"):
        source_pixels(depth, cam, torch.eye(3)[None], cam)


def test_smoothness_is_edge_aware_and_scale_free():
    image = torch.zeros(1, 3, 8, 8)
    image[..., 4:] = 1.0  # an edge between columns 3 and 4
    step = torch.ones(1, 1, 8, 8) * 10.0
    step[..., 4:] = 5.0
    assert float(smoothness_loss(step, image)) < 0.5 * float(smoothness_loss(step, torch.zeros(1, 3, 8, 8)))
    assert float(smoothness_loss(step * 3, image)) == pytest.approx(float(smoothness_loss(step, image)), rel=1e-5)


def test_pose_interpolation_is_halfway_in_position_and_rotation():
    a = np.eye(4)
    b = rigid_transform([2.0, 0.0, 0.0], [0.0, 0.0, math.sin(math.radians(10)), math.cos(math.radians(10))])
    mid = interpolate_pose(a, b, 0.5)
    assert np.allclose(mid[:3, 3], [1.0, 0, 0])
    assert math.degrees(math.atan2(mid[1, 0], mid[0, 0])) == pytest.approx(10.0)


def test_the_robust_parts_are_switches_minimum_mean_and_ssim_weight():
    depth, _, _ = target_depth()
    target, good = render(CAMERA, np.eye(4)), render(CAMERA, MOTION)
    cam = CAMERA.tensor()[None]
    d = torch.from_numpy(np.where(np.isnan(depth), 1e4, depth).astype(np.float32))[None, None]
    motion = torch.from_numpy(MOTION).float()[None]
    wrong = motion.clone()
    wrong[0, 0, 3] += 1.5  # a source given a motion it did not make: its pixels land elsewhere, some outside
    sources = [(good, cam, motion), (good, cam, wrong)]
    minimum = reprojection_errors(d, target, cam, sources)
    mean = reprojection_errors(d, target, cam, sources, minimum=False)
    alone = [reprojection_errors(d, target, cam, [source]) for source in sources]
    seen = (alone[0] < UNSEEN_ERROR) & (alone[1] < UNSEEN_ERROR)
    assert torch.allclose(minimum[seen], torch.minimum(alone[0], alone[1])[seen])
    assert torch.allclose(mean[seen], ((alone[0] + alone[1]) / 2)[seen], atol=1e-6)
    one = (alone[0] < UNSEEN_ERROR) & (alone[1] >= UNSEEN_ERROR)  # seen by one source only: its error, not halved
    assert one.any() and torch.allclose(mean[one], alone[0][one])
    assert float(mean[seen].median()) > 2 * float(minimum[seen].median())  # the minimum ignores the wrong source
    a, b = torch.rand(1, 3, 12, 12), torch.rand(1, 3, 12, 12)
    assert torch.allclose(photometric_error(a, b, ssim_weight=0.0), (a - b).abs().mean(1, keepdim=True))
    assert torch.allclose(photometric_error(a, b), 0.85 * photometric_error(a, b, 1.0) + 0.15 * photometric_error(a, b, 0.0))
    with pytest.raises(ValueError, match="ssim_weight"):
        ViewSynthesisConfig(ssim_weight=1.5)


def test_a_recipe_names_the_switches_and_a_wrong_one_is_refused(tmp_path):
    from gvdepth_core.training import TrainConfig

    base = {"data": [{"format": "synthetic", "preset": "kitti", "count": 2}]}
    assert TrainConfig.from_dict(base).view_synthesis_config() == ViewSynthesisConfig()
    cfg = TrainConfig.from_dict({**base, "view_synthesis": {"automask": False, "ssim_weight": 0.0}})
    assert cfg.view_synthesis_config() == ViewSynthesisConfig(automask=False, minimum=True, ssim_weight=0.0)
    with pytest.raises(ValueError, match="view_synthesis"):
        TrainConfig.from_dict({**base, "view_synthesis": {"auto_mask": False}})
    with pytest.raises(ValueError, match="ssim_weight"):
        TrainConfig.from_dict({**base, "view_synthesis": {"ssim_weight": -0.1}})

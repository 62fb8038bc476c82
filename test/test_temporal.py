"""gvdepth_core.temporal on constructed scenes with exact depth (test/scenes.py)."""
import numpy as np
import pytest

from gvdepth_core.geometry.camera import Camera
from gvdepth_core.temporal.depth_filter import DepthFilter, FilterConfig
from gvdepth_core.temporal.forward_warp import forward_warp
from gvdepth_core.temporal.motion_stereo import MotionStereo, StereoConfig
from gvdepth_core.temporal.visual_motion import VisualMotion

from scenes import pose, render, road, wall

CAMERA = Camera(fx=200.0, fy=200.0, cx=159.5, cy=59.5, width=320, height=120, height_m=1.65)
STEP_NS = 100_000_000  # 10 Hz


def relative(target_pose, source_pose):
    return np.linalg.inv(target_pose) @ source_pose


def noisy(depth, rng, relative_sigma):
    return (depth * np.exp(rng.normal(0.0, relative_sigma, depth.shape))).astype(np.float32)


# ---- the forward warp --------------------------------------------------------------------------------------------
def test_the_forward_warp_of_a_scene_lands_on_its_render_from_the_new_pose():
    scene = [road(), wall(30.0)]
    _, before = render(CAMERA, pose(), scene)
    _, after = render(CAMERA, pose(z=1.0, x=0.2), scene)
    warped, _ = forward_warp(before, CAMERA, relative(pose(z=1.0, x=0.2), pose()))
    both = np.isfinite(warped) & np.isfinite(after)
    assert both.mean() > 0.8
    assert np.median(np.abs(warped[both] / after[both] - 1)) < 0.01


def test_the_forward_warp_keeps_the_nearer_surface_and_leaves_the_disocclusion_empty():
    near = wall(5.0, seed=3, bounds=((-0.5, 0.5), (-0.5, 0.5)))
    scene = [near, wall(20.0)]
    _, before = render(CAMERA, pose(), scene)
    target = pose(x=0.6)
    warped, (carried,) = forward_warp(before, CAMERA, relative(target, pose()), before.copy())
    _, truth = render(CAMERA, target, scene)
    near_now = np.abs(truth - 5.0) < 1e-3
    assert np.nanmax(np.abs(warped[near_now] - 5.0)) < 1e-3  # the 20 m wall behind lands there too; 5 m wins
    assert np.allclose(carried[near_now], 5.0, atol=1e-3)  # carried values follow the winning point
    # the wall the near patch hid before: nothing to warp there
    uncovered = np.abs(truth - 20.0) < 1e-3
    hidden_before = uncovered & np.isnan(warped)
    assert hidden_before.sum() > 50
    assert np.all(np.isnan(warped[hidden_before]))


def test_the_forward_warp_is_the_identity_without_motion_and_refuses_bad_input():
    _, depth = render(CAMERA, pose(), [road(), wall(15.0)])
    warped, _ = forward_warp(depth, CAMERA, np.eye(4))
    assert np.array_equal(np.isnan(warped), np.isnan(depth))
    assert np.allclose(warped[np.isfinite(depth)], depth[np.isfinite(depth)], rtol=1e-6)
    with pytest.raises(ValueError, match="4x4"):
        forward_warp(depth, CAMERA, np.eye(3))
    with pytest.raises(ValueError, match="camera"):
        forward_warp(depth[:10], CAMERA, np.eye(4))


# ---- the filter ------------------------------------------------------------------------------------------------
def drive(scene, frames, speed_m=0.5, relative_sigma=0.1, config=None, seed=0, gray=False, bias=1.0):
    """Single-frame predictions (truth times ``bias`` with independent log-normal noise) of a forward drive, and
    the filter's."""
    rng = np.random.default_rng(seed)
    flt = DepthFilter(config or FilterConfig(stereo=None))
    out = []
    for k in range(frames):
        p = pose(z=k * speed_m)
        image, truth = render(CAMERA, p, scene)
        single = noisy(truth * bias, rng, relative_sigma)
        step = flt.update(single, relative_sigma * single, CAMERA, k * STEP_NS, p, image if gray else None)
        out.append((truth, single, step))
    return out


def log_error(depth, truth):
    both = np.isfinite(depth) & np.isfinite(truth)
    return float(np.mean(np.abs(np.log(depth[both] / truth[both]))))


def test_a_wall_and_the_road_seen_while_driving_converge_faster_than_single_frames_scatter():
    frames = drive([road(), wall(25.0)], 8)
    single = np.mean([log_error(s, t) for t, s, _ in frames[4:]])
    filtered = np.mean([log_error(step.depth, t) for t, _, step in frames[4:]])
    assert filtered < 0.6 * single, (filtered, single)
    errors = [log_error(step.depth, t) for t, _, step in frames]
    assert errors[-1] < errors[0] * 0.6  # it builds up over the frames
    assert frames[-1][2].history_share > 0.8 and frames[-1][2].age.max() >= 5
    # the published σ is the filtered one: smaller than the single frame's where there is history
    t, s, step = frames[-1]
    with_history = step.age > 3
    assert np.nanmedian(step.sigma[with_history] / step.depth[with_history]) < 0.06


def test_a_box_driving_towards_the_camera_keeps_its_single_frame_depth():
    """It comes towards the camera and crosses its path: where it is now and where it was, no trail."""
    box = wall(12.0, seed=5, bounds=((-0.8, 0.8), (-0.5, 1.65)))
    rng = np.random.default_rng(3)
    flt = DepthFilter(FilterConfig(stereo=None))
    for k in range(6):
        scene = [road(), box.moved(-1.5 * k, 0.4 * k), wall(40.0)]
        p = pose(z=0.5 * k)
        _, truth = render(CAMERA, p, scene)
        single = noisy(truth, rng, 0.03)
        step = flt.update(single, 0.03 * single, CAMERA, k * STEP_NS, p)
    on_box = np.abs(truth - (12.0 - 1.5 * 5 - 0.5 * 5)) < 1e-3
    assert on_box.sum() > 200
    # the box's pixels: the current prediction, not a blend with where it was (no trail)
    assert np.allclose(step.depth[on_box], single[on_box], rtol=1e-5)
    # where it was last frame and the far wall now shows: the wall's depth, not the box's
    _, before = render(CAMERA, pose(z=0.5 * 4), [road(), box.moved(-1.5 * 4, 0.4 * 4), wall(40.0)])
    uncovered = (np.abs(truth - (40.0 - 2.5)) < 1e-2) & (before < 10)
    assert uncovered.sum() > 50
    assert np.all(step.depth[uncovered] > 30)
    assert step.pixel_resets > 200


def test_a_still_camera_publishes_the_single_frame_and_fuses_nothing():
    rng = np.random.default_rng(1)
    flt = DepthFilter(FilterConfig())
    image, truth = render(CAMERA, pose(), [road(), wall(20.0)])
    for k in range(4):
        single = noisy(truth, rng, 0.1)
        step = flt.update(single, 0.1 * single, CAMERA, k * STEP_NS, pose(), image)
    assert step.still and step.stereo_pixels == 0
    assert np.array_equal(step.depth, single, equal_nan=True)
    # a stop longer than max_gap_s (4 s at a light), then driving on: the history is kept, not restarted
    for k in range(4, 44):
        step = flt.update(noisy(truth, rng, 0.1), 0.1 * single, CAMERA, k * STEP_NS, pose(), image)
    assert step.still and not step.reset
    _, ahead = render(CAMERA, pose(z=0.4), [road(), wall(20.0)])
    moved = flt.update(noisy(ahead, rng, 0.1), 0.1 * ahead, CAMERA, 44 * STEP_NS, pose(z=0.4), image)
    assert moved.reset == "" and moved.history_share > 0.5


def test_the_h_theta_ground_keeps_the_prediction_where_it_agrees_with_it():
    """A road seen by a camera whose poses are off (20% too long a step: a warped road lands rows off): where the
    prediction is the h/θ ground's depth the filter publishes it; with keep_ground off the bad history shows."""
    scene = [road(), wall(25.0, seed=2)]
    results = {}
    for keep in (0.05, 0.0):
        flt = DepthFilter(FilterConfig(stereo=None, keep_ground=keep))
        for k in range(4):
            _, truth = render(CAMERA, pose(z=0.5 * k), scene)
            step = flt.update(truth, 0.05 * truth, CAMERA, k * STEP_NS, pose(z=0.6 * k))
        results[keep] = (step, truth)
    (kept, truth), (drifted, _) = results[0.05], results[0.0]
    analytic = CAMERA.ground_depth(np.arange(CAMERA.height, dtype=np.float64))[:, None]
    on_road = np.isfinite(truth) & (np.abs(truth / analytic - 1) < 0.01)
    assert on_road.sum() > 1000
    np.testing.assert_allclose(kept.depth[on_road], truth[on_road], rtol=1e-6)
    assert np.median(np.abs(drifted.depth[on_road] / truth[on_road] - 1)) > 0.005  # the history's drift
    assert kept.history_share > 0 and drifted.history_share > kept.history_share  # the wall keeps its history


@pytest.mark.parametrize("case, expected", [("time jump", "time jump"), ("time back", "time went back"),
                                            ("no pose", "no motion"), ("u-turn", "large rotation"),
                                            ("pose jump", "pose jump")])
def test_the_state_restarts_on_a_jump_in_time_a_lost_pose_a_sharp_turn_or_a_jump_in_pose(case, expected):
    rng = np.random.default_rng(2)
    flt = DepthFilter(FilterConfig(stereo=None))
    scene = [road(), wall(20.0)]
    for k in range(3):
        _, truth = render(CAMERA, pose(z=0.5 * k), scene)
        flt.update(noisy(truth, rng, 0.1), 0.1 * truth, CAMERA, k * STEP_NS, pose(z=0.5 * k))
    stamp, p = 3 * STEP_NS, pose(z=1.5)
    if case == "time jump":
        stamp = 3 * STEP_NS + 2_000_000_000
    elif case == "time back":
        stamp = STEP_NS
    elif case == "no pose":
        p = None
    elif case == "pose jump":  # a localiser's correction, or a bag looping its poses
        p = pose(z=1.5 + 30.0)
    else:
        p = pose(z=1.5, yaw_deg=90.0)
    _, truth = render(CAMERA, p if p is not None else pose(z=1.5), scene)
    single = noisy(truth, rng, 0.1)
    step = flt.update(single, 0.1 * single, CAMERA, stamp, p)
    assert step.reset == expected
    assert np.array_equal(step.depth, single, equal_nan=True)  # no stale depth published
    assert step.history_share == 0.0 and not step.age.any()


def test_bad_configs_and_maps_are_refused():
    with pytest.raises(ValueError, match="reset_sigmas"):
        FilterConfig(reset_sigmas=0)
    with pytest.raises(ValueError, match="StereoConfig"):
        StereoConfig(window=4)
    with pytest.raises(ValueError, match="camera"):
        DepthFilter().update(np.ones((3, 3), np.float32), np.ones((3, 3), np.float32), CAMERA, 0, np.eye(4))


# ---- motion stereo ----------------------------------------------------------------------------------------------
def stereo_pair(scene, here, config):
    """Motion stereo holding the scene seen from the origin as its keyframe, and the scene's image and depth from
    ``here``."""
    key_image, _ = render(CAMERA, pose(), scene)
    image, truth = render(CAMERA, here, scene)
    stereo = MotionStereo(config)
    stereo.remember(key_image, CAMERA, pose())
    return stereo, image, truth


@pytest.mark.parametrize("search", ["wide", "band"])  # band: the prior ± 2.5σ, which covers this bias
def test_motion_stereo_pulls_a_biased_prior_to_the_true_depth(search):
    here = pose(x=0.5)
    stereo, image, truth = stereo_pair([wall(8.0, seed=7)], here, StereoConfig(scale=1, search=search))
    prior = np.log(truth * 1.25).astype(np.float32)  # the network's bias on the city's near obstacles
    variance = np.full(truth.shape, 0.1 ** 2, np.float32)
    valid = np.isfinite(truth)
    out, out_variance, pixels, baseline = stereo.refine(prior, variance, valid, image, CAMERA, here)
    assert baseline == pytest.approx(0.5)
    assert pixels > 0.3 * valid.sum()
    updated = out != prior
    before = np.abs(prior[updated] - np.log(truth[updated]))
    after = np.abs(out[updated] - np.log(truth[updated]))
    assert np.median(after) < 0.3 * np.median(before)
    assert np.all(out_variance[updated] < variance[updated])


@pytest.mark.parametrize("motion", ["rotation", "still"])
def test_pure_rotation_and_a_still_camera_add_no_motion_stereo_update(motion):
    here = pose(yaw_deg=3.0) if motion == "rotation" else pose()
    stereo, image, truth = stereo_pair([road(), wall(10.0, seed=7)], here, StereoConfig())
    prior = np.log(truth * 1.1).astype(np.float32)
    out, _, pixels, _ = stereo.refine(prior, np.full(truth.shape, 0.01, np.float32), np.isfinite(truth), image,
                                      CAMERA, here)
    assert pixels == 0 and np.array_equal(out, prior, equal_nan=True)


def test_near_the_epipole_of_a_forward_move_motion_stereo_does_not_update():
    here = pose(z=0.5)
    stereo, image, truth = stereo_pair([wall(15.0, seed=8)], here, StereoConfig(scale=1))
    prior = np.log(truth).astype(np.float32)
    ok = stereo.match(prior, np.full(truth.shape, 0.05 ** 2, np.float32), np.isfinite(truth), image, CAMERA,
                      stereo._frames[0], relative(pose(), here))[2]
    rows, cols = np.mgrid[0:CAMERA.height, 0:CAMERA.width]
    near_epipole = np.hypot(rows - CAMERA.cy, cols - CAMERA.cx) < 20
    assert not ok[near_epipole].any()


@pytest.mark.parametrize("scale, at_most", [(1, 0.6), (2, 0.85)])  # at scale 2 a 320x120 scene matches on 160x60
def test_the_filter_with_motion_stereo_fixes_what_the_filter_alone_cannot_a_biased_network(scale, at_most):
    # the network's errors repeat frame to frame (a bias): averaging frames keeps it, triangulation does not
    scene = [road(), wall(9.0, seed=9, bounds=((-6, -1), (-4, 1.65))), wall(12.0, seed=4, bounds=((1, 6), (-4, 1.65)))]
    alone = drive(scene, 6, speed_m=0.4, relative_sigma=0.1, seed=5, bias=1.25)
    both = drive(scene, 6, speed_m=0.4, relative_sigma=0.1, seed=5, gray=True, bias=1.25,
                 config=FilterConfig(stereo=StereoConfig(scale=scale)))
    error_alone = np.mean([log_error(s.depth, t) for t, _, s in alone[2:]])
    error_both = np.mean([log_error(s.depth, t) for t, _, s in both[2:]])
    assert both[-1][2].stereo_pixels > 0 and both[-1][2].keyframe_baseline_m >= 0.3
    assert error_both < at_most * error_alone, (error_both, error_alone)


def test_the_keyframe_is_the_latest_far_enough_and_a_far_one_joins_it():
    stereo = MotionStereo(StereoConfig(scale=1, far_baseline_m=1.0))
    image = np.zeros((CAMERA.height, CAMERA.width), np.float32)
    for k in range(6):
        stereo.remember(image, CAMERA, pose(z=0.4 * k))
    here = pose(z=2.4)
    assert stereo.keyframe_for(here, CAMERA).world_from_camera[2, 3] == pytest.approx(2.0)
    assert stereo.keyframe_for(here, CAMERA, 1.0).world_from_camera[2, 3] == pytest.approx(1.2)
    assert stereo.keyframe_for(pose(z=9.0), CAMERA) is None  # every kept frame beyond max_baseline_m


# ---- ego-motion from the camera alone -------------------------------------------------------------------------
@pytest.mark.parametrize("forward_m, yaw_deg", [(0.8, 0.0), (0.5, 1.5)])
def test_visual_motion_recovers_a_known_translation_with_its_scale_from_the_ground(forward_m, yaw_deg):
    camera = Camera(fx=400.0, fy=400.0, cx=319.5, cy=119.5, width=640, height=240, height_m=1.65)
    scene = [road(seed=11), wall(25.0, seed=12)]
    before_image, before_depth = render(camera, pose(), scene)
    after_pose = pose(z=forward_m, yaw_deg=yaw_deg)
    after_image, _ = render(camera, after_pose, scene)
    motion = VisualMotion()
    assert motion.update(before_image, camera, before_depth).status == "first frame"
    step = motion.update(after_image, camera)
    assert step.status == "ok", step
    truth = relative(after_pose, pose())
    assert np.linalg.norm(step.current_from_previous[:3, 3]) == pytest.approx(forward_m, rel=0.02)
    direction = step.current_from_previous[:3, 3] / np.linalg.norm(step.current_from_previous[:3, 3])
    assert direction @ (truth[:3, 3] / np.linalg.norm(truth[:3, 3])) > 0.999
    assert step.ground_points >= 12


def test_visual_motion_says_still_for_a_camera_that_does_not_move():
    camera = Camera(fx=400.0, fy=400.0, cx=319.5, cy=119.5, width=640, height=240, height_m=1.65)
    image, depth = render(camera, pose(), [road(seed=11), wall(25.0, seed=12)])
    motion = VisualMotion()
    motion.update(image, camera, depth)
    step = motion.update(image, camera, depth)
    assert step.status == "still" and np.allclose(step.current_from_previous[:3, 3], 0)

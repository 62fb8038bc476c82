"""gvdepth_core.evaluation.video_metrics: TAE and the photometric error on a constructed sequence with a known answer (the
plane-and-box scene of test_warp, ray-cast from two camera poses), and on the real city drive."""
import numpy as np
import pytest

from gvdepth_core.data.base import Sample, SourceFrame
from gvdepth_core.evaluation.video_metrics import SequenceScorer, photometric_errors, video_summary, warped_abs_rel
from test_warp import CAMERA, MOTION, raycast, rays, render


def depth_seen_from(camera_from_target):
    """The scene's depth map from a camera at ``camera_from_target`` (NaN: sky)."""
    v, u = np.mgrid[0:CAMERA.height, 0:CAMERA.width].astype(np.float64)
    target_from_camera = np.linalg.inv(camera_from_target)
    points, t = raycast(target_from_camera[:3, 3].copy(), rays(CAMERA, u, v) @ target_from_camera[:3, :3].T)
    local = points @ camera_from_target[:3, :3].T + camera_from_target[:3, 3]
    return np.where(np.isfinite(t), local[..., 2], np.nan).astype(np.float32)


def _rgb8(tensor):
    return (tensor[0].numpy().transpose(1, 2, 0) * 255 + 0.5).astype(np.uint8)


def test_tae_is_zero_for_true_maps_and_the_scale_error_for_scaled_ones():
    first, second = depth_seen_from(np.eye(4)), depth_seen_from(MOTION)
    exact = warped_abs_rel(first, CAMERA, second, CAMERA, MOTION)
    assert exact < 0.03  # occlusion edges and the nearest-pixel lookup on the far ground only
    scaled = warped_abs_rel(first, CAMERA, second * 1.1, CAMERA, MOTION)
    assert scaled == pytest.approx(0.1 / 1.1 + exact, abs=0.02)
    assert warped_abs_rel(np.full_like(first, np.nan), CAMERA, second, CAMERA, MOTION) is None


def test_a_sequence_scores_the_photometric_error_and_tae_of_consecutive_frames():
    """Frame 1 is the scene from the moved camera; its previous frame (offset -1) is frame 0. The true maps explain
    the neighbour better than maps 20% too near, and give a smaller TAE."""
    images = [_rgb8(render(CAMERA, np.eye(4))), _rgb8(render(CAMERA, MOTION))]
    depths = [depth_seen_from(np.eye(4)), depth_seen_from(MOTION)]
    lidar = np.where(np.arange(CAMERA.height)[:, None] >= 60, depths[1], np.nan)  # a scan of the lower rows only
    frame_0 = Sample("0", images[0], CAMERA, depths[0], sources=[SourceFrame(images[1], CAMERA, MOTION, 1, "1")])
    frame_1 = Sample("1", images[1], CAMERA, lidar, sources=[SourceFrame(images[0], CAMERA, np.linalg.inv(MOTION), -1, "0")])
    scores = {}
    for scale in (1.0, 0.8):
        scorer = SequenceScorer()
        scores[scale] = [scorer.score(frame_0, depths[0]), scorer.score(frame_1, depths[1] * scale)]
    true, near = scores[1.0][1], scores[0.8][1]
    assert scores[1.0][0]["tae"] is None  # the first frame has no previous one
    assert true["tae"] < 0.03 and near["tae"] > 0.1
    assert true["photometric"] < near["photometric"] and true["photometric_above_lidar"] is not None
    assert true["photometric_above_lidar"] < near["photometric_above_lidar"]
    # a kept map of another frame (a gap in the stream) gives no TAE
    scorer = SequenceScorer()
    scorer.score(Sample("7", images[0], CAMERA, depths[0]), depths[0])
    assert scorer.score(frame_1, depths[1])["tae"] is None
    summary = video_summary([{"video": scores[1.0][0]}, {"video": true}])
    assert summary["tae_frames"] == 1 and summary["photometric_frames"] == 2
    assert photometric_errors(Sample("x", images[0], CAMERA, depths[0]), depths[0]) == \
        {"photometric": None, "photometric_above_lidar": None}


def test_evaluate_scores_a_drive_with_ego_motion_on_video(kitti_city_drive, tiny_checkpoint):
    from gvdepth_core.data.base import FrameRange
    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.evaluation.evaluate import evaluate
    from gvdepth_core.inference.predictor import Predictor
    from gvdepth_core.evaluation.scoring import format_report

    summary, _ = evaluate(Predictor(tiny_checkpoint, inference_height=64), FrameRange(KittiRaw(kitti_city_drive), 30, 32))
    video = summary["video"]
    assert video["photometric_frames"] == 3 and video["tae_frames"] == 2 and video["photometric_above_lidar"] > 0
    assert "above the LiDAR's top row" in format_report(summary)

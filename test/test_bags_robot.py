"""Bags recorded the way robots record them: CompressedImage, a real lens, the robot's description on /tf_static,
no LiDAR; and the sample bag's first run."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gvdepth_core.data.synthetic import SyntheticWorld
from gvdepth_core.inference.predictor import Predictor
from gvdepth_core.inference.rectify import Lens
from gvdepth_ros.bags.convert import robot_mounting, write_robot_bag, write_samples
from gvdepth_ros.bags.frames import BagError, BagSamples
from gvdepth_ros.bags.replay import Replay, ReplayOptions
from gvdepth_ros.cli import main

HEIGHT_M, PITCH_RAD = 1.659, math.radians(-0.7)


@pytest.fixture(scope="module")
def world():
    """A KITTI-like synthetic drive with a LiDAR, every frame at the same known mounting."""
    return SyntheticWorld("kitti", 3, width=416, seed=3, lidar=True, pitch_jitter_deg=0.0)


@pytest.fixture(scope="module")
def predictor(tiny_checkpoint):
    return Predictor(tiny_checkpoint, inference_height=96)


def plumb_bob(camera) -> Lens:
    """A real lens whose rectified camera is ``camera``: barrel distortion, K a little wider than P."""
    K = [camera.fx * 1.05, 0.0, camera.cx + 1.5, 0.0, camera.fy * 1.05, camera.cy - 1.0, 0.0, 0.0, 1.0]
    return Lens.from_arrays("plumb_bob", [-0.25, 0.07, 0.0005, -0.0005, 0.0], K, None,
                            [camera.fx, 0, camera.cx, 0, 0, camera.fy, camera.cy, 0, 0, 0, 1, 0],
                            camera.width, camera.height)


@pytest.fixture(scope="module")
def bags(world, tmp_path_factory):
    root = tmp_path_factory.mktemp("robot")
    mounting = robot_mounting(HEIGHT_M, PITCH_RAD, roll_rad=math.radians(0.4))
    paths = {"pinhole": root / "pinhole", "robot": root / "robot", "png": root / "png"}
    write_samples(world, paths["pinhole"], "mcap")
    write_robot_bag(world, paths["robot"], lens_of=plumb_bob, image_format="jpeg", mounting=mounting)
    write_robot_bag(world, paths["png"], lens_of=plumb_bob, image_format="png", mounting=mounting)
    return paths


def test_a_compressed_distorted_robot_bag_replays_like_the_pinhole_one(bags, predictor, world):
    options = ReplayOptions(height_m=HEIGHT_M, pitch_rad=PITCH_RAD)
    pinhole = Replay([bags["pinhole"]], predictor, options).run().summary()
    for name in ("robot", "png"):
        robot = Replay([bags[name]], predictor, options).run().summary()
        assert (robot["frames_total"], robot["frames_scored"]) == (3, 3), robot["skipped_reasons"]
        assert not robot["read_errors"]
        # the LiDAR reaches the camera through base_link and camera_link, and is scored in the rectified camera
        assert robot["per_frame"][0]["gt_points"] == pytest.approx(pinhole["per_frame"][0]["gt_points"], rel=0.1)
        fused, reference = robot["metrics"]["fused"]["abs_rel"], pinhole["metrics"]["fused"]["abs_rel"]
        assert fused == pytest.approx(reference, rel=0.1, abs=0.02), name


def test_the_bag_samples_of_a_robot_bag_are_rectified_and_take_h_and_theta_from_tf(bags):
    samples = BagSamples(bags["robot"], ground_frame="base_footprint")
    assert len(samples) == 3 and not samples.skipped
    sample = samples[0]
    assert sample.camera.height_m == pytest.approx(HEIGHT_M, abs=1e-6)
    assert sample.camera.pitch_rad == pytest.approx(PITCH_RAD, abs=1e-6)
    assert sample.valid.sum() > 1000  # LiDAR in lidar_link, projected into the rectified camera
    with pytest.raises(BagError, match="CompressedImage"):
        BagSamples(bags["robot"], image_topic="/camera/camera_info")


def test_ground_frame_gives_the_vertical_cue_of_the_params_it_encodes(bags, predictor):
    from_tf = Replay([bags["robot"]], predictor, ReplayOptions(ground_frame="base_footprint")).run().summary()
    from_params = Replay([bags["robot"]], predictor, ReplayOptions(height_m=HEIGHT_M, pitch_rad=PITCH_RAD)).run().summary()
    assert [f["pose_source"] for f in from_tf["per_frame"]] == ["tf"] * 3
    assert [f["pitch_rad"] for f in from_tf["per_frame"]] == pytest.approx([PITCH_RAD] * 3, abs=1e-9)
    for name, value in from_params["metrics"]["vertical"].items():
        assert from_tf["metrics"]["vertical"][name] == pytest.approx(value, rel=1e-5), name
    missing = Replay([bags["robot"]], predictor, ReplayOptions(ground_frame="map")).run().summary()
    assert missing["frames_scored"] == 0 and "--ground-frame map" in next(iter(missing["skipped_reasons"]))


def test_calibrate_reads_a_robot_bag_and_holds_the_fit_against_its_tf(bags, tmp_path, capsys):
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(bags["robot"]), "--ground-frame", "base_footprint", "--json", str(out)]) == 0
    import json

    report = json.loads(out.read_text())
    assert report["height_m"] == pytest.approx(HEIGHT_M, abs=0.03)
    assert math.degrees(report["pitch_rad"]) == pytest.approx(math.degrees(PITCH_RAD), abs=0.5)
    assert report["tf"]["tf_height_m"] == pytest.approx(HEIGHT_M, abs=1e-6)
    assert abs(report["tf"]["height_difference_m"]) < 0.03
    assert "the robot's TF" in capsys.readouterr().out


def test_a_bag_with_neither_image_nor_compressed_image_is_refused_with_what_it_has(tmp_path, world):
    from gvdepth_ros.bags.io import BagWriter

    path = tmp_path / "lidar_only"
    with BagWriter(path, "mcap") as bag:
        bag.camera_info("/camera/camera_info", world[0].camera, 1, "camera")
    with pytest.raises(BagError, match=r"no sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage topic.*"
                                       r"/camera/camera_info \(sensor_msgs/msg/CameraInfo\)"):
        BagSamples(path)


def test_calibrate_without_lidar_refuses_a_bag_without_ego_motion(bags, capsys):
    with pytest.raises(SystemExit, match="has no ego-motion"):
        main(["calibrate", str(bags["robot"]), "--no-lidar"])
    with pytest.raises(SystemExit, match="--odom-topic is for --no-lidar"):
        main(["calibrate", str(bags["robot"]), "--odom-topic", "/odom"])


def test_convert_writes_compressed_images_that_replay_scores_the_same(tmp_path, world, predictor):
    write_samples(world, tmp_path / "raw", "mcap")
    write_samples(world, tmp_path / "png", "mcap", image_format="png")
    raw = Replay([tmp_path / "raw"], predictor).run().summary()
    png = Replay([tmp_path / "png"], predictor).run().summary()
    assert png["frames_scored"] == 3
    assert png["metrics"]["fused"]["abs_rel"] == pytest.approx(raw["metrics"]["fused"]["abs_rel"], rel=1e-6)  # lossless


def test_the_sample_bag_replays_without_read_errors(predictor):
    from pathlib import Path

    bag = Path(__file__).resolve().parents[1] / "bags" / "sample_synthetic"
    replay = Replay([bag], predictor, ReplayOptions(odom_topic="/odom")).run()
    summary = replay.summary()
    assert summary["frames_scored"] == 12 and summary["read_errors"] == []
    # its /odom carries the pitch alone, with no mounting of base_link: said once, as a note, not as damage
    assert "base_link" in summary["video_unavailable"]


def test_a_corrupt_compressed_image_in_a_bag_is_a_skipped_frame_with_the_reason(tmp_path, world, predictor):
    from gvdepth_ros.bags.io import BagWriter

    path = tmp_path / "corrupt"
    with BagWriter(path, "mcap") as bag:
        for i, sample in enumerate(world):
            stamp = sample.stamp_ns
            if i == 1:  # a JPEG cut short in transit
                T = bag._type
                bag.write("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", T(
                    "sensor_msgs/msg/CompressedImage")(header=bag.header(stamp, "camera"), format="rgb8; jpeg compressed "
                                                       "bgr8", data=np.frombuffer(b"\xff\xd8\xff\xe0 not a jpeg", np.uint8)),
                          stamp)
            else:
                bag.compressed_image("/camera/image_raw/compressed", sample.image, "rgb8", stamp, "camera")
            bag.camera_info("/camera/camera_info", sample.camera, stamp, "camera")
    summary = Replay([path], predictor).run().summary()
    assert summary["frames_total"] == 3 and summary["frames_skipped"] == 3  # no LiDAR: none scored, all counted
    reasons = summary["skipped_reasons"]
    assert sum(n for r, n in reasons.items() if "do not decode" in r) == 1, reasons
    samples = BagSamples(path, lidar=False)
    assert len(samples) == 2 and "do not decode" in samples.skipped[0][1]


def with_right_cameras(samples, baseline_m: float, missing: int | None = None):
    """The frames with a right camera at ``baseline_m`` (another frame's image stands in for it: what is tested is
    the reading, pairing and baseline, not the matching); frame ``missing`` without one."""
    from dataclasses import replace

    from gvdepth_core.data.base import SourceFrame
    from gvdepth_core.training.stereo import right_from_left

    return [replace(s, right=None if i == missing else SourceFrame(
        np.ascontiguousarray(samples[(i + 1) % len(samples)].image), s.camera, right_from_left(baseline_m), 0, "right"))
        for i, s in enumerate(samples)]


@pytest.mark.parametrize("image_format", ["raw", "jpeg"])
def test_a_stereo_bag_gives_each_frame_its_right_camera_at_the_camera_infos_baseline(tmp_path, world, image_format):
    from gvdepth_core.training.stereo import right_from_left
    from gvdepth_ros.bags.frames import stereo_partner

    samples = with_right_cameras(list(world), 0.54)
    bag = tmp_path / "stereo"
    write_samples(samples, bag, lidar=False, image_format=image_format)
    with pytest.raises(BagError, match="name one with --image-topic"):  # two cameras: which is the left is the user's
        BagSamples(bag, lidar=False)
    left_topic = "/camera/image_raw" + ("/compressed" if image_format == "jpeg" else "")
    left_only = BagSamples(bag, lidar=False, image_topic=left_topic)
    assert left_only.info_topic == "/camera/camera_info"  # of the two CameraInfo topics, the one beside the image
    assert left_only[0].right is None  # the right camera only where it is asked for
    right_topic = stereo_partner(left_only.paths, left_only.topics, left_only.image_topic, left_only.info_topic)
    assert right_topic == "/camera_right/image_raw" + ("/compressed" if image_format == "jpeg" else "")
    stereo = BagSamples(bag, lidar=False, image_topic=left_topic, right_image_topic=right_topic)
    assert len(stereo) == 3 and not stereo.skipped
    for got, sent in zip(stereo, samples):
        np.testing.assert_allclose(got.right.source_from_target, right_from_left(0.54), atol=1e-6)
        assert got.right.image.shape == got.image.shape
        assert np.abs(got.right.image.astype(int) - sent.right.image).mean() < (0.01 if image_format == "raw" else 3.0)
    with pytest.raises(BagError, match="right camera's image topic"):
        BagSamples(bag, lidar=False, image_topic=left_topic, right=True)
    assert stereo_partner(left_only.paths, {k: v for k, v in left_only.topics.items() if "right" not in k},
                          left_only.image_topic, left_only.info_topic) is None


def test_a_frame_without_its_right_image_is_skipped_with_the_reason(tmp_path, world):
    bag = tmp_path / "stereo"
    write_samples(with_right_cameras(list(world), 0.54, missing=1), bag, lidar=False)
    stereo = BagSamples(bag, lidar=False, image_topic="/camera/image_raw", right_image_topic="/camera_right/image_raw")
    assert len(stereo) == 2 and len(stereo.skipped) == 1
    assert "no right image (/camera_right/image_raw) within 5 ms" in stereo.skipped[0][1]


def test_replay_reads_the_left_camera_of_a_stereo_bag_with_the_camera_info_beside_it(tmp_path, world, predictor):
    bag = tmp_path / "stereo"
    write_samples(with_right_cameras(list(world), 0.54), bag, lidar=True)
    options = ReplayOptions(height_m=HEIGHT_M, pitch_rad=PITCH_RAD, image_topic="/camera/image_raw")
    summary = Replay([bag], predictor, options).run().summary()  # two CameraInfo topics: the left's is beside it
    assert (summary["frames_total"], summary["frames_scored"]) == (3, 3), summary["skipped_reasons"]

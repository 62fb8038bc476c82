"""Bag tools: convert -> replay round trips in every storage format, bare MCAP, truncation, TF errors."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gvdepth_core.data.kitti import KittiObject
from gvdepth_core.inference.predictor import Predictor
from gvdepth_ros.bags.convert import lidar_points, write_samples
from gvdepth_ros.bags.io import BagReader
from gvdepth_ros.bags.replay import Replay, ReplayError, ReplayOptions
from gvdepth_ros.cli import main


@pytest.fixture(scope="module")
def samples(kitti_object):
    return KittiObject(kitti_object)[:3]


@pytest.fixture(scope="module")
def predictor(tiny_checkpoint):
    return Predictor(tiny_checkpoint, inference_height=96)


def bag_path(tmp_path, storage):
    return tmp_path / ("drive.bag" if storage == "rosbag1" else f"drive_{storage}")


@pytest.fixture(scope="module")
def reference(samples, predictor, tmp_path_factory):
    path = tmp_path_factory.mktemp("ref") / "drive_mcap"
    write_samples(samples, path, "mcap")
    return Replay([path], predictor).run().summary()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "rosbag1"])
def test_convert_then_replay_scores_every_frame_in_every_format(tmp_path, samples, predictor, reference, storage):
    path = bag_path(tmp_path, storage)
    assert write_samples(samples, path, storage) == 3
    summary = Replay([path], predictor).run().summary()
    assert (summary["frames_total"], summary["frames_scored"], summary["frames_skipped"]) == (3, 3, 0)
    # the projected GT is the dataset's own LiDAR depth image, pixel for pixel
    assert [f["gt_points"] for f in summary["per_frame"]] == [int(s.valid.sum()) for s in samples]
    assert [f["lidar_offset_ms"] for f in summary["per_frame"]] == [-10.0] * 3
    # the obstacle scan, scored against the LiDAR's own scan on the same frames
    assert summary["scan"]["frames"] == 3 and summary["scan"]["near_bearings"] > 0
    assert 0 <= summary["scan"]["missed_share"] <= 1 and summary["scan"] == pytest.approx(reference["scan"])
    for cue in ("fused", "focal", "vertical"):
        for name, value in summary["metrics"][cue].items():
            assert value == pytest.approx(reference["metrics"][cue][name], rel=1e-6), (storage, cue, name)


def test_a_bare_mcap_from_the_mcap_writer_replays_the_same(tmp_path, samples, predictor, reference):
    """Written with mcap + mcap-ros2-support and inline message definitions, not rosbags."""
    from mcap_ros2.writer import Writer

    from gvdepth_ros.conversions import array_to_image_fields, pointcloud2_fields

    header = "std_msgs/Header header\n"
    image_def = header + "uint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n"
    info_def = header + ("uint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\n"
                         "float64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n")
    cloud_def = header + ("uint32 height\nuint32 width\nsensor_msgs/PointField[] fields\nbool is_bigendian\n"
                          "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n")
    deps = ("\n================================================================================\nMSG: std_msgs/Header\n"
            "builtin_interfaces/Time stamp\nstring frame_id\n"
            "================================================================================\nMSG: builtin_interfaces/Time\n"
            "int32 sec\nuint32 nanosec\n")
    roi = ("================================================================================\nMSG: sensor_msgs/RegionOfInterest\n"
           "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n")
    field = ("================================================================================\nMSG: sensor_msgs/PointField\n"
             "string name\nuint32 offset\nuint8 datatype\nuint32 count\n")
    tf_def = ("geometry_msgs/TransformStamped[] transforms\n"
              "================================================================================\nMSG: geometry_msgs/TransformStamped\n"
              "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
              "================================================================================\nMSG: geometry_msgs/Transform\n"
              "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
              "================================================================================\nMSG: geometry_msgs/Vector3\n"
              "float64 x\nfloat64 y\nfloat64 z\n"
              "================================================================================\nMSG: geometry_msgs/Quaternion\n"
              "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n" + deps.lstrip("\n"))
    from gvdepth_core.geometry.formulas import quaternion_from_matrix

    path = tmp_path / "foreign.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        schemas = {"image": writer.register_msgdef("sensor_msgs/msg/Image", image_def + deps),
                   "info": writer.register_msgdef("sensor_msgs/msg/CameraInfo", info_def + deps + roi),
                   "cloud": writer.register_msgdef("sensor_msgs/msg/PointCloud2", cloud_def + deps + field),
                   "tf": writer.register_msgdef("tf2_msgs/msg/TFMessage", tf_def)}
        for i, s in enumerate(samples):
            hdr = lambda frame: {"stamp": {"sec": s.stamp_ns // 10**9, "nanosec": s.stamp_ns % 10**9}, "frame_id": frame}
            lidar_frame = f"lidar_{i}"  # one frame per sample: the samples come from differently calibrated drives
            if s.lidar_to_camera is not None:
                x, y, z, w = quaternion_from_matrix(s.lidar_to_camera[:3, :3])
                t = s.lidar_to_camera[:3, 3]
                writer.write_message("/tf_static", schemas["tf"], {"transforms": [{
                    "header": hdr(s.frames["camera"]), "child_frame_id": lidar_frame,
                    "transform": {"translation": {"x": t[0], "y": t[1], "z": t[2]},
                                  "rotation": {"x": x, "y": y, "z": z, "w": w}}}]}, log_time=s.stamp_ns)
            cloud = pointcloud2_fields(lidar_points(s.lidar))
            lidar_hdr = hdr(lidar_frame)
            lidar_hdr["stamp"]["nanosec"] -= 10_000_000
            writer.write_message("/velodyne_points", schemas["cloud"], {**cloud, "header": lidar_hdr},
                                 log_time=s.stamp_ns - 10_000_000)
            writer.write_message("/image", schemas["image"], {**array_to_image_fields(s.image, "rgb8"),
                                                              "header": hdr(s.frames["camera"])}, log_time=s.stamp_ns)
            c = s.camera
            writer.write_message("/camera_info", schemas["info"], {
                "header": hdr(s.frames["camera"]), "height": c.height, "width": c.width, "distortion_model": "plumb_bob",
                "d": [0.0] * 5, "k": list(c.K.reshape(-1)), "r": list(np.eye(3).reshape(-1)),
                "p": [c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0], "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}, log_time=s.stamp_ns)
        writer.finish()
    summary = Replay([path], predictor).run().summary()
    assert summary["frames_scored"] == 3
    assert summary["metrics"]["fused"]["abs_rel"] == pytest.approx(reference["metrics"]["fused"]["abs_rel"], rel=1e-6)


def test_a_bag_cut_at_60_percent_scores_the_frames_before_the_cut(tmp_path, samples, predictor, kitti_object):
    path = tmp_path / "drive_mcap"
    write_samples(KittiObject(kitti_object), path, "mcap")
    cut = tmp_path / "cut"
    shutil.copytree(path, cut)
    [mcap_file] = cut.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: int(len(data) * 0.6)])
    summary = Replay([cut], predictor).run().summary()
    assert 4 <= summary["frames_scored"] < 12
    assert any("stopped reading" in e for e in summary["read_errors"])
    assert summary["frames_total"] == summary["frames_scored"] + summary["frames_skipped"]
    full = Replay([path], predictor).run().summary()
    for part, whole in zip(summary["per_frame"], full["per_frame"]):
        if part["status"] == "scored":
            assert part["fused"]["abs_rel"] == pytest.approx(whole["fused"]["abs_rel"], rel=1e-9)


def test_missing_tf_names_the_frames_and_explicit_extrinsics_fix_it(tmp_path, samples, predictor):
    path = tmp_path / "no_tf"
    write_samples(samples, path, "mcap", topics={"tf_static": "/tf_other"})
    summary = Replay([path], predictor).run().summary()
    assert summary["frames_scored"] == 0
    reasons = list(summary["skipped_reasons"])
    assert reasons and all("'velodyne" in r and "camera2_optical" in r and "--lidar-to-camera" in r for r in reasons)
    fixed = Replay([path], predictor, ReplayOptions(lidar_to_camera=samples[0].lidar_to_camera)).run().summary()
    assert fixed["frames_scored"] == 3


def test_topic_detection_errors_are_clear(tmp_path, samples, predictor):
    path = tmp_path / "drive"
    write_samples(samples, path, "mcap")
    with pytest.raises(ReplayError, match="--image-topic /nope is not in the bag"):
        Replay([path], predictor, ReplayOptions(image_topic="/nope")).run()
    with pytest.raises(ReplayError, match="cannot open"):
        Replay([tmp_path / "missing"], predictor).run()
    assert BagReader([path]).topics["/lidar/points"] == "sensor_msgs/msg/PointCloud2"


def test_cli_convert_replay_calibrate(tmp_path, kitti_object, tiny_checkpoint, capsys):
    bag = tmp_path / "kitti"
    assert main(["convert", f"kitti-object:{kitti_object}", str(bag)]) == 0
    out = tmp_path / "report"
    code = main(["replay", str(bag), "--checkpoint", str(tiny_checkpoint), "--params", "params/kitti.yaml",
                 "--out", str(out), "--inference-height", "96", "--threads", "1", "--write-bag", str(tmp_path / "out")])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames_scored"] == 12 and set(metrics["metrics"]) == {"fused", "focal", "vertical"}
    for name in ("report.md", "frames.csv", "error_vs_depth.png", "sigma_vs_error.png", "preview.png"):
        assert (out / name).stat().st_size > 100, name
    topics = BagReader([tmp_path / "out"]).topics
    assert {"/gvdepth/depth", "/gvdepth/uncertainty_vertical", "/camera/image"} <= set(topics)
    capsys.readouterr()
    # --brief (what make demo ends with): a first screen of a few lines, the headline numbers the report's
    assert main(["replay", str(bag), "--checkpoint", str(tiny_checkpoint), "--params", "params/kitti.yaml", "--brief",
                 "--out", str(tmp_path / "brief"), "--inference-height", "96", "--threads", "1"]) == 0
    screen = capsys.readouterr().out.strip().splitlines()
    assert 4 <= len(screen) <= 15, screen
    assert f"A.Rel {metrics['metrics']['fused']['abs_rel']:.3f}" in screen[1] and "report.md" in "".join(screen)
    assert screen[-2].startswith("next: gvdepth replay")
    assert main(["calibrate", str(kitti_object), "--json", str(tmp_path / "cal.json"),
                 "--write-params", str(tmp_path / "cal.yaml")]) == 0
    cal = json.loads((tmp_path / "cal.json").read_text())
    assert cal["height_m"] == pytest.approx(1.65, abs=0.02)
    from gvdepth_ros.settings import read_params_file

    written = read_params_file(tmp_path / "cal.yaml")  # what the node and every tool read back
    assert written["camera_height"] == pytest.approx(cal["height_m"], abs=1e-4)
    assert written["camera_pitch"] == pytest.approx(cal["pitch_rad"], abs=1e-6)
    # nothing scorable: non-zero exit
    empty = tmp_path / "empty"
    write_samples(KittiObject(kitti_object)[:1], empty, "mcap", topics={"tf_static": "/elsewhere"})
    assert main(["replay", str(empty), "--checkpoint", str(tiny_checkpoint), "--inference-height", "96"]) == 1


def test_sample_bag_replays_with_per_frame_pitch_from_odometry(tmp_path, predictor):
    import math

    from gvdepth_ros.bags.sample import sample_world, write_sample_bag

    path = write_sample_bag(tmp_path / "sample", frames=4, width=160)
    base = math.radians(-0.664)
    summary = Replay([path], predictor, ReplayOptions(odom_topic="/odom", pitch_rad=base)).run().summary()
    assert summary["frames_scored"] == 4
    assert {f["pose_source"] for f in summary["per_frame"]} == {"odometry"}
    world = sample_world(4, width=160)
    # the rest pitch is the first message's, so frames match the rendered pitch up to frame 0's change
    for i, frame in enumerate(summary["per_frame"]):
        assert frame["pitch_rad"] == pytest.approx(world.frame_pitch(i) - world.pitch_change(0), abs=1e-9)
    # GT survives the LiDAR mounting and /tf_static: the same pixels as the world's own LiDAR depth
    assert [f["gt_points"] for f in summary["per_frame"]] == [int((s.valid & (s.depth <= 80.0)).sum()) for s in world]
    without = Replay([path], predictor, ReplayOptions(pitch_rad=base)).run().summary()
    assert {f["pose_source"] for f in without["per_frame"]} == {"parameter"}
    # the node's odometry options: a given rest pitch instead of the first message's, and a limit on the change
    rest = world.pitch_change(0) + 0.01  # what the first message reads, plus 0.01 rad
    given = Replay([path], predictor, ReplayOptions(odom_topic="/odom", pitch_rad=base,
                                                    odometry_rest_pitch=rest)).run().summary()
    for i, frame in enumerate(given["per_frame"]):
        assert frame["pitch_rad"] == pytest.approx(world.frame_pitch(i) - world.pitch_change(0) - 0.01, abs=1e-6)
    strict = Replay([path], predictor, ReplayOptions(odom_topic="/odom", pitch_rad=base, odometry_rest_pitch=rest + 0.1,
                                                     odometry_max_pitch_change=0.05)).run()
    assert {f.pose_source for f in strict.frames} == {"parameter (no odometry yet)"}  # every message 0.1 rad off
    assert any("exceeds 0.05 rad" in e for e in strict.summary()["read_errors"])


def test_replay_gates_the_output_bags_depth_by_relative_uncertainty_and_reports_the_gate(tmp_path, predictor):
    """--max-relative-uncertainty puts NaN in /gvdepth/depth where σ/D exceeds it (the cues stay whole); the
    scores stay those of the ungated depth, and the summary carries the sparsification and gate tables."""
    from gvdepth_ros.bags.sample import sample_world, write_sample_bag

    path = write_sample_bag(tmp_path / "sample", frames=2, width=160)
    plain = Replay([path], predictor).run(write_bag=tmp_path / "plain").summary()
    first = sample_world(2, width=160)[0]
    threshold = float(np.nanmedian(predictor.predict(first.image, first.camera).relative_uncertainty))
    gated = Replay([path], predictor, ReplayOptions(depth_max_relative_uncertainty=threshold)).run(write_bag=tmp_path / "gated")
    assert gated.summary()["metrics"] == plain["metrics"]
    assert {"ause_abs_rel", "aurg_abs_rel", "curves", "gate"} <= set(plain["uncertainty"]["fused"])

    maps = maps_of
    for ungated, cut in zip(maps(tmp_path / "plain", "/gvdepth/depth"), maps(tmp_path / "gated", "/gvdepth/depth")):
        kept = np.isfinite(cut)
        assert 0 < kept.sum() < np.isfinite(ungated).sum()
    # a model that recommends this gate gets it at the default setting (-1), and 0 still turns it off
    predictor.recommended_gate = threshold
    try:
        Replay([path], predictor).run(write_bag=tmp_path / "model_gate")
        Replay([path], predictor, ReplayOptions(depth_max_relative_uncertainty=0.0)).run(write_bag=tmp_path / "off")
    finally:
        predictor.recommended_gate = None
    for a, b in zip(maps(tmp_path / "gated", "/gvdepth/depth"), maps(tmp_path / "model_gate", "/gvdepth/depth")):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(maps(tmp_path / "plain", "/gvdepth/depth"), maps(tmp_path / "off", "/gvdepth/depth")):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(cut[kept], ungated[kept])
    for a, b in zip(maps(tmp_path / "plain", "/gvdepth/depth_vertical"), maps(tmp_path / "gated", "/gvdepth/depth_vertical")):
        np.testing.assert_array_equal(a, b)

    # the points the node would publish, read back with the mcap library's own ROS 2 decoder, gated the same way
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from gvdepth_ros.conversions import pointcloud2_to_array

    def clouds(bag):
        [file] = sorted(Path(bag).glob("*.mcap"))
        with open(file, "rb") as f:
            return [pointcloud2_to_array(m) for _, _, _, m in
                    make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/gvdepth/points"])]
    plain_clouds, gated_clouds = clouds(tmp_path / "plain"), clouds(tmp_path / "gated")
    # the input's static transforms come along, so that a viewer can place the points
    from gvdepth_ros.bags.frames import BagContext

    with BagReader([path]) as given, BagReader([tmp_path / "plain"]) as written:
        source = BagContext.read(given, None, "/tf_static").tree
        copied = BagContext.read(written, None, "/tf_static").tree
    assert source.transforms() and len(copied.transforms()) == len(source.transforms()) + 1  # and the scan's frame
    for parent, child, transform in source.transforms():
        np.testing.assert_allclose(copied.lookup(parent, child), transform, atol=1e-9)
    # the obstacle scan the node would publish, in the ground frame under the camera, its transform beside it
    from gvdepth_core.inference.scan import ground_from_optical, obstacle_scan

    with open(sorted(Path(tmp_path / "plain").glob("*.mcap"))[0], "rb") as f:
        scans = [m for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/gvdepth/obstacle_scan"])]
    optical = scans[0].header.frame_id.removesuffix("_ground")
    assert len(scans) == 2 and scans[0].header.frame_id.endswith("_ground")
    with BagReader([path]) as given:
        first_camera = None
        for item in given.messages():
            if item.message is not None and "CameraInfo" in type(item.message).__name__:
                first_camera = item.message
                break
    from gvdepth_ros.conversions import frame_camera

    camera = frame_camera(first_camera, first_camera.width, first_camera.height, height_m=1.65, pitch_rad=0.0)
    np.testing.assert_allclose(copied.lookup(optical, scans[0].header.frame_id), np.linalg.inv(ground_from_optical(camera)),
                               atol=1e-9)
    image = maps(tmp_path / "plain", "/camera/image")[0]  # the scan reads the network-resolution depth, as the node
    pred = predictor.predict(image, camera)
    expected = obstacle_scan(pred.network_gated_depth(0.0), pred.network_camera)
    np.testing.assert_allclose(np.asarray(scans[0].ranges, np.float32), expected.ranges, rtol=1e-5)
    assert len(plain_clouds) == 2 and all(0 < len(g) < len(p) for p, g in zip(plain_clouds, gated_clouds))
    depth = maps(tmp_path / "plain", "/gvdepth/depth")[0]
    assert len(plain_clouds[0]) == int(np.isfinite(depth[::2, ::2]).sum())  # every 2nd pixel with a depth


def test_replay_of_a_drive_with_ego_motion_reports_the_photometric_error_and_tae(tmp_path, predictor, kitti_city_drive):
    """A bag with /tf (the city drive's OXTS): every frame gets the photometric error of its neighbours (above the
    LiDAR's top row too) and every frame after the first the TAE; a bag without ego-motion reports none."""
    from gvdepth_core.data.base import FrameRange
    from gvdepth_core.data.kitti import KittiRaw

    drive = KittiRaw(kitti_city_drive)
    path = tmp_path / "city"
    write_samples(FrameRange(drive, 30, 33), path, ego_motion=drive.ego_motion(),
                  camera_mount=np.linalg.inv(drive.camera_from_imu()))
    summary = Replay([path], predictor).run().summary()
    video = summary["video"]
    assert video["photometric_frames"] == 4 and video["photometric_above_lidar_frames"] == 4 and video["tae_frames"] == 3
    assert 0 < video["photometric"] < 1 and 0 < video["tae"] < 1
    assert all(f["video"]["photometric"] is not None for f in summary["per_frame"])
    plain = tmp_path / "plain"
    write_samples(FrameRange(drive, 30, 31), plain)
    assert Replay([plain], predictor).run().summary()["video"] == {}


def test_replay_with_temporal_publishes_the_filtered_depth_and_scores_single_frames_beside_it(tmp_path, predictor,
                                                                                              kitti_city_drive):
    """The city drive's bag with /tf: each frame after the first fuses its history (motion from /tf); the output
    bag's depth is the filtered one, its cues the frame's own; the report scores the single frames on the same
    pixels; the settings come from the node's parameters."""
    from gvdepth_core.data.base import FrameRange
    from gvdepth_core.data.kitti import KittiRaw
    from gvdepth_core.evaluation.scoring import format_report
    from gvdepth_ros.settings import tool_settings

    drive = KittiRaw(kitti_city_drive)
    path = tmp_path / "city"
    write_samples(FrameRange(drive, 40, 44), path, ego_motion=drive.ego_motion(),
                  camera_mount=np.linalg.inv(drive.camera_from_imu()))
    options = ReplayOptions.from_settings(tool_settings(temporal=True, temporal_reset_sigmas=4.0))
    assert options.temporal.reset_sigmas == 4.0 and options.ego_motion == "auto"
    summary = Replay([path], predictor, options).run(write_bag=tmp_path / "out").summary()
    steps = [f["temporal"] for f in summary["per_frame"]]
    assert steps[0]["reset"] == "first frame" and all(s["ego_motion"] == "tf" and not s["reset"] for s in steps[1:])
    assert all(s["history_share"] > 0.5 for s in steps[1:])
    single = summary["single_frame"]
    assert single["metrics"]["fused"]["abs_rel"] != summary["metrics"]["fused"]["abs_rel"]
    assert single["video"]["tae_frames"] == summary["video"]["tae_frames"] == 4
    assert "Temporal (the depth above) against single frames" in format_report(summary)

    published, focal = (maps_of(tmp_path / "out", t) for t in ("/gvdepth/depth", "/gvdepth/depth_focal"))
    plain = Replay([path], predictor).run(write_bag=tmp_path / "plain")
    single_depth, single_focal = (maps_of(tmp_path / "plain", t) for t in ("/gvdepth/depth", "/gvdepth/depth_focal"))
    np.testing.assert_array_equal(published[0], single_depth[0])  # a restart publishes the prediction itself
    assert all(not np.array_equal(a, b, equal_nan=True) for a, b in zip(published[1:], single_depth[1:]))
    for a, b in zip(focal, single_focal):  # the cues stay the frame's own
        np.testing.assert_array_equal(a, b)
    assert plain.summary().get("single_frame") is None


def maps_of(bag, topic):
    from rosbags.highlevel import AnyReader

    from gvdepth_ros.conversions import image_to_array

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [image_to_array(reader.deserialize(raw, c.msgtype))[0] for c, _, raw in reader.messages(connections=conns)]


def test_replay_with_rectified_input_of_a_bag_whose_camera_info_keeps_r_equals_the_bag_with_r_identity(tmp_path,
                                                                                                      predictor):
    """A kitti2mcap bag: images rectified, CameraInfo.r = R_rect_00. Replayed with rectified_input (what
    params/kitti.yaml sets) it scores exactly as the same bag written with R = I; without it, the images are
    rotated a second time and score otherwise."""
    import cv2

    from gvdepth_core.inference.rectify import Lens
    from gvdepth_ros.bags.io import BagWriter
    from gvdepth_ros.bags.sample import sample_world
    from gvdepth_ros.settings import read_params_file, tool_settings
    from conftest import REPO

    R = cv2.Rodrigues(np.array([0.004, -0.002, np.radians(0.87)]))[0]
    samples = sample_world(2, width=320)

    def write(path, rotation):
        with BagWriter(path) as bag:
            for s in samples:
                K = s.camera.K.ravel()
                lens = Lens.from_arrays("plumb_bob", np.zeros(5), K, rotation.ravel(), K, s.camera.width, s.camera.height)
                bag.static_transform("/tf_static", "camera_optical", "velodyne", s.lidar_to_camera, s.stamp_ns)
                bag.image("/camera/image_raw", s.image, "rgb8", s.stamp_ns, "camera_optical")
                bag.camera_info("/camera/camera_info", s.camera, s.stamp_ns, "camera_optical",
                                lens=lens if not np.allclose(rotation, np.eye(3)) else None)
                bag.point_cloud("/velodyne_points", lidar_points(s.lidar), s.stamp_ns - 10_000_000, "velodyne")
    write(tmp_path / "kept_r", R)
    write(tmp_path / "identity", np.eye(3))
    assert read_params_file(REPO / "params" / "kitti.yaml")["rectified_input"] is True
    options = ReplayOptions.from_settings(tool_settings(rectified_input=True))
    given = Replay([tmp_path / "kept_r"], predictor, options).run().summary()
    plain = Replay([tmp_path / "identity"], predictor).run().summary()
    again = Replay([tmp_path / "kept_r"], predictor).run().summary()
    assert given["frames_scored"] == plain["frames_scored"] == 2
    assert given["metrics"] == plain["metrics"]
    assert again["metrics"]["fused"]["abs_rel"] != plain["metrics"]["fused"]["abs_rel"]

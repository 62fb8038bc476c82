"""gvdepth_node over real DDS: the node runs as a subprocess, each test in its own ROS domain.

The tests build their own tiny checkpoint; nothing depends on a trained model's accuracy. Expected depth
comes from the same Predictor run in-process, so these tests check the ROS layer, not the network.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rclpy", reason="rclpy (ros-jazzy-rclpy wheels) not installed")

from gvdepth_core.data.kitti import KittiCalib  # noqa: E402
from gvdepth_core.geometry.formulas import project_points  # noqa: E402
from gvdepth_core.inference.predictor import Predictor  # noqa: E402
from gvdepth_ros.conversions import image_to_array, pointcloud2_to_array  # noqa: E402
from harness import (NodeProcess, Peer, camera_info_message, compressed_message, image_message,  # noqa: E402
                     next_domain_id, odometry_message, ros_environment)

SEC = 1_000_000_000
REPO = Path(__file__).resolve().parents[1]
BASE_PARAMS = dict(backend="torch", threads=1, inference_height=96, camera_height=1.65, camera_pitch=-0.01,
                   points_stride=4, diagnostics_period=0.2,
               # reliable inputs: a best-effort reader may miss the first message right after discovery
               qos_reliability="reliable", qos_depth=50)


@pytest.fixture(scope="module")
def kitti_frame(kitti_object):
    image = cv2.imread(str(kitti_object / "image_2" / "000001.png"))  # BGR, 1242 x 375
    calib = KittiCalib.read(kitti_object / "calib" / "000001.txt")
    return image, calib.camera(image.shape[1], image.shape[0])


@pytest.fixture
def ros(tiny_checkpoint):
    """Start a node with given parameters and a peer in a fresh domain; stops both afterwards."""
    started = []

    def start(params_file=None, **params):
        domain = next_domain_id()
        base = {k: v for k, v in BASE_PARAMS.items() if not (params_file and k in ("camera_height", "camera_pitch"))}
        node = NodeProcess(domain, params_file, **{"checkpoint": str(tiny_checkpoint), **base, **params})
        peer = Peer(domain)
        started.append((node, peer))
        try:
            peer.wait_connected(odometry=bool(params.get("use_odometry_pitch") or params.get("temporal")),
                                compressed=params.get("image_transport") == "compressed")
        except TimeoutError:
            pytest.fail("node did not connect; its output:\n" + node.output())
        return node, peer

    yield start
    for node, peer in started:
        peer.close()
        node.stop()


def expected(tiny_checkpoint, image, camera, **pose):
    predictor = Predictor(tiny_checkpoint, backend="torch", threads=1, inference_height=96)
    return predictor.predict(image, camera.with_pose(**pose), "bgr8")


def depth_of(msg) -> np.ndarray:
    array, encoding = image_to_array(msg)
    assert encoding == "32FC1"
    return array


def send_and_wait(peer, image, camera, stamp_ns, topic="depth", encoding="bgr8"):
    """Send one frame and return the ``topic`` message published for it. ``image`` and ``camera`` are arrays and a
    Camera, or the messages themselves (a CompressedImage, a CameraInfo with a lens)."""
    peer.send(image if hasattr(image, "header") else image_message(image, encoding, stamp_ns),
              camera if hasattr(camera, "header") else camera_info_message(camera, stamp_ns))

    def answered():
        return any(stamp_ns == m.header.stamp.sec * SEC + m.header.stamp.nanosec for m in peer.received[topic])
    try:
        peer.wait_for(answered, 30, f"{topic} for stamp {stamp_ns}")
    except TimeoutError as err:
        raise AssertionError(f"{err}; diagnostics: {peer.diagnostics()}") from err
    return next(m for m in peer.received[topic] if stamp_ns == m.header.stamp.sec * SEC + m.header.stamp.nanosec)


def test_kitti_frame_gives_every_output_with_the_input_header(ros, kitti_frame, tiny_checkpoint):
    image, camera = kitti_frame
    node, peer = ros()
    stamp_ns = 1_700_000_000 * SEC + 123_456_789
    peer.send(image_message(image, "bgr8", stamp_ns), camera_info_message(camera, stamp_ns))
    peer.wait_for(lambda: all(peer.count(t) for t in ("depth", "depth_focal", "depth_vertical", "uncertainty_focal",
                                                       "uncertainty_vertical", "points", "depth_preview",
                                                       "obstacle_scan")),
                  30, "all outputs")
    for topic in ("depth", "depth_focal", "depth_vertical", "uncertainty_focal", "uncertainty_vertical", "depth_preview"):
        msg = peer.received[topic][0]
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_000, 123_456_789), topic
        assert msg.header.frame_id == "camera_optical", topic
        assert (msg.height, msg.width) == (375, 1242), topic
        assert msg.encoding == ("bgr8" if topic == "depth_preview" else "32FC1"), topic

    depth = depth_of(peer.received["depth"][0])
    valid = np.isfinite(depth)
    assert valid.mean() > 0.5 and (depth[valid] > 0).all() and np.isnan(depth[~valid]).all()
    # the node is a thin layer: its depth is the core predictor's on the same input
    reference = expected(tiny_checkpoint, image, camera, height_m=1.65, pitch_rad=-0.01)
    np.testing.assert_allclose(depth, reference.depth, rtol=1e-5, equal_nan=True)
    np.testing.assert_allclose(depth_of(peer.received["uncertainty_vertical"][0]), reference.sigma_vertical,
                               rtol=1e-5, equal_nan=True)

    cloud = peer.received["points"][0]
    assert cloud.header.frame_id == "camera_optical" and cloud.height == 1
    points = pointcloud2_to_array(cloud)
    assert len(points) > 1000 and np.isfinite(points["z"]).all()
    xyz = np.stack([points["x"], points["y"], points["z"]], 1)
    u, v, z = project_points(xyz, camera)
    cols, rows = np.rint(u).astype(int), np.rint(v).astype(int)
    assert np.abs(u - cols).max() < 1e-2 and np.abs(v - rows).max() < 1e-2, "points back-project onto pixel centres"
    assert (cols % 4 == 0).all() and (rows % 4 == 0).all(), "points_stride=4 keeps every 4th pixel"
    np.testing.assert_allclose(z, depth[rows, cols], rtol=1e-5)

    # the obstacle scan: the published depth's, in the ground frame under the camera, stamped as the image
    from gvdepth_core.inference.scan import ScanConfig, obstacle_scan

    scan = peer.received["obstacle_scan"][0]
    assert scan.header.frame_id == "camera_optical_ground"
    assert (scan.header.stamp.sec, scan.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    gated = reference.network_gated_depth(0.0)  # the tiny model recommends no gate: the published depth is ungated
    reference_scan = obstacle_scan(gated, reference.network_camera, ScanConfig())
    assert scan.angle_min == pytest.approx(reference_scan.angle_min) and scan.range_max == pytest.approx(40.0)
    np.testing.assert_allclose(np.asarray(scan.ranges), reference_scan.ranges, rtol=1e-5)
    # without tf2_msgs (rclpy's PyPI wheels) the node says the transform is the user's to publish
    tf = peer.wait_diagnostics(lambda d: "scan_frame_tf" in d)["scan_frame_tf"]
    try:
        import tf2_msgs  # noqa: F401
        assert "/tf_static" in tf
    except ImportError:
        assert tf.startswith("not published: tf2_msgs")


def test_the_lifecycle_node_publishes_only_while_active(ros, kitti_frame, tiny_checkpoint):
    """configure loads the model (a bad parameter fails the transition), activate subscribes, deactivate stops the
    outputs, cleanup releases the publishers; the same frames give the plain node's depth."""
    image, camera = kitti_frame
    domain = next_domain_id()
    node = NodeProcess(domain, lifecycle=True, checkpoint=str(tiny_checkpoint), **BASE_PARAMS)
    peer = Peer(domain)
    try:
        assert peer.lifecycle("get") == "unconfigured"
        assert peer.set_parameters(camera_height=1.65, scan_min_height=3.0)[0].successful  # validated at configure
        assert peer.lifecycle("configure") == "unconfigured", "scan_min_height above scan_max_height must fail"
        assert "configure failed" in node.output() and "scan heights" in node.output()
        assert peer.set_parameters(scan_min_height=0.2)[0].successful
        assert peer.lifecycle("configure") == "inactive"
        peer.wait_for(lambda: peer.subscriptions["depth"].get_publisher_count() > 0, 30, "the outputs")
        assert peer.image_pub.get_subscription_count() == 0  # no input while inactive
        peer.send(image_message(image, "bgr8", 1 * SEC), camera_info_message(camera, 1 * SEC))
        assert peer.lifecycle("activate") == "active"
        peer.wait_connected()
        depth = depth_of(send_and_wait(peer, image, camera, 2 * SEC))
        reference = expected(tiny_checkpoint, image, camera, height_m=1.65, pitch_rad=-0.01)
        np.testing.assert_allclose(depth, reference.depth, rtol=1e-5, equal_nan=True)
        assert all(m.header.stamp.sec != 1 for m in peer.received["depth"])  # the frame sent while inactive: never
        assert peer.lifecycle("deactivate") == "inactive"
        peer.wait_for(lambda: peer.image_pub.get_subscription_count() == 0, 30, "the input to go")
        before = peer.count("depth")
        peer.send(image_message(image, "bgr8", 3 * SEC), camera_info_message(camera, 3 * SEC))
        # the newest diagnostics may still be the inactive node's from before activation (a loaded machine delays
        # the 1 Hz timer past the short active phase): wait for the inactive node's after its one frame
        peer.wait_diagnostics(lambda d: d.get("active") == "false" and d.get("frames_out") == "1",
                              what="the deactivated node's diagnostics, one frame out")
        assert peer.count("depth") == before
        assert peer.lifecycle("cleanup") == "unconfigured"
        peer.wait_for(lambda: peer.subscriptions["depth"].get_publisher_count() == 0, 30, "the outputs to go")
        assert peer.lifecycle("shutdown") == "finalized"
    finally:
        peer.close()
        node.stop()
        print(node.output())


def test_camera_height_at_run_time_scales_the_vertical_cue_and_bad_values_are_rejected(ros, kitti_frame):
    image, camera = kitti_frame
    node, peer = ros()
    low = depth_of(send_and_wait(peer, image, camera, 10 * SEC, "depth_vertical"))
    [result] = peer.set_parameters(camera_height=2.2)
    assert result.successful, result.reason
    high = depth_of(send_and_wait(peer, image, camera, 11 * SEC, "depth_vertical"))
    both = np.isfinite(low) & np.isfinite(high)
    assert both.mean() > 0.3  # above the far row D_Y is the far bound, beyond max_depth at h 2.2: NaN
    np.testing.assert_allclose(high[both], low[both] * (2.2 / 1.65), rtol=1e-5)

    for bad in (math.nan, -1.0, 100.0):
        [result] = peer.set_parameters(camera_height=bad)
        assert not result.successful and "camera_height" in result.reason
    [result] = peer.set_parameters(camera_pitch=math.nan)
    assert not result.successful
    [result] = peer.set_parameters(backend="tensorflow")
    assert not result.successful and "one of" in result.reason
    diag = peer.wait_diagnostics(lambda d: d.get("rejected.parameter") == "5", what="5 counted parameter rejections")
    assert diag["camera_height"] == "2.2000"
    high_again = depth_of(send_and_wait(peer, image, camera, 12 * SEC, "depth_vertical"))
    np.testing.assert_allclose(high_again, high, rtol=1e-6, equal_nan=True)


def test_odometry_pitch_moves_the_vertical_cue_and_stale_odometry_falls_back(ros, kitti_frame, tiny_checkpoint):
    image, camera = kitti_frame
    node, peer = ros(use_odometry_pitch=True, odometry_timeout=0.5)
    t0 = 100 * SEC
    peer.odom_pub.publish(odometry_message(0.01, t0))  # the first message is the rest pitch
    peer.odom_pub.publish(odometry_message(0.01 + 0.03, t0 + SEC))  # nose up 0.03 rad
    peer.wait_diagnostics(lambda d: d.get("odometry_in") == "2", what="both odometry messages")
    moved = depth_of(send_and_wait(peer, image, camera, t0 + SEC, "depth_vertical"))
    want = expected(tiny_checkpoint, image, camera, height_m=1.65, pitch_rad=-0.01 + 0.03).depth_vertical
    np.testing.assert_allclose(moved, want, rtol=1e-5, equal_nan=True)
    still = expected(tiny_checkpoint, image, camera, height_m=1.65, pitch_rad=-0.01).depth_vertical
    assert np.nanmax(np.abs(moved - still) / still) > 1e-3, "the pitch change must move D_Y 100x beyond the tolerance"
    diag = peer.wait_diagnostics(lambda d: d.get("pose_source") == "odometry", what="pose from odometry")
    assert float(diag["camera_pitch"]) == pytest.approx(0.02, abs=1e-6)

    stale = depth_of(send_and_wait(peer, image, camera, t0 + 3 * SEC, "depth_vertical"))
    np.testing.assert_allclose(stale, still, rtol=1e-5, equal_nan=True)
    peer.wait_diagnostics(lambda d: d.get("pose_source") == "parameter (odometry stale)", what="stale fallback")

    bad = odometry_message(0.0, t0 + 4 * SEC)
    bad.pose.pose.orientation.y = math.nan
    peer.odom_pub.publish(bad)
    peer.odom_pub.publish(odometry_message(0.01 + 0.6, t0 + 4 * SEC))  # implausible: 0.6 rad from rest
    peer.wait_diagnostics(lambda d: d.get("rejected.odometry") == "2" and d.get("odometry_in") == "4",
                          what="2 rejected odometry messages, all 4 counted in")


def test_temporal_publishes_the_filtered_depth_with_the_motion_from_odometry(ros, kitti_frame, tiny_checkpoint):
    """A drive 0.5 m a frame with its odometry: after the first frame the node publishes the temporal filter's
    depth (the core's, on the same predictions and poses), the cues stay the frame's own; a jump in time and a
    frame without odometry restart the filter and publish the prediction itself; diagnostics say which."""
    from gvdepth_core.inference.scan import ground_from_optical
    from gvdepth_core.temporal.temporal_depth import TemporalDepth
    from gvdepth_ros.settings import NodeSettings, temporal_config

    image, camera = kitti_frame
    node, peer = ros(temporal=True, ego_motion="odom", odometry_timeout=0.2)
    reference = TemporalDepth(temporal_config(NodeSettings(temporal=True)), "odom")
    t0 = 200 * SEC
    stamps = [t0, t0 + SEC // 10, t0 + 2 * SEC // 10, t0 + 3 * SEC]  # the last 2.7 s later: a jump in time
    rgb = image[..., ::-1]
    for k, stamp_ns in enumerate(stamps):
        body = np.eye(4)
        body[0, 3] = 0.5 * k  # base_link drives along odom's x
        peer.odom_pub.publish(odometry_message(0.0, stamp_ns, pose=body))
        peer.wait_diagnostics(lambda d: d.get("odometry_in") == str(k + 1), what=f"odometry {k + 1}")
        depth = depth_of(send_and_wait(peer, image, camera, stamp_ns, "depth"))
        of_frame = lambda: [m for m in peer.received["depth_focal"]  # noqa: E731
                            if m.header.stamp.sec * SEC + m.header.stamp.nanosec == stamp_ns]
        peer.wait_for(of_frame, 30, "depth_focal")
        focal = depth_of(of_frame()[0])
        single = expected(tiny_checkpoint, image, camera, height_m=1.65, pitch_rad=-0.01)
        pose = body @ ground_from_optical(single.network_camera)  # the parameters' mounting under base_link
        want = reference.update(single, stamp_ns, rgb, pose, "odom")
        np.testing.assert_allclose(depth, want.prediction.depth, rtol=1e-4, equal_nan=True)
        np.testing.assert_allclose(focal, single.depth_focal, rtol=1e-5, equal_nan=True)
        if k in (0, 3):  # a (re)start publishes the prediction itself
            np.testing.assert_allclose(depth, single.depth, rtol=1e-5, equal_nan=True)
        else:
            assert not np.allclose(depth, single.depth, rtol=1e-3, equal_nan=True)
    diag = peer.wait_diagnostics(lambda d: d.get("temporal.reset") == "time jump", what="the time jump's restart")
    assert diag["temporal"] == "on" and diag["temporal.ego_motion"] == "odom" and diag["temporal.restarts"] == "2"
    depth = depth_of(send_and_wait(peer, image, camera, t0 + 5 * SEC, "depth"))  # no odometry near this stamp
    np.testing.assert_allclose(depth, expected(tiny_checkpoint, image, camera, height_m=1.65, pitch_rad=-0.01).depth,
                               rtol=1e-5, equal_nan=True)
    diag = peer.wait_diagnostics(lambda d: d.get("temporal.reset") == "no motion", what="no pose: a restart")
    assert "odometry" in diag["temporal.no_pose"]


def test_every_bad_input_is_counted_while_valid_frames_keep_flowing(ros, kitti_frame):
    image, camera = kitti_frame
    # queue_policy "all" so that each bad frame reaches validation (with "latest" it may be dropped as busy first)
    node, peer = ros(max_image_pixels=600_000, camera_info_wait=1.0, queue_policy="all")
    t = [200 * SEC]

    def valid(gap=SEC):
        t[0] += gap
        send_and_wait(peer, image, camera, t[0])

    def bad(image_msg, info_msg):
        t[0] += SEC
        image_msg.header.stamp = camera_info_message(camera, t[0]).header.stamp
        if info_msg is not None:
            info_msg.header.stamp = image_msg.header.stamp
        peer.send(image_msg, info_msg)

    valid()
    bad(image_message(image, "bgr8", 0), None)  # no CameraInfo: given up after camera_info_wait
    peer.wait_diagnostics(lambda d: d.get("dropped.no_camera_info") == "1", what="the image without CameraInfo")
    valid()
    msg = image_message(image, "bgr8", 0)
    msg.encoding = "yuv422"
    bad(msg, camera_info_message(camera, 0))
    msg = image_message(image, "bgr8", 0)
    msg.step -= 3  # step/size mismatch
    bad(msg, camera_info_message(camera, 0))
    info = camera_info_message(camera, 0)
    info.k[0] = 0.0  # zero focal length
    bad(image_message(image, "bgr8", 0), info)
    info = camera_info_message(camera, 0)
    info.k[4] = math.nan
    bad(image_message(image, "bgr8", 0), info)
    bad(image_message(image, "bgr8", 0), camera_info_message(camera.resize(640, 480), 0))  # other aspect ratio
    bad(image_message(np.zeros((1, 1, 3), np.uint8), "bgr8", 0), camera_info_message(camera.resize(1, 1), 0))
    bad(image_message(np.zeros((800, 1000, 3), np.uint8), "bgr8", 0), camera_info_message(camera.resize(1000, 800), 0))
    valid()
    # CameraInfo for half the resolution at the same aspect ratio is rescaled, not rejected
    half = camera.resize(621, 188)
    t[0] += SEC
    peer.send(image_message(image, "bgr8", t[0]), camera_info_message(half, t[0]))
    valid()

    reasons = {"no_camera_info": 1, "unsupported_encoding": 1, "bad_image": 1, "bad_camera_info": 2,
               "camera_info_mismatch": 1, "bad_image_size": 2}
    try:
        diag = peer.wait_diagnostics(lambda d: d["frames_pending"] == "0" and
                                     all(d.get(f"dropped.{k}") == str(v) for k, v in reasons.items()),
                                     what=f"drop counts {reasons}")
    except TimeoutError as err:
        raise AssertionError(f"{err}; last diagnostics: {peer.diagnostics()}\n{node.output()[-4000:]}") from err
    assert diag["frames_out"] == "5", diag
    assert diag["last_error"]

    # a burst: with queue_policy latest, frames are dropped while busy, and every one is accounted for
    [result] = peer.set_parameters(queue_policy="latest")
    assert result.successful, result.reason
    for i in range(20):
        t[0] += SEC // 100
        peer.send(image_message(image, "bgr8", t[0]), camera_info_message(camera, t[0]))
    try:
        diag = peer.wait_diagnostics(lambda d: int(d["frames_pending"]) == 0 and int(d["frames_in"]) == 33,
                                     what="the burst to be processed")
    except TimeoutError as err:
        raise AssertionError(f"{err}; last diagnostics: {peer.diagnostics()}\n{node.output()[-4000:]}") from err
    assert int(diag["frames_out"]) + int(diag["frames_dropped"]) == 33
    assert int(diag.get("dropped.busy", 0)) > 0
    valid()
    assert node.process.poll() is None, "the node must keep running"


@pytest.mark.parametrize("preset, height_m, pitch_deg", [("kitti", 1.659, -0.664), ("waymo", 2.145, -0.331)])
def test_a_params_file_sets_the_camera_setup(ros, kitti_frame, preset, height_m, pitch_deg):
    image, camera = kitti_frame
    node, peer = ros(params_file=REPO / "params" / f"{preset}.yaml")
    send_and_wait(peer, image, camera, 400 * SEC)
    diag = peer.wait_diagnostics(lambda d: d["frames_out"] == "1", what="one frame")
    assert float(diag["camera_height"]) == pytest.approx(height_m, abs=1e-4)
    assert float(diag["camera_pitch"]) == pytest.approx(math.radians(pitch_deg), abs=1e-6)


def test_bad_checkpoint_or_parameters_stop_the_start_with_a_clear_error(tmp_path, tiny_checkpoint):
    import torch

    torch.save({"not": "a checkpoint"}, tmp_path / "foreign.pt")
    env = ros_environment(next_domain_id())
    cases = [(["-p", f"checkpoint:={tmp_path / 'foreign.pt'}"], "is not a GVDepth checkpoint"),
             (["-p", f"checkpoint:={tmp_path / 'missing.pt'}"], "checkpoint not found"),
             (["-p", f"checkpoint:={tiny_checkpoint}", "-p", "camera_height:=-1.0"], "camera_height")]
    for args, message in cases:
        run = subprocess.run([sys.executable, "-m", "gvdepth_ros.node", "--ros-args", *args], env=env,
                             capture_output=True, text=True, timeout=60)
        assert run.returncode != 0, (args, run.stderr)
        assert message in run.stderr, run.stderr


def test_sigterm_mid_inference_shuts_down_cleanly(ros, kitti_frame):
    image, camera = kitti_frame
    node, peer = ros(inference_height=0, queue_policy="all")
    for i in range(5):
        peer.send(image_message(image, "bgr8", (300 + i) * SEC), camera_info_message(camera, (300 + i) * SEC))
    peer.wait_diagnostics(lambda d: int(d["frames_in"]) >= 2, what="frames in flight")
    assert node.stop(signal.SIGTERM) == 0, node.output()
    assert "Traceback" not in node.output(), node.output()


def test_with_several_workers_outputs_leave_in_arrival_order(ros, kitti_frame):
    # alternate a full-size and a small frame at native inference size: without the ordering, the small
    # frame's worker would finish and publish before the large frame's
    image, camera = kitti_frame
    small = cv2.resize(image, (310, 94), interpolation=cv2.INTER_AREA)
    small_camera = camera.resize(310, 94)
    node, peer = ros(inference_height=0, inference_workers=2, queue_policy="all")
    stamps = [(100 + i) * SEC for i in range(8)]
    for i, stamp_ns in enumerate(stamps):
        frame, cam = (image, camera) if i % 2 == 0 else (small, small_camera)
        peer.send(image_message(frame, "bgr8", stamp_ns), camera_info_message(cam, stamp_ns))
    try:
        peer.wait_for(lambda: len(peer.received["depth"]) >= 8 and len(peer.received["points"]) >= 8, 60,
                      "8 depth maps and point clouds")
    except TimeoutError as err:
        raise AssertionError(f"{err}; diagnostics: {peer.diagnostics()}\n{node.output()[-3000:]}") from err
    for topic in ("depth", "points", "uncertainty_vertical"):
        got = [m.header.stamp.sec * SEC + m.header.stamp.nanosec for m in peer.received[topic]]
        assert got == stamps, f"{topic} left out of order: {got}"
    assert [m.width for m in peer.received["depth"]] == [1242, 310] * 4


def test_uncertainty_gates_drop_points_and_depth_above_the_relative_threshold(ros, kitti_frame, tiny_checkpoint):
    """points_max_relative_uncertainty keeps exactly the points whose fused σ/D is at most the threshold;
    depth_max_relative_uncertainty (set at run time) puts NaN in 'depth' there, and 0 turns either gate off."""
    image, camera = kitti_frame
    reference = expected(tiny_checkpoint, image, camera, height_m=1.65, pitch_rad=-0.01)
    relative = reference.relative_uncertainty
    threshold = float(np.nanmedian(relative))
    node, peer = ros(points_max_relative_uncertainty=threshold)
    cloud = pointcloud2_to_array(send_and_wait(peer, image, camera, 20 * SEC, "points"))
    strided = relative[::4, ::4]
    keep = np.isfinite(reference.depth[::4, ::4]) & (strided <= threshold) & (reference.depth[::4, ::4] <= 80.0)
    assert 0.3 < len(cloud) / np.isfinite(strided).sum() < 0.7
    assert abs(len(cloud) - int(keep.sum())) <= max(3, keep.sum() // 1000)  # float rounding at the threshold only
    ungated_depth = depth_of(send_and_wait(peer, image, camera, 21 * SEC))
    np.testing.assert_allclose(ungated_depth, reference.depth, rtol=1e-5, equal_nan=True)

    [result] = peer.set_parameters(depth_max_relative_uncertainty=threshold)
    assert result.successful, result.reason
    gated = depth_of(send_and_wait(peer, image, camera, 22 * SEC))
    kept = np.isfinite(gated)
    assert 0.3 < kept.mean() / np.isfinite(ungated_depth).mean() < 0.7
    np.testing.assert_allclose(gated[kept], ungated_depth[kept], rtol=1e-5)
    assert (relative[~kept & np.isfinite(ungated_depth)] > threshold * 0.999).all()
    [result] = peer.set_parameters(depth_max_relative_uncertainty=-0.5)
    assert not result.successful


def test_a_checkpoints_recommended_gate_applies_at_the_default_settings(ros, kitti_frame, tiny_checkpoint, tmp_path):
    """points/depth_max_relative_uncertainty default to -1: the checkpoint's recommended σ/D gate (none: all)."""
    from gvdepth_core.inference.checkpoint import load_checkpoint, save_checkpoint

    image, camera = kitti_frame
    reference = expected(tiny_checkpoint, image, camera, height_m=1.65, pitch_rad=-0.01)
    threshold = float(np.nanmedian(reference.relative_uncertainty))
    model = load_checkpoint(tiny_checkpoint)
    model.recommended_gate = threshold
    gated_checkpoint = save_checkpoint(tmp_path / "gated.pt", model)
    node, peer = ros(checkpoint=str(gated_checkpoint))
    cloud = pointcloud2_to_array(send_and_wait(peer, image, camera, 20 * SEC, "points"))
    depth = depth_of(send_and_wait(peer, image, camera, 21 * SEC))
    strided = reference.relative_uncertainty[::4, ::4]
    keep = np.isfinite(reference.depth[::4, ::4]) & (strided <= threshold) & (reference.depth[::4, ::4] <= 80.0)
    assert abs(len(cloud) - int(keep.sum())) <= max(3, keep.sum() // 1000)
    assert 0.3 < np.isfinite(depth).mean() / np.isfinite(reference.depth).mean() < 0.7


def test_an_inference_height_outside_the_models_band_is_reported_once(ros, kitti_frame, tmp_path, tiny_model):
    """A checkpoint records its band; a height outside it still runs, with a WARN on /diagnostics naming it."""
    from gvdepth_core.inference.checkpoint import save_checkpoint
    from gvdepth_core.inference.resolution import ResolutionBand

    image, camera = kitti_frame
    banded = save_checkpoint(tmp_path / "banded.pt", tiny_model, resolution=ResolutionBand((64, 128), 96))
    node, peer = ros(checkpoint=str(banded), inference_height=-1)
    send_and_wait(peer, image, camera, 30 * SEC)
    diag = peer.wait_diagnostics(lambda d: d["frames_out"] == "1", what="one frame")
    assert diag["inference_height"] == "96" and diag["model_band"] == "64-128" and diag["resolution_warning"] == ""
    [result] = peer.set_parameters(inference_height=192)
    assert result.successful, result.reason
    send_and_wait(peer, image, camera, 31 * SEC)
    diag = peer.wait_diagnostics(lambda d: d["frames_out"] == "2" and d["resolution_warning"], what="the warning")
    assert "192 rows is outside the model's training band 64-128" in diag["resolution_warning"]
    assert diag["inference_height"] == "192"
    assert node.output().count("outside the model's training band") == 1


def test_the_node_keeps_megabyte_arrays_on_the_heap():
    """tune_heap(): a 2 MB array (a frame's map) comes from the heap, not from a fresh mapping whose pages fault in
    again on every frame (glibc's default maps blocks from 128 kB at first). Run in a subprocess, with and without."""
    import subprocess
    import sys

    script = """
import sys
from gvdepth_ros.node import tune_heap
if sys.argv[1] == "tuned":
    tune_heap()
def mappings():
    return sum(1 for _ in open("/proc/self/maps"))
before = mappings()
block = bytearray(2 * 1024 * 1024)
print(mappings() - before)
"""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    new = {mode: int(subprocess.run([sys.executable, "-c", script, mode], capture_output=True, text=True, env=env,
                                    check=True).stdout.split()[-1]) for mode in ("tuned", "default")}
    assert new["default"] >= 1 and new["tuned"] == 0, new


def distorted_camera_info(camera, stamp_ns, d=(-0.25, 0.06, 0.0005, -0.0005, 0.0), model="plumb_bob"):
    """The CameraInfo of a raw camera with a real lens whose rectified camera (P) is ``camera``."""
    info = camera_info_message(camera, stamp_ns)
    info.distortion_model, info.d = model, list(d)
    return info


def test_a_compressed_distorted_camera_gives_depth_in_the_rectified_camera_with_its_camera_info(
        ros, kitti_frame, tiny_checkpoint):
    """image_transport=compressed: JPEG CompressedImage on image/compressed from a camera with plumb_bob distortion;
    depth is the predictor's on the rectified image, in P's camera, and depth/camera_info carries that camera
    (distortion-free, depth's size, depth's header). A corrupt JPEG and an unknown lens are counted, not silent."""
    from gvdepth_core.inference.rectify import distort_image
    from gvdepth_ros.conversions import camera_info_lens, frame_input

    image, camera = kitti_frame
    info = distorted_camera_info(camera, 0)
    lens = camera_info_lens(info)
    raw = distort_image(image, lens)
    node, peer = ros(image_transport="compressed", queue_policy="all")
    stamp_ns = 1_700_000_100 * SEC + 5
    message = compressed_message(raw, stamp_ns)
    depth = send_and_wait(peer, message, distorted_camera_info(camera, stamp_ns), stamp_ns)
    peer.wait_for(lambda: any(m.header.stamp == depth.header.stamp for m in peer.received["depth/camera_info"]), 30,
                  "depth/camera_info")
    depth_info = next(m for m in peer.received["depth/camera_info"] if m.header.stamp == depth.header.stamp)
    assert depth_info.header.frame_id == depth.header.frame_id == "camera_optical"
    assert (depth_info.width, depth_info.height) == (depth.width, depth.height) == (1242, 375)
    assert not any(depth_info.d)
    np.testing.assert_allclose(depth_info.k, camera.K.ravel(), rtol=1e-9)  # P's camera: the rectified one
    np.testing.assert_allclose([depth_info.p[i] for i in (0, 2, 5, 6)], [camera.fx, camera.cx, camera.fy, camera.cy])
    # the node is a thin layer: the predictor on the same decoded, rectified frame
    frame = frame_input(message, distorted_camera_info(camera, stamp_ns), height_m=1.65, pitch_rad=-0.01)
    assert frame.rectified and frame.encoding == "bgr8"
    reference = expected(tiny_checkpoint, frame.array, frame.camera, height_m=1.65, pitch_rad=-0.01)
    np.testing.assert_allclose(depth_of(depth), reference.depth, rtol=1e-5, equal_nan=True)

    bad = compressed_message(raw, stamp_ns + SEC)
    bad.data = bytes(bad.data[: len(bad.data) // 50])
    peer.send(bad, distorted_camera_info(camera, stamp_ns + SEC))
    peer.send(compressed_message(raw, stamp_ns + 2 * SEC),
              distorted_camera_info(camera, stamp_ns + 2 * SEC, d=(0.1, 0.0, 0.0, 0.0), model="kannala_brandt"))
    send_and_wait(peer, compressed_message(raw, stamp_ns + 3 * SEC), distorted_camera_info(camera, stamp_ns + 3 * SEC),
                  stamp_ns + 3 * SEC)
    diag = peer.wait_diagnostics(lambda d: d.get("dropped.undecodable_image") == "1"
                                 and d.get("dropped.unsupported_distortion") == "1" and d["frames_out"] == "2",
                                 what="the corrupt JPEG and the unknown lens counted")
    assert diag["image_transport"] == "compressed" and diag["frames_in"] == "4"


def test_ground_frame_without_tf2_msgs_says_so_at_start_up(tiny_checkpoint):
    try:
        import tf2_msgs  # noqa: F401
        pytest.skip("tf2_msgs is installed here: the node subscribes to /tf_static")
    except ImportError:
        pass
    node = NodeProcess(next_domain_id(), checkpoint=str(tiny_checkpoint), backend="torch", ground_frame="base_footprint")
    try:
        assert node.process.wait(120) == 2
    finally:
        node.stop()
    output = node.output()
    assert "ground_frame is set, but tf2_msgs cannot be imported" in output and "camera_height" in output

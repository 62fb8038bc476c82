import math

import numpy as np
import pytest

from gvdepth_core.geometry import Camera
from gvdepth_core.predictor import InputError
from gvdepth_ros.conversions import (array_to_image_fields, camera_for_image, camera_from_camera_info,
                                     image_to_array, pitch_from_quaternion, pointcloud2_fields, pointcloud2_to_array)

sensor_msgs = pytest.importorskip("sensor_msgs.msg", reason="ROS message wheels not installed")


def rclpy_image(array, encoding):
    return sensor_msgs.Image(**array_to_image_fields(array, encoding))


def rosbags_image(array, encoding):
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    Image, Header, Time = (store.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header",
                                                    "builtin_interfaces/msg/Time"))
    fields = array_to_image_fields(array, encoding)
    fields["data"] = np.frombuffer(fields["data"], np.uint8)  # rosbags holds byte arrays as ndarrays
    return Image(header=Header(stamp=Time(sec=1, nanosec=2), frame_id="cam"), **fields)


@pytest.mark.parametrize("make", [rclpy_image, rosbags_image])
@pytest.mark.parametrize("encoding, shape, dtype", [("rgb8", (5, 7, 3), np.uint8), ("bgr8", (5, 7, 3), np.uint8),
                                                    ("mono8", (5, 7), np.uint8), ("mono16", (5, 7), np.uint16),
                                                    ("32FC1", (5, 7), np.float32)])
def test_image_round_trip_for_rclpy_and_rosbags_messages(make, encoding, shape, dtype):
    array = (np.random.default_rng(0).random(shape) * 200).astype(dtype)
    back, enc = image_to_array(make(array, encoding))
    assert enc == encoding and back.dtype == dtype
    np.testing.assert_array_equal(back, array)


def test_padded_rows_and_big_endian_images_decode():
    array = np.arange(12, dtype=np.uint16).reshape(3, 4)
    msg = sensor_msgs.Image(height=3, width=4, encoding="16UC1", is_bigendian=1, step=10,
                            data=b"".join(row.astype(">u2").tobytes() + b"\0\0" for row in array))
    back, enc = image_to_array(msg)
    assert enc == "mono16"
    np.testing.assert_array_equal(back, array)


@pytest.mark.parametrize("fields, message", [
    (dict(encoding="yuv422"), "unsupported image encoding"),
    (dict(step=10), "smaller than width"),
    (dict(data=b"\0" * 5), "expected step x height"),
    (dict(height=0, data=b""), "is empty"),
])
def test_malformed_images_are_rejected_with_a_reason(fields, message):
    base = array_to_image_fields(np.zeros((4, 6, 3), np.uint8), "rgb8")
    with pytest.raises(InputError, match=message):
        image_to_array(sensor_msgs.Image(**{**base, **fields}))


def camera_info(**overrides):
    msg = sensor_msgs.CameraInfo(width=1242, height=375)
    msg.k = [721.5, 0.0, 609.6, 0.0, 721.5, 172.9, 0.0, 0.0, 1.0]
    msg.p = [700.0, 0.0, 600.0, 45.0, 0.0, 700.0, 170.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    for key, value in overrides.items():
        setattr(msg, key, value)
    return msg


def test_camera_info_to_camera_from_K_or_P():
    cam = camera_from_camera_info(camera_info(), height_m=1.65, pitch_rad=-0.01)
    assert (cam.fx, cam.cy, cam.width, cam.height_m) == (721.5, 172.9, 1242, 1.65)
    rect = camera_from_camera_info(camera_info(), height_m=1.65, pitch_rad=0.0, use_projection=True)
    assert (rect.fx, rect.cx) == (700.0, 600.0)


@pytest.mark.parametrize("k, message", [
    ([0.0, 0, 609.6, 0, 721.5, 172.9, 0, 0, 1], "focal length must be positive"),
    ([math.nan, 0, 609.6, 0, 721.5, 172.9, 0, 0, 1], "NaN or inf"),
])
def test_bad_camera_info_is_rejected(k, message):
    with pytest.raises(InputError, match=message):
        camera_from_camera_info(camera_info(k=k), height_m=1.65, pitch_rad=0.0)


def test_camera_info_of_another_resolution_is_rescaled_only_at_the_same_aspect():
    cam = Camera(721.5, 721.5, 609.6, 172.9, 1242, 375)
    half = camera_for_image(cam, 621, 188)
    assert half == cam.resize(621, 188)
    with pytest.raises(InputError, match="different aspect ratio"):
        camera_for_image(cam, 640, 480)


def test_a_frames_camera_is_its_camera_infos_at_the_images_size_with_the_frames_pose():
    """frame_camera: the one path of node, replay and bag samples; the two failures stay apart (the node counts
    them under different reasons)."""
    from gvdepth_ros.conversions import CameraInfoMismatch, frame_camera

    info = camera_info()
    full = camera_from_camera_info(info, height_m=1.4, pitch_rad=-0.02)
    assert frame_camera(info, full.width // 2, full.height // 2, height_m=1.4, pitch_rad=-0.02) == \
        full.resize(full.width // 2, full.height // 2)
    with pytest.raises(CameraInfoMismatch):
        frame_camera(info, 640, 640, height_m=1.4, pitch_rad=0.0)
    with pytest.raises(InputError) as bad:
        frame_camera(camera_info(k=[0.0] * 9), full.width, full.height, height_m=1.4, pitch_rad=0.0)
    assert not isinstance(bad.value, CameraInfoMismatch)


def test_pitch_from_quaternion():
    angle = math.radians(3.0)  # rotation about +y (left): nose down in REP-103
    assert pitch_from_quaternion(0.0, math.sin(angle / 2), 0.0, math.cos(angle / 2)) == pytest.approx(angle)
    with pytest.raises(InputError, match="NaN"):
        pitch_from_quaternion(0.0, math.nan, 0.0, 1.0)
    with pytest.raises(InputError, match="zero length"):
        pitch_from_quaternion(0.0, 0.0, 0.0, 0.0)


def test_pointcloud2_round_trip_through_an_rclpy_message():
    points = np.zeros(5, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("rgb", "u4")])
    points["x"], points["z"], points["rgb"] = np.arange(5), 10 + np.arange(5), 0xFF00FF
    fields = pointcloud2_fields(points)
    assert fields["is_dense"] and fields["point_step"] == 16
    fields["fields"] = [sensor_msgs.PointField(**f) for f in fields["fields"]]
    msg = sensor_msgs.PointCloud2(**fields)
    back = pointcloud2_to_array(msg)
    for name in points.dtype.names:
        np.testing.assert_array_equal(back[name], points[name])
    organized = np.full((2, 3), np.nan, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    fields = pointcloud2_fields(organized)
    assert (fields["height"], fields["width"], fields["is_dense"]) == (2, 3, False)


def test_camera_info_fields_round_trip_through_camera_from_camera_info():
    from types import SimpleNamespace

    from gvdepth_ros.conversions import camera_info_fields

    camera = Camera(fx=721.5, fy=720.0, cx=609.6, cy=172.8, width=1242, height=375, height_m=1.65, pitch_rad=0.0)
    msg = SimpleNamespace(**camera_info_fields(camera))
    for use_projection in (False, True):
        back = camera_from_camera_info(msg, height_m=1.65, pitch_rad=0.0, use_projection=use_projection)
        assert (back.fx, back.fy, back.cx, back.cy, back.width, back.height) == (721.5, 720.0, 609.6, 172.8, 1242, 375)

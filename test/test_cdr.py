import numpy as np
import pytest

from gvdepth_ros.cdr import CdrWriter, image_bytes, serialize_image, serialize_pointcloud2
from gvdepth_ros.conversions import array_to_image_fields, image_to_array, pointcloud2_fields, pointcloud2_to_array

serialization = pytest.importorskip("rclpy.serialization", reason="rclpy wheels not installed")
sensor_msgs = pytest.importorskip("sensor_msgs.msg", reason="ROS message wheels not installed")
from std_msgs.msg import Header  # noqa: E402


def header(frame_id: str, sec: int = 1_700_000_000, nanosec: int = 123_456_789) -> Header:
    h = Header(frame_id=frame_id)
    h.stamp.sec, h.stamp.nanosec = sec, nanosec
    return h


def rosbags_decode(data: bytes, typename: str):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(data, typename)


# frame_id lengths 0..4 put every later field at each alignment offset mod 4
@pytest.mark.parametrize("frame_id", ["", "a", "ab", "abc", "camera_optical_frame"])
@pytest.mark.parametrize("encoding, shape, dtype", [("32FC1", (3, 5), np.float32), ("bgr8", (4, 3, 3), np.uint8),
                                                    ("mono16", (2, 7), np.uint16), ("mono8", (3, 3), np.uint8)])
def test_image_bytes_decode_as_the_message_rclpy_would_send(frame_id, encoding, shape, dtype):
    array = (np.random.default_rng(1).random(shape) * 250).astype(dtype)
    data = serialize_image(header(frame_id), array_to_image_fields(array, encoding, copy=False))
    assert image_bytes(header(frame_id), array, encoding) == data  # the node's shorthand
    expected = sensor_msgs.Image(header=header(frame_id), **array_to_image_fields(array, encoding))
    # rclpy's own bytes for the same message may differ in padding only: compare the decoded messages
    assert serialization.deserialize_message(data, sensor_msgs.Image) == expected
    msg = rosbags_decode(data, "sensor_msgs/msg/Image")
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == (frame_id, 1_700_000_000, 123_456_789)
    back, _ = image_to_array(msg)
    np.testing.assert_array_equal(back, array)


@pytest.mark.parametrize("frame_id", ["", "ab", "camera_optical"])
@pytest.mark.parametrize("organized", [False, True])
def test_pointcloud2_bytes_decode_as_the_message_rclpy_would_send(frame_id, organized):
    rng = np.random.default_rng(2)
    points = np.zeros((3, 4) if organized else 7, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])
    for name in ("x", "y", "z"):
        points[name] = rng.random(points.shape)
    points["rgb"] = rng.integers(0, 2**24, points.shape, dtype=np.uint32).view(np.float32)
    if organized:
        points["x"][1, 2] = np.nan  # organized clouds keep invalid points as NaN: not dense
    data = serialize_pointcloud2(header(frame_id), pointcloud2_fields(points, copy=False))
    fields = pointcloud2_fields(points)
    fields["fields"] = [sensor_msgs.PointField(**f) for f in fields["fields"]]
    expected = sensor_msgs.PointCloud2(header=header(frame_id), **fields)
    decoded = serialization.deserialize_message(data, sensor_msgs.PointCloud2)
    assert decoded == expected and decoded.is_dense is not organized
    back = pointcloud2_to_array(rosbags_decode(data, "sensor_msgs/msg/PointCloud2"))
    np.testing.assert_array_equal(back.view(np.uint8), points.reshape(-1).view(np.uint8))


def test_writer_aligns_each_primitive_from_after_the_encapsulation_header():
    out = CdrWriter()
    out.uint8(7)
    out.uint32(0x01020304)
    out.string("ab")
    out.uint8(1)
    out.int32(-2)
    data = out.tobytes()
    assert data[:4] == b"\x00\x01\x00\x00"
    body = data[4:]
    assert body == (b"\x07\x00\x00\x00" + b"\x04\x03\x02\x01" + b"\x03\x00\x00\x00ab\x00"
                    + b"\x01" + b"\xfe\xff\xff\xff")


def test_image_bytes_take_the_pixels_once_and_keep_no_reference():
    array = np.arange(12, dtype=np.float32).reshape(3, 4)
    fields = array_to_image_fields(array, "32FC1", copy=False)
    assert np.shares_memory(np.frombuffer(fields["data"], np.float32), array)  # a view, no copy yet
    data = serialize_image(header("cam"), fields)
    array[:] = -1.0  # the bytes are a copy: later writes to the map do not reach a sent message
    back, _ = image_to_array(serialization.deserialize_message(data, sensor_msgs.Image))
    np.testing.assert_array_equal(back, np.arange(12, dtype=np.float32).reshape(3, 4))

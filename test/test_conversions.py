import math

import numpy as np
import pytest

from gvdepth_core.geometry.formulas import Camera
from gvdepth_core.inference.predictor import InputError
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


# ---- CompressedImage (image_transport's compressed plugin) ------------------------------------------------------------
def compressed(array_bgr_or_grey: np.ndarray, codec: str, fmt: str, rosbags: bool = False):
    import cv2

    ok, data = cv2.imencode(f".{codec}", array_bgr_or_grey, [cv2.IMWRITE_JPEG_QUALITY, 95] if codec == "jpg" else [])
    assert ok
    if rosbags:
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_JAZZY)
        Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
        return store.types["sensor_msgs/msg/CompressedImage"](header=Header(stamp=Time(sec=1, nanosec=2), frame_id="c"),
                                                              format=fmt, data=data.ravel())
    return sensor_msgs.CompressedImage(format=fmt, data=data.tobytes())


def smooth_colour(height=40, width=64) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    return np.stack([u * 3, v * 5, (u + v) * 2], -1).clip(0, 255).astype(np.uint8)


@pytest.mark.parametrize("rosbags", [False, True])
def test_jpeg_and_png_compressed_images_decode_as_the_plugin_wrote_them(rosbags):
    from gvdepth_ros.conversions import compressed_to_array, is_compressed, message_to_array

    bgr = smooth_colour()
    msg = compressed(bgr, "jpg", "rgb8; jpeg compressed bgr8", rosbags)
    assert is_compressed(msg)
    array, encoding = message_to_array(msg)
    assert encoding == "bgr8" and array.shape == bgr.shape
    assert np.abs(array.astype(int) - bgr).mean() < 3  # lossy, but the colours stay in their channels
    array, encoding = compressed_to_array(compressed(bgr, "png", "bgr8; png compressed bgr8", rosbags))
    assert encoding == "bgr8" and np.array_equal(array, bgr)  # lossless
    grey = bgr[..., 1].copy()
    assert compressed_to_array(compressed(grey, "png", "mono8; png compressed mono8", rosbags))[1] == "mono8"
    deep = (grey.astype(np.uint16) * 200)
    array, encoding = compressed_to_array(compressed(deep, "png", "mono16; png compressed mono16", rosbags))
    assert encoding == "mono16" and np.array_equal(array, deep)


def test_an_undecodable_or_depth_compressed_image_is_a_clear_error():
    from gvdepth_ros.conversions import UndecodableImage, compressed_to_array

    good = compressed(smooth_colour(), "jpg", "rgb8; jpeg compressed bgr8")
    with pytest.raises(UndecodableImage, match="do not decode"):
        compressed_to_array(sensor_msgs.CompressedImage(format="jpeg", data=bytes(good.data[:50])))
    with pytest.raises(UndecodableImage, match="no data"):
        compressed_to_array(sensor_msgs.CompressedImage(format="jpeg", data=b""))
    with pytest.raises(InputError, match="compressedDepth"):
        compressed_to_array(sensor_msgs.CompressedImage(format="16UC1; compressedDepth png", data=bytes(good.data)))


# ---- the frame input: decoded, rectified where the CameraInfo has a lens --------------------------------------------
def distorted_info(model="plumb_bob", d=(-0.3, 0.1, 0.0, 0.0, 0.0), width=320, height=200):
    msg = sensor_msgs.CameraInfo(width=width, height=height, distortion_model=model, d=list(d))
    msg.k = [250.0, 0.0, 160.0, 0.0, 250.0, 100.0, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [230.0, 0.0, 158.0, 0.0, 0.0, 230.0, 101.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def test_a_distorted_camera_info_rectifies_to_p_and_a_pinhole_one_passes_through():
    from gvdepth_core.inference.rectify import Lens, distort_image
    from gvdepth_ros.conversions import frame_input

    info = distorted_info()
    u, v = np.meshgrid(np.arange(320), np.arange(200))
    scene = np.stack([127 + 100 * np.sin(u / 7.0) * np.cos(v / 9.0)] * 3, -1).astype(np.uint8)  # texture everywhere
    lens = Lens.from_arrays("plumb_bob", info.d, info.k, info.r, info.p, 320, 200)
    raw = distort_image(scene, lens)
    frame = frame_input(rclpy_image(raw, "bgr8"), info, height_m=1.6, pitch_rad=-0.01)
    assert frame.rectified and (frame.camera.fx, frame.camera.cx, frame.camera.cy) == (230.0, 158.0, 101.0)
    assert frame.camera.height_m == 1.6 and frame.camera.pitch_rad == -0.01
    centre = (slice(40, 160), slice(60, 260))
    assert np.abs(frame.array[centre].astype(int) - scene[centre]).mean() < 3  # the lens undone
    assert np.abs(raw[centre].astype(int) - scene[centre]).mean() > 10
    plain = frame_input(rclpy_image(scene, "bgr8"), distorted_info(d=(0.0,) * 5), height_m=1.6, pitch_rad=0.0)
    assert not plain.rectified and plain.camera.fx == 250.0 and plain.array is not None
    np.testing.assert_array_equal(plain.raw_to_camera(np.eye(4)), np.eye(4))


def test_a_rectifying_rotation_carries_raw_frame_data_into_the_rectified_camera():
    from gvdepth_ros.conversions import frame_input

    angle = np.radians(3.0)
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    info = distorted_info(d=(0.0,) * 5)
    info.r = R.ravel().tolist()
    frame = frame_input(rclpy_image(smooth_colour(200, 320), "bgr8"), info, height_m=1.6, pitch_rad=0.0)
    assert frame.rectified
    lidar_to_raw = np.eye(4)
    lidar_to_raw[:3, 3] = [0.1, -0.2, 0.3]
    np.testing.assert_allclose(frame.raw_to_camera(lidar_to_raw)[:3, :3], R)
    np.testing.assert_allclose(frame.raw_to_camera(lidar_to_raw)[:3, 3], R @ [0.1, -0.2, 0.3])


def test_rectified_input_takes_p_and_applies_neither_the_lens_nor_r():
    """A KITTI converter's CameraInfo: R_rect_00 (0.87°, mostly roll) kept in R for images already rectified. With
    rectified_input the image passes untouched in P's camera, as if R were the identity."""
    from gvdepth_ros.conversions import frame_input

    import cv2

    R = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(0.87)]))[0]
    info = distorted_info(d=(0.0,) * 5)
    info.r = R.ravel().tolist()
    identity = distorted_info(d=(0.0,) * 5)
    identity.k = list(identity.p[:3]) + list(identity.p[4:7]) + list(identity.p[8:11])  # K = P's camera
    image = smooth_colour(200, 320)
    rotated = frame_input(rclpy_image(image, "bgr8"), info, height_m=1.6, pitch_rad=0.0)
    assert rotated.rectified and not np.array_equal(rotated.array, image)  # without it: rotated a second time
    given = frame_input(rclpy_image(image, "bgr8"), info, height_m=1.6, pitch_rad=0.0, rectified=True)
    plain = frame_input(rclpy_image(image, "bgr8"), identity, height_m=1.6, pitch_rad=0.0)
    assert not given.rectified and np.array_equal(given.array, image)
    assert given.camera == plain.camera and (given.camera.fx, given.camera.cx) == (230.0, 158.0)
    np.testing.assert_array_equal(given.raw_to_camera(np.eye(4)), np.eye(4))
    distorted = frame_input(rclpy_image(image, "bgr8"), distorted_info(), height_m=1.6, pitch_rad=0.0, rectified=True)
    assert np.array_equal(distorted.array, image)  # image_rect's camera_info still carries D: not applied


def test_an_unknown_distortion_model_is_refused_never_a_silent_pinhole():
    from gvdepth_ros.conversions import UnsupportedLens, camera_info_lens, frame_input

    with pytest.raises(UnsupportedLens, match="'kannala_brandt' is not supported"):
        frame_input(rclpy_image(smooth_colour(200, 320), "bgr8"), distorted_info("kannala_brandt", (0.1, 0, 0, 0)),
                    height_m=1.6, pitch_rad=0.0)
    assert camera_info_lens(distorted_info("kannala_brandt", (0.0,) * 4)) is None  # no distortion: nothing to undo
    with pytest.raises(InputError, match="aspect ratio"):
        frame_input(rclpy_image(smooth_colour(200, 200), "bgr8"), distorted_info(), height_m=1.6, pitch_rad=0.0)


def test_the_stereo_baseline_comes_from_the_two_camera_infos_projections():
    from types import SimpleNamespace

    from gvdepth_core.geometry.camera import Camera
    from gvdepth_ros.conversions import NotAStereoPair, camera_info_fields, stereo_baseline_m

    camera = Camera(721.5, 721.5, 609.6, 172.9, 1242, 375, 1.65, 0.0)

    def info(cam, baseline):
        return SimpleNamespace(**camera_info_fields(cam, baseline))
    assert stereo_baseline_m(info(camera, 0.0), info(camera, 0.537)) == pytest.approx(0.537)
    rosbag1 = SimpleNamespace(P=camera_info_fields(camera, 0.537)["p"])  # ROS 1 spelling
    assert stereo_baseline_m(info(camera, 0.0), rosbag1) == pytest.approx(0.537)
    with pytest.raises(NotAStereoPair, match="not the right camera"):
        stereo_baseline_m(info(camera, 0.537), info(camera, 0.0))  # left and right swapped
    other = Camera(700.0, 700.0, 609.6, 172.9, 1242, 375, 1.65, 0.0)
    with pytest.raises(NotAStereoPair, match="not one rectified camera"):
        stereo_baseline_m(info(camera, 0.0), info(other, 0.537))

"""Message <-> numpy conversions, shared by the live node and the bag tools.

No rclpy import: every function reads attributes (``msg.height``, ``msg.k``, ...) that rclpy messages and
rosbags-decoded messages both have, and writers return plain field dicts that the caller passes to its
own message class (``sensor_msgs.msg.Image(**fields)`` or the rosbags typestore's class).
"""
from __future__ import annotations

import array as array_module
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gvdepth_core.geometry.camera import Camera, CameraError
from gvdepth_core.inference.predictor import InputError
from gvdepth_core.inference.rectify import Lens, LensError, RectifierCache

#: bytes per pixel and numpy dtype / channel count per sensor_msgs/Image encoding this package reads or writes.
ENCODINGS = {
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "mono8": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "16UC1": (np.uint16, 1),
    "32FC1": (np.float32, 1),
}


def image_to_array(msg: Any) -> tuple[np.ndarray, str]:
    """sensor_msgs/Image -> (H x W [x C] array view, encoding). ``16UC1`` reads as ``mono16``.

    Raises :class:`InputError` for an unsupported encoding or a step/size that does not match the data.
    """
    encoding = str(msg.encoding)
    if encoding not in ENCODINGS:
        raise InputError(f"unsupported image encoding {encoding!r}; supported: {', '.join(ENCODINGS)}")
    dtype, channels = ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height < 1 or width < 1:
        raise InputError(f"image size {width}x{height} is empty")
    row_bytes = width * channels * np.dtype(dtype).itemsize
    if step < row_bytes:
        raise InputError(f"image step {step} is smaller than width x pixel size = {row_bytes} bytes")
    data = msg.data if isinstance(msg.data, (bytes, bytearray, memoryview)) else np.asarray(msg.data, np.uint8)
    buffer = np.frombuffer(data, dtype=np.uint8)
    if buffer.size != step * height:
        raise InputError(f"image data has {buffer.size} bytes, expected step x height = {step * height}")
    rows = buffer.reshape(height, step)[:, :row_bytes]
    big_endian = bool(getattr(msg, "is_bigendian", False))
    pixel = np.dtype(dtype).newbyteorder(">" if big_endian else "<")
    array = np.ascontiguousarray(rows).view(pixel).reshape((height, width, channels) if channels > 1 else (height, width))
    if big_endian:
        array = array.astype(np.dtype(dtype).newbyteorder("="))
    return array, ("mono16" if encoding == "16UC1" else encoding)


class UndecodableImage(InputError):
    """A sensor_msgs/CompressedImage whose bytes do not decode as the image its format names."""


def compressed_to_array(msg: Any) -> tuple[np.ndarray, str]:
    """sensor_msgs/CompressedImage (image_transport's ``compressed`` plugin: ``jpeg`` or ``png``) -> (H x W [x C] array,
    encoding). Colour decodes as ``bgr8`` (the plugin compresses colour as bgr8: ``rgb8; jpeg compressed bgr8``), grey
    as ``mono8``, 16-bit PNG as ``mono16``; the bytes decide, the format string only names them.

    Raises :class:`UndecodableImage` for bytes that do not decode, and :class:`InputError` for a depth stream
    (``compressedDepth``) or a pixel layout this package cannot read.
    """
    import cv2

    fmt = str(msg.format)
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        raise InputError(f"CompressedImage format {fmt!r} is image_transport's compressedDepth (a depth stream), "
                         "not a camera image")
    data = msg.data if isinstance(msg.data, (bytes, bytearray, memoryview)) else np.asarray(msg.data, np.uint8)
    buffer = np.frombuffer(data, dtype=np.uint8)
    if buffer.size == 0:
        raise UndecodableImage(f"CompressedImage ({fmt or 'no format'}) has no data")
    array = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
    if array is None:
        raise UndecodableImage(f"CompressedImage ({fmt or 'no format'}): {buffer.size} bytes that do not decode "
                               "as JPEG or PNG")
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if array.ndim == 2:
        if array.dtype == np.uint8:
            return array, "mono8"
        if array.dtype == np.uint16:
            return array, "mono16"
    elif array.dtype == np.uint8 and array.shape[2] in (3, 4):
        return (array if array.shape[2] == 3 else np.ascontiguousarray(array[..., :3])), "bgr8"
    raise InputError(f"CompressedImage ({fmt}) decodes to {array.dtype} with {array.shape[2] if array.ndim == 3 else 1} "
                     "channel(s); readable: 8-bit grey or colour, 16-bit grey")


def is_compressed(msg: Any) -> bool:
    """Whether ``msg`` is a sensor_msgs/CompressedImage (it has ``format`` where an Image has ``encoding``)."""
    return hasattr(msg, "format") and not hasattr(msg, "encoding")


def message_to_array(msg: Any) -> tuple[np.ndarray, str]:
    """An Image or CompressedImage -> (array, encoding): :func:`image_to_array` or :func:`compressed_to_array`."""
    return compressed_to_array(msg) if is_compressed(msg) else image_to_array(msg)


def message_bytes(array: np.ndarray) -> array_module.array:
    """A C-contiguous array's bytes as ``array.array('B')``, in one copy.

    rclpy's uint8[] setters keep an ``array.array('B')`` as it is; ``bytes`` is copied once more (2.4x
    slower for a 375 x 1242 depth image) and an ndarray element by element (~60x slower).
    """
    data = array_module.array("B")
    data.frombytes(memoryview(np.ascontiguousarray(array)).cast("B"))
    return data


def _message_data(array: np.ndarray, copy: bool) -> Any:
    # copy=False: a view for :mod:`gvdepth_ros.cdr`, which copies it once into the serialized message
    return message_bytes(array) if copy else memoryview(array).cast("B")


def array_to_image_fields(array: np.ndarray, encoding: str, *, copy: bool = True) -> dict[str, Any]:
    """H x W [x C] array -> the fields of a sensor_msgs/Image (without header), data as :func:`message_bytes`,
    or with ``copy=False`` a memoryview of the (little-endian, contiguous) pixels, valid while they live."""
    if encoding not in ENCODINGS:
        raise ValueError(f"cannot write encoding {encoding!r}")
    dtype, channels = ENCODINGS[encoding]
    array = np.ascontiguousarray(array, dtype=np.dtype(dtype).newbyteorder("<"))
    if array.ndim != (3 if channels > 1 else 2) or (channels > 1 and array.shape[2] != channels):
        raise ValueError(f"{encoding} needs shape H x W{' x %d' % channels if channels > 1 else ''}, got {array.shape}")
    return {"height": array.shape[0], "width": array.shape[1], "encoding": encoding, "is_bigendian": 0,
            "step": array.shape[1] * channels * array.itemsize, "data": _message_data(array, copy)}


def camera_info_fields(camera: Camera, baseline_m: float = 0.0) -> dict[str, Any]:
    """Camera -> the fields of a rectified, undistorted sensor_msgs/CameraInfo (without header); the
    inverse of :func:`camera_from_camera_info`. Matrices are float64 arrays, as rosbags needs. ``baseline_m``: the
    right camera of a rectified pair, ``P[0, 3] = -f_x B``."""
    return {"width": camera.width, "height": camera.height, "distortion_model": "plumb_bob", "d": np.zeros(5),
            "k": camera.K.reshape(-1).astype(np.float64), "r": np.eye(3).reshape(-1),
            "p": np.array([camera.fx, 0, camera.cx, -camera.fx * baseline_m, 0, camera.fy, camera.cy, 0, 0, 0, 1, 0],
                          np.float64)}


def camera_from_camera_info(msg: Any, *, height_m: float, pitch_rad: float, use_projection: bool = False) -> Camera:
    """sensor_msgs/CameraInfo -> Camera. ``use_projection`` reads P (rectified images) instead of K.

    Raises :class:`InputError` naming the bad value (zero or NaN focal length, empty size, ...).
    """
    # rosbag1 messages (ROS 1 field names) spell them K and P
    field = "p" if use_projection else "k"
    values = np.asarray(getattr(msg, field, None) if hasattr(msg, field) else getattr(msg, field.upper()),
                        dtype=np.float64)
    name = "P" if use_projection else "K"
    if values.size != (12 if use_projection else 9):
        raise InputError(f"CameraInfo.{name.lower()} has {values.size} values")
    if not np.isfinite(values).all():
        raise InputError(f"CameraInfo.{name.lower()} contains NaN or inf")
    try:
        return Camera.from_K(values, int(msg.width), int(msg.height), height_m, pitch_rad)
    except CameraError as err:
        raise InputError(f"CameraInfo: {err}") from err


class CameraInfoMismatch(InputError):
    """A CameraInfo that describes an image of another aspect ratio than the one it came with."""


def frame_camera(info: Any, width: int, height: int, *, height_m: float, pitch_rad: float,
                 use_projection: bool = False) -> Camera:
    """The camera of one frame: its CameraInfo's intrinsics (K, or P for rectified images) at the image's own size
    ``width`` x ``height``, with the frame's camera height and pitch. The one path the node, replay and bag samples
    take. Raises :class:`InputError` for a bad CameraInfo, :class:`CameraInfoMismatch` for one of another image."""
    camera = camera_from_camera_info(info, height_m=height_m, pitch_rad=pitch_rad, use_projection=use_projection)
    return camera_for_image(camera, width, height)


class UnsupportedLens(InputError):
    """A CameraInfo whose distortion cannot be rectified (unknown model, wrong coefficient count): never a silent
    pinhole."""


def info_matrix(msg: Any, name: str) -> Any:
    """A CameraInfo's ``d``, ``k``, ``r`` or ``p`` as stored (rosbag1 messages spell them D, K, R, P); None if absent."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper(), None)


class NotAStereoPair(InputError):
    """Two CameraInfos that are not the left and right camera of one rectified pair."""


def stereo_baseline_m(left_info: Any, right_info: Any) -> float:
    """The baseline (m) of a rectified stereo pair from its CameraInfos' projections: both P share one rectified
    camera and the right one's ``P[0, 3] = -f_x B`` (the left's is 0, or its own offset), as ROS's stereo
    calibration writes them. Raises :class:`NotAStereoPair` where the two P are not one rectified camera or the
    right camera is not to the right of the left."""
    p = [np.asarray(info_matrix(info, "p"), np.float64).reshape(-1) for info in (left_info, right_info)]
    if any(x.size != 12 or not np.isfinite(x).all() for x in p):
        raise NotAStereoPair("a stereo CameraInfo has no usable P (3x4)")
    left, right = (x.reshape(3, 4) for x in p)
    if not np.allclose(left[:, :3], right[:, :3], rtol=1e-3, atol=1e-3) or abs(left[1, 3] - right[1, 3]) > 1e-3 * left[1, 1]:
        raise NotAStereoPair("the left and right CameraInfo's P are not one rectified camera (their intrinsics or "
                             "row offsets differ): the pair is not rectified together")
    baseline = (left[0, 3] - right[0, 3]) / right[0, 0]
    if not baseline > 0:
        raise NotAStereoPair(f"the right CameraInfo's P[0, 3] gives a baseline of {baseline:.3f} m: it is not the right "
                             "camera of the pair (ROS: P[0, 3] = -f_x B for the right camera)")
    return float(baseline)


def camera_info_lens(msg: Any) -> Lens | None:
    """The lens of a CameraInfo, or None where its images are already pinhole (no distortion, R the identity).
    Raises :class:`UnsupportedLens` for a distortion this package cannot rectify."""
    def values(name):
        return info_matrix(msg, name)
    d = np.asarray(values("d") if values("d") is not None else (), np.float64).reshape(-1)
    try:
        lens = Lens.from_arrays(str(getattr(msg, "distortion_model", "") or ""), d, values("k"), values("r"),
                                values("p"), int(msg.width), int(msg.height))
    except LensError as err:
        raise InputError(f"CameraInfo: {err}") from err
    if not lens.distorted:
        return None
    try:
        lens.check()
    except LensError as err:
        raise UnsupportedLens(f"CameraInfo: {err}") from err
    return lens


@dataclass
class FrameInput:
    """One frame as the network sees it: the (rectified) image, its encoding, its pinhole camera with h and θ, and
    ``rotation`` (rectified <- raw optical frame: the CameraInfo's R; identity without a lens) for data in the raw
    camera's frame, such as a LiDAR scan through /tf. ``rectified``: the image was remapped (the CameraInfo had a
    lens)."""

    array: np.ndarray
    encoding: str
    camera: Camera
    rotation: np.ndarray
    rectified: bool = False

    def raw_to_camera(self, transform: np.ndarray) -> np.ndarray:
        """A 4x4 transform into the raw optical frame, continued into this frame's (rectified) camera frame."""
        if not self.rectified:
            return transform
        rotate = np.eye(4)
        rotate[:3, :3] = self.rotation
        return rotate @ transform


def frame_input(image: Any, info: Any, *, height_m: float, pitch_rad: float, use_projection: bool = False,
                rectifiers: RectifierCache | None = None, rectified: bool = False) -> FrameInput:
    """The one path from an Image or CompressedImage and its CameraInfo to the network's input, for replay and bag
    samples (the node decodes first, to tell a bad image from a bad CameraInfo, then takes :func:`rectified_input`).
    Raises :class:`InputError` (:class:`UndecodableImage`, :class:`UnsupportedLens`, :class:`CameraInfoMismatch`,
    ...) saying why the frame cannot be used."""
    return rectified_input(*message_to_array(image), info, height_m=height_m, pitch_rad=pitch_rad,
                           use_projection=use_projection, rectifiers=rectifiers, rectified=rectified)


def rectified_input(array: np.ndarray, encoding: str, info: Any, *, height_m: float, pitch_rad: float,
                    use_projection: bool = False, rectifiers: RectifierCache | None = None,
                    rectified: bool = False) -> FrameInput:
    """A decoded image and its CameraInfo -> :class:`FrameInput`: remapped to the pinhole camera of P where the
    CameraInfo has a lens (as image_proc's rectify does; maps from ``rectifiers``, built once per lens and size);
    else as it is, with K (or P with ``use_projection``) at the image's own size. ``rectified``: the images are
    already rectified (image_proc's ``image_rect``): P's camera, neither D nor R applied, as if R were the identity
    (KITTI converters keep ``R_rect_00`` in CameraInfo.r for images that are rectified already)."""
    if rectified:
        camera = frame_camera(info, array.shape[1], array.shape[0], height_m=height_m, pitch_rad=pitch_rad,
                              use_projection=True)
        return FrameInput(array, encoding, camera, np.eye(3))
    lens = camera_info_lens(info)
    if lens is None:
        camera = frame_camera(info, array.shape[1], array.shape[0], height_m=height_m, pitch_rad=pitch_rad,
                              use_projection=use_projection)
        return FrameInput(array, encoding, camera, np.eye(3))
    lens_camera = lens.rectified_camera()
    camera_for_image(lens_camera, array.shape[1], array.shape[0])  # the aspect check: CameraInfoMismatch
    try:
        rectifier = (rectifiers or RectifierCache(1)).get(lens, array.shape[1], array.shape[0])
        return FrameInput(rectifier.rectify(array), encoding, rectifier.camera(height_m, pitch_rad), rectifier.rotation,
                          rectified=True)
    except LensError as err:
        raise InputError(f"CameraInfo: {err}") from err


def camera_for_image(camera: Camera, width: int, height: int, tolerance: float = 0.01) -> Camera:
    """The camera rescaled to an image of another size, when only the resolution differs.

    A CameraInfo for 1242x375 applies to a 621x188 image (same aspect within ``tolerance``); other
    mismatches raise :class:`CameraInfoMismatch`.
    """
    if (camera.width, camera.height) == (width, height):
        return camera
    aspect_info, aspect_image = camera.width / camera.height, width / height
    if abs(aspect_info / aspect_image - 1.0) > tolerance:
        raise CameraInfoMismatch(f"CameraInfo is {camera.width}x{camera.height} but the image is {width}x{height}, "
                         "a different aspect ratio: cannot rescale K")
    return camera.resize(width, height)


def pitch_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Pitch (rotation about the body's y axis, REP-103 body frame: x forward, y left, z up) in radians.

    Positive body pitch is nose *down* in REP-103 (right-handed about +y = left). The camera's
    ``camera_pitch`` is negative when looking down, so callers use ``-pitch_from_quaternion(...)`` as the
    camera pitch change; see the node for where the sign is applied.
    """
    values = (x, y, z, w)
    if not all(math.isfinite(v) for v in values):
        raise InputError("orientation quaternion contains NaN or inf")
    norm = math.sqrt(sum(v * v for v in values))
    if norm < 1e-9:
        raise InputError("orientation quaternion has zero length")
    x, y, z, w = (v / norm for v in values)
    sin_pitch = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return math.asin(sin_pitch)


def pointcloud2_fields(points: np.ndarray, *, copy: bool = True) -> dict[str, Any]:
    """A numpy structured array of float32 (and uint32 ``rgb``) fields -> sensor_msgs/PointCloud2 fields.

    ``points`` is 1-D (unorganized, height 1) or 2-D (organized, H x W). Returns height, width, fields
    (as dicts of name/offset/datatype/count for the caller's PointField class), is_bigendian,
    point_step, row_step, data (:func:`message_bytes`, or a memoryview with ``copy=False``) and is_dense.
    """
    datatypes = {np.dtype(np.float32): 7, np.dtype(np.float64): 8, np.dtype(np.uint32): 6, np.dtype(np.uint8): 2}
    if points.dtype.names is None:
        raise ValueError("points must be a structured array with named fields (x, y, z, ...)")
    fields = []
    for name in points.dtype.names:
        dtype, offset = points.dtype.fields[name][:2]
        if dtype.newbyteorder("=") not in datatypes:
            raise ValueError(f"field {name} has unsupported dtype {dtype}")
        fields.append({"name": name, "offset": offset, "datatype": datatypes[dtype.newbyteorder("=")], "count": 1})
    organized = points.ndim == 2
    height, width = (points.shape if organized else (1, points.shape[0]))
    data = np.ascontiguousarray(points)
    has_nan = any(np.isnan(data[name]).any() for name in ("x", "y", "z") if name in data.dtype.names)
    return {"height": height, "width": width, "fields": fields, "is_bigendian": False,
            "point_step": points.dtype.itemsize, "row_step": points.dtype.itemsize * width,
            "data": _message_data(data, copy), "is_dense": not has_nan}


def pointcloud2_to_array(msg: Any) -> np.ndarray:
    """sensor_msgs/PointCloud2 -> structured array of its fields (any field layout, padding kept out)."""
    by_type = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for field in msg.fields:
        if int(field.datatype) not in by_type:
            raise InputError(f"PointCloud2 field {field.name} has unknown datatype {field.datatype}")
        names.append(field.name)
        formats.append(order + by_type[int(field.datatype)])
        offsets.append(int(field.offset))
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)})
    count = int(msg.width) * int(msg.height)
    data = msg.data if isinstance(msg.data, (bytes, bytearray, memoryview)) else np.asarray(msg.data, np.uint8)
    buffer = np.frombuffer(data, dtype=np.uint8)
    if int(msg.row_step) * int(msg.height) != buffer.size or int(msg.point_step) * int(msg.width) > int(msg.row_step):
        raise InputError(f"PointCloud2 data has {buffer.size} bytes, expected row_step x height = "
                         f"{int(msg.row_step) * int(msg.height)}")
    rows = buffer.reshape(int(msg.height), int(msg.row_step))[:, : int(msg.point_step) * int(msg.width)]
    return np.ascontiguousarray(rows).view(dtype).reshape(count)


#: The node's outputs besides the preview, each topic (in the node's namespace) with the Prediction map it carries
#: (32FC1: metres, Σ in metres; NaN where invalid); ``depth`` is gated by depth_max_relative_uncertainty. The node
#: publishes them, and replay writes the same under /gvdepth/.
DEPTH_TOPICS = {"depth": "depth", "depth_focal": "depth_focal", "depth_vertical": "depth_vertical",
                "uncertainty_focal": "sigma_focal", "uncertainty_vertical": "sigma_vertical"}
POINTS_TOPIC = "points"
#: the pinhole camera of ``depth`` (rectified where the input had a lens; zero distortion), stamped as the depth
DEPTH_CAMERA_INFO_TOPIC = "depth/camera_info"


def depth_topic_map(pred: Any, topic: str, max_relative_uncertainty: float = 0.0) -> np.ndarray:
    """The map a :data:`DEPTH_TOPICS` topic carries, ``depth`` gated by σ/D (0: ungated)."""
    if topic == "depth":
        return pred.gated_depth(max_relative_uncertainty)
    return getattr(pred, DEPTH_TOPICS[topic])


def prediction_points(pred: Any, array: np.ndarray, encoding: str, *, stride: int = 2, max_range: float = 80.0,
                      max_relative_uncertainty: float = 0.0, rgb: bool = False, organized: bool = False) -> np.ndarray:
    """What the node publishes on ``points``, as a structured array (x, y, z float32 in the optical frame, and
    ``rgb`` packed float32 with ``rgb``): every ``stride``-th pixel of the fused depth, up to ``max_range`` and,
    with ``max_relative_uncertainty`` > 0, at most that σ/D. ``organized`` keeps the strided grid (invalid points
    NaN); else only the valid points, in row order. The node and replay's output bags share it."""
    from gvdepth_core.inference.predictor import image_to_rgb8

    depth = pred.depth[::stride, ::stride]
    xyz = pred.camera.subsample(stride).backproject(depth)
    valid = np.isfinite(depth) & (depth <= max_range)
    if max_relative_uncertainty > 0:
        with np.errstate(invalid="ignore"):
            valid &= pred.relative_uncertainty[::stride, ::stride] <= max_relative_uncertainty
    names = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("rgb", "<f4")] if rgb else [])
    points = np.zeros(depth.shape, dtype=names)
    for i, axis in enumerate("xyz"):
        points[axis] = np.where(valid, xyz[i], np.nan)
    if rgb:
        colour = image_to_rgb8(array[::stride, ::stride], encoding).astype(np.uint32)
        points["rgb"] = ((colour[..., 0] << 16) | (colour[..., 1] << 8) | colour[..., 2]).view(np.float32)
    return points if organized else points[valid]


#: the obstacle scan's topic
SCAN_TOPIC = "obstacle_scan"
#: the scan frame's name when ``scan_frame_id`` is empty: the image's optical frame with this suffix
SCAN_FRAME_SUFFIX = "_ground"


def scan_frame_name(optical_frame: str, scan_frame_id: str = "") -> str:
    """The ground-aligned frame the scan is published in (:func:`gvdepth_core.inference.scan.ground_from_optical`)."""
    return scan_frame_id or f"{optical_frame or 'camera'}{SCAN_FRAME_SUFFIX}"


def laser_scan_fields(scan: Any, scan_time_s: float = 0.0) -> dict[str, Any]:
    """sensor_msgs/LaserScan fields (all but the header) of a :class:`gvdepth_core.inference.scan.Scan`, for rclpy and
    rosbags messages alike. A camera sees every bearing at once: time_increment is 0."""
    return {"angle_min": float(scan.angle_min), "angle_max": float(scan.angle_max),
            "angle_increment": float(scan.angle_increment), "time_increment": 0.0, "scan_time": float(scan_time_s),
            "range_min": float(scan.range_min), "range_max": float(scan.range_max),
            "ranges": np.asarray(scan.ranges, np.float32), "intensities": np.zeros(0, np.float32)}


def static_transform_message(header: Any, child: str, transform: np.ndarray):
    """A tf2_msgs/TFMessage (rclpy) with one transform: ``child``'s pose in ``header.frame_id`` (4x4 maps child points
    into the parent). Only where tf2_msgs is installed (a ROS install; not rclpy's PyPI wheels)."""
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    from gvdepth_core.geometry.transforms import quaternion_from_matrix

    stamped = TransformStamped()
    stamped.header.stamp, stamped.header.frame_id, stamped.child_frame_id = header.stamp, header.frame_id, child
    t = stamped.transform
    t.translation.x, t.translation.y, t.translation.z = (float(v) for v in transform[:3, 3])
    t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w = quaternion_from_matrix(transform[:3, :3])
    return TFMessage(transforms=[stamped])

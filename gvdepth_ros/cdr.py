"""sensor_msgs/Image and PointCloud2 serialized to CDR bytes, for ``Publisher.publish(bytes)``.

rclpy publishes a message object by converting it to a C struct (one copy of the pixels) and serializing
that (a second copy). Bytes built here take one copy of the pixels, and rclpy passes them on without
converting or serializing them again: 1.2 ms instead of 1.8 ms per publish of a 375 x 1242 32FC1 image
(measured with a subscriber in another process), on the critical path of every depth frame and five times
more per frame for the other outputs.

The format is what ROS 2's DDS middlewares put on the wire: a 4-byte encapsulation header (CDR, little
endian), then the fields in order, each primitive aligned to its size counted from after that header.
No rclpy import: headers are read by attribute, as in :mod:`gvdepth_ros.conversions`.
"""
from __future__ import annotations

import struct
from typing import Any

import numpy as np

from .conversions import array_to_image_fields

#: Encapsulation header: plain CDR, little endian (the second byte), no options.
CDR_LE = b"\x00\x01\x00\x00"


class CdrWriter:
    """Appends little-endian CDR fields; large buffers are kept by reference until :meth:`tobytes`."""

    def __init__(self) -> None:
        self._parts: list[Any] = [CDR_LE]
        self._size = 0  # bytes after the encapsulation header: what alignment counts from

    def _put(self, data: Any, size: int) -> None:
        self._parts.append(data)
        self._size += size

    def _align(self, size: int) -> None:
        if pad := -self._size % size:
            self._put(bytes(pad), pad)

    def uint8(self, value: int) -> None:
        self._put(struct.pack("<B", int(value)), 1)

    def uint32(self, value: int) -> None:
        self._align(4)
        self._put(struct.pack("<I", int(value)), 4)

    def int32(self, value: int) -> None:
        self._align(4)
        self._put(struct.pack("<i", int(value)), 4)

    def string(self, value: str) -> None:
        encoded = value.encode() + b"\x00"  # the length counts the terminating NUL
        self.uint32(len(encoded))
        self._put(encoded, len(encoded))

    def octets(self, data: Any) -> None:
        """A sequence<uint8> from any buffer (bytes, array.array, a numpy array's memoryview)."""
        view = memoryview(data).cast("B")
        self.uint32(view.nbytes)
        self._put(view, view.nbytes)

    def header(self, header: Any) -> None:
        """std_msgs/Header: stamp (int32 sec, uint32 nanosec), then frame_id."""
        self.int32(header.stamp.sec)
        self.uint32(header.stamp.nanosec)
        self.string(str(header.frame_id))

    def tobytes(self) -> bytes:
        return b"".join(self._parts)


#: Message layouts after the header, as (kind, field) in wire order; a sequence of structs names its layout.
IMAGE = (("uint32", "height"), ("uint32", "width"), ("string", "encoding"), ("uint8", "is_bigendian"),
         ("uint32", "step"), ("octets", "data"))
POINT_FIELD = (("string", "name"), ("uint32", "offset"), ("uint8", "datatype"), ("uint32", "count"))
POINT_CLOUD2 = (("uint32", "height"), ("uint32", "width"), ("sequence", "fields", POINT_FIELD),
                ("uint8", "is_bigendian"), ("uint32", "point_step"), ("uint32", "row_step"), ("octets", "data"),
                ("uint8", "is_dense"))


def serialize(header: Any, fields: dict[str, Any], layout: tuple) -> bytes:
    """A message whose first field is a std_msgs/Header, then ``fields`` as ``layout`` orders them."""
    out = CdrWriter()
    out.header(header)
    _write(out, fields, layout)
    return out.tobytes()


def _write(out: CdrWriter, values: dict[str, Any], layout: tuple) -> None:
    for kind, name, *inner in layout:
        if kind == "sequence":
            out.uint32(len(values[name]))
            for item in values[name]:
                _write(out, item, inner[0])
        else:
            getattr(out, kind)(values[name])


def serialize_image(header: Any, fields: dict[str, Any]) -> bytes:
    """sensor_msgs/Image bytes from a header and :func:`~gvdepth_ros.conversions.array_to_image_fields`."""
    return serialize(header, fields, IMAGE)


def image_bytes(header: Any, array: np.ndarray, encoding: str) -> bytes:
    """sensor_msgs/Image bytes of an H x W [x C] array, its pixels copied once: how the node publishes images."""
    return serialize_image(header, array_to_image_fields(array, encoding, copy=False))


def serialize_pointcloud2(header: Any, fields: dict[str, Any]) -> bytes:
    """sensor_msgs/PointCloud2 bytes from a header and :func:`~gvdepth_ros.conversions.pointcloud2_fields`
    (its PointFields as dicts)."""
    return serialize(header, fields, POINT_CLOUD2)

"""Reading and writing bags without ROS: rosbags for rosbag1 / rosbag2 (sqlite3, MCAP), mcap for bare .mcap files.

Readers yield :class:`BagMessage` with the decoded message, whose attributes match rclpy's (``msg.header.stamp``,
``msg.data``...), so the conversions in :mod:`gvdepth_ros.conversions` work on them unchanged. A read error
part-way (a truncated or corrupt file) ends the iteration and is kept in ``BagReader.error``: everything read
before it is still used.
"""
from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gvdepth_core.geometry import Camera, quaternion_from_matrix

from ..conversions import array_to_image_fields, camera_info_fields, pointcloud2_fields

#: rosbag2 storage formats `convert` and `--write-bag` can write, and rosbag1
FORMATS = ("mcap", "sqlite3", "rosbag1")


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    timestamp_ns: int  # the bag's receive time
    message: Any | None  # None when decoding failed (see ``error``)
    error: str = ""


def _is_bare_mcap(path: Path) -> bool:
    return path.is_file() and path.suffix == ".mcap" and not (path.parent / "metadata.yaml").is_file()


class BagReader:
    """All messages of one or more bags in time order (rosbag1, rosbag2 folders or files, bare MCAP)."""

    def __init__(self, paths: Sequence[str | Path]):
        self.paths = [Path(p) for p in paths]
        missing = [str(p) for p in self.paths if not p.exists()]
        if missing:
            raise FileNotFoundError(f"bag not found: {', '.join(missing)}")
        self.error = ""
        self.topics: dict[str, str] = {}
        self._bare = [p for p in self.paths if _is_bare_mcap(p)]
        self._rosbags = [p.parent if p.is_file() and p.suffix in (".mcap", ".db3") else p
                         for p in self.paths if p not in self._bare]
        if self._bare and self._rosbags:
            raise ValueError("mix bare .mcap files and rosbag folders in separate runs")
        if self._rosbags:
            from rosbags.highlevel import AnyReader

            try:
                self._reader = AnyReader(self._rosbags)
                self._reader.open()
                self.topics = {c.topic: c.msgtype for c in self._reader.connections}
            except Exception as err:
                # A rosbag2 MCAP cut short has no summary and rosbags cannot open it: stream its .mcap files.
                streamable = [f for p in self._rosbags for f in ([p] if p.is_file() else sorted(p.glob("*.mcap")))]
                if not streamable:
                    raise
                self.error = f"{type(err).__name__}: {err}; read as a stream instead"
                self._bare, self._rosbags = streamable, []
        if self._bare:
            for path in self._bare:
                for kind, record in _stream_mcap(path, decode=False):
                    if kind == "channel":
                        self.topics[record[0]] = record[1]

    def close(self) -> None:
        if self._rosbags:
            self._reader.close()

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def messages(self, topics: Sequence[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Decoded messages of ``topics`` (all when None) whose receive time is in [start_ns, stop_ns)."""
        wanted = set(topics) if topics else None
        try:
            if self._bare:
                yield from self._bare_messages(wanted, start_ns, stop_ns)
            else:
                connections = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
                for connection, timestamp, raw in self._reader.messages(connections=connections, start=start_ns,
                                                                        stop=stop_ns):
                    try:
                        message = self._reader.deserialize(raw, connection.msgtype)
                        yield BagMessage(connection.topic, connection.msgtype, timestamp, message)
                    except Exception as err:  # one bad message costs that message only
                        yield BagMessage(connection.topic, connection.msgtype, timestamp, None,
                                         f"cannot decode: {type(err).__name__}: {err}")
        except Exception as err:  # truncated or corrupt: keep what was read
            self.error = f"bag read stopped: {type(err).__name__}: {err}"

    def receive_stamps(self, topic: str) -> list[int]:
        """Receive times (ns) of ``topic``'s messages, without decoding them: what a fleet plans shards by."""
        try:
            if self._bare:
                return [t for path in self._bare for kind, t in _stream_mcap(path, decode=False, topics={topic},
                                                                               stamps=True) if kind == "stamp"]
            connections = [c for c in self._reader.connections if c.topic == topic]
            return [timestamp for _, timestamp, _ in self._reader.messages(connections=connections)]
        except Exception as err:  # truncated: the stamps before the cut (the frames replay can read)
            self.error = f"bag read stopped: {type(err).__name__}: {err}"
            return []

    def _bare_messages(self, wanted: set[str] | None, start_ns: int | None = None,
                       stop_ns: int | None = None) -> Iterator[BagMessage]:
        for path in self._bare:
            for kind, record in _stream_mcap(path, decode=True, topics=wanted, start_ns=start_ns, stop_ns=stop_ns):
                if kind == "message":
                    yield record
                elif kind == "error":
                    self.error = f"{path.name}: {record}"


def _stream_mcap(path: Path, decode: bool, topics: set[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None, stamps: bool = False) -> Iterator[tuple[str, Any]]:
    """Records of an MCAP file read front to back, so that a file cut short still gives what precedes the cut.

    Yields ("channel", (topic, schema name)), ("message", BagMessage) for messages with a log time in
    [start_ns, stop_ns) (``stamps``: ("stamp", log time) instead, undecoded) and finally ("error", text) if
    the file ends early or is corrupt.
    """
    lo, hi = start_ns if start_ns is not None else -1, stop_ns if stop_ns is not None else 2 ** 64
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Any] = {}
    with path.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    schema = schemas.get(record.schema_id)
                    yield "channel", (record.topic, schema.name if schema else "")
                elif isinstance(record, Message) and (decode or stamps):
                    channel = channels.get(record.channel_id)
                    if channel is None or (topics and channel.topic not in topics) or not lo <= record.log_time < hi:
                        continue
                    if stamps:
                        yield "stamp", record.log_time
                        continue
                    schema = schemas.get(channel.schema_id)
                    try:
                        if record.channel_id not in decoders:
                            decoders[record.channel_id] = factory.decoder_for(channel.message_encoding, schema)
                        message = decoders[record.channel_id](record.data)
                        yield "message", BagMessage(channel.topic, schema.name if schema else "", record.log_time, message)
                    except Exception as err:
                        yield "message", BagMessage(channel.topic, schema.name if schema else "", record.log_time, None,
                                                    f"cannot decode: {type(err).__name__}: {err}")
        except Exception as err:  # the end of a truncated file, or a corrupt record
            yield "error", f"stopped reading: {type(err).__name__}: {err}"


# ---- writing -------------------------------------------------------------------------------------------
class BagWriter:
    """Writes rclpy-shaped field dicts as messages to rosbag2 (MCAP or sqlite3) or rosbag1 through rosbags."""

    def __init__(self, path: str | Path, storage: str = "mcap"):
        from rosbags.typesys import Stores, get_typestore

        if storage not in FORMATS:
            raise ValueError(f"storage must be one of {FORMATS}, got {storage!r}")
        self.path, self.storage = Path(path), storage
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; remove it or choose another output")
        if storage == "rosbag1":
            from rosbags.rosbag1 import Writer

            from rosbags.typesys import get_types_from_msg

            self.store = get_typestore(Stores.ROS1_NOETIC)
            if "tf2_msgs/msg/TFMessage" not in self.store.types:  # not in rosbags' noetic store
                self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                       "tf2_msgs/msg/TFMessage"))
            self._writer = Writer(self.path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            self.store = get_typestore(Stores.ROS2_JAZZY)
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._writer.open()
        self._connections: dict[str, Any] = {}

    def _type(self, name: str):
        return self.store.types[name]

    def header(self, stamp_ns: int, frame_id: str):
        Time = self._type("builtin_interfaces/msg/Time")
        stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        if self.storage == "rosbag1":
            return self._type("std_msgs/msg/Header")(seq=0, stamp=stamp, frame_id=frame_id)
        return self._type("std_msgs/msg/Header")(stamp=stamp, frame_id=frame_id)

    def write(self, topic: str, msgtype: str, message: Any, timestamp_ns: int) -> None:
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.store)
        if self.storage == "rosbag1":
            data = self.store.serialize_ros1(message, msgtype)
        else:
            data = self.store.serialize_cdr(message, msgtype)
        self._writer.write(self._connections[topic], timestamp_ns, data)

    def write_raw(self, topic: str, msgtype: str, data: bytes, timestamp_ns: int) -> None:
        """A message already serialized for this writer's format (copied from another bag)."""
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.store)
        self._writer.write(self._connections[topic], timestamp_ns, data)

    # typed helpers
    def image(self, topic: str, array: np.ndarray, encoding: str, stamp_ns: int, frame_id: str) -> None:
        fields = array_to_image_fields(array, encoding)
        fields["data"] = np.frombuffer(fields["data"], np.uint8)
        self.write(topic, "sensor_msgs/msg/Image",
                   self._type("sensor_msgs/msg/Image")(header=self.header(stamp_ns, frame_id), **fields), stamp_ns)

    def camera_info(self, topic: str, camera: Camera, stamp_ns: int, frame_id: str) -> None:
        RoI = self._type("sensor_msgs/msg/RegionOfInterest")
        names = {"k": "K", "r": "R", "p": "P", "d": "D"} if self.storage == "rosbag1" else {}
        msg = self._type("sensor_msgs/msg/CameraInfo")(
            header=self.header(stamp_ns, frame_id), binning_x=0, binning_y=0,
            roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            **{names.get(key, key): value for key, value in camera_info_fields(camera).items()})
        self.write(topic, "sensor_msgs/msg/CameraInfo", msg, stamp_ns)

    def point_cloud(self, topic: str, points: np.ndarray, stamp_ns: int, frame_id: str) -> None:
        fields = pointcloud2_fields(points)
        PointField = self._type("sensor_msgs/msg/PointField")
        fields["fields"] = [PointField(**f) for f in fields["fields"]]
        fields["data"] = np.frombuffer(fields["data"], np.uint8)
        self.write(topic, "sensor_msgs/msg/PointCloud2",
                   self._type("sensor_msgs/msg/PointCloud2")(header=self.header(stamp_ns, frame_id), **fields), stamp_ns)

    def static_transform(self, topic: str, parent: str, child: str, transform: np.ndarray, stamp_ns: int) -> None:
        """A tf2_msgs/TFMessage with one transform that maps ``child`` points into ``parent``."""
        T = self._type
        x, y, z, w = quaternion_from_matrix(transform[:3, :3])
        t = transform[:3, 3]
        stamped = T("geometry_msgs/msg/TransformStamped")(
            header=self.header(stamp_ns, parent), child_frame_id=child,
            transform=T("geometry_msgs/msg/Transform")(
                translation=T("geometry_msgs/msg/Vector3")(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                rotation=T("geometry_msgs/msg/Quaternion")(x=x, y=y, z=z, w=w)))
        self.write(topic, "tf2_msgs/msg/TFMessage", T("tf2_msgs/msg/TFMessage")(transforms=[stamped]), stamp_ns)

    def odometry(self, topic: str, pitch_nose_up_rad: float, stamp_ns: int, frame_id: str = "odom",
                 child_frame_id: str = "base_link") -> None:
        """nav_msgs/Odometry with a pure-pitch orientation (REP-103: rotation about +y is nose down)."""
        T = self._type
        half = -pitch_nose_up_rad / 2.0
        pose = T("geometry_msgs/msg/Pose")(position=T("geometry_msgs/msg/Point")(x=0.0, y=0.0, z=0.0),
                                           orientation=T("geometry_msgs/msg/Quaternion")(x=0.0, y=math.sin(half), z=0.0,
                                                                                         w=math.cos(half)))
        zero = T("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0)
        msg = T("nav_msgs/msg/Odometry")(
            header=self.header(stamp_ns, frame_id), child_frame_id=child_frame_id,
            pose=T("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=np.zeros(36)),
            twist=T("geometry_msgs/msg/TwistWithCovariance")(twist=T("geometry_msgs/msg/Twist")(linear=zero, angular=zero),
                                                             covariance=np.zeros(36)))
        self.write(topic, "nav_msgs/msg/Odometry", msg, stamp_ns)

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def concatenate_bags(parts: Sequence[str | Path], output: str | Path) -> int:
    """The messages of rosbag2 MCAP bags (as :class:`BagWriter` writes them: a fleet's parts of one output bag),
    copied undecoded, in the order given, into one rosbag2 MCAP bag; /tf_static only from the first part that has
    it (every shard of a replay writes the bag's static transforms). Returns the message count."""
    from rosbags.highlevel import AnyReader

    count, static_written = 0, False
    with BagWriter(output, "mcap") as writer:
        for part in parts:
            with AnyReader([Path(part)]) as reader:
                has_static = any(c.topic == "/tf_static" for c in reader.connections)
                for connection, timestamp, raw in reader.messages():
                    if connection.topic == "/tf_static" and static_written:
                        continue
                    writer.write_raw(connection.topic, connection.msgtype, raw, timestamp)
                    count += 1
            static_written |= has_static
    return count

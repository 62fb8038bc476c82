"""Reading and writing bags without ROS: rosbags for rosbag1 / rosbag2 (sqlite3, MCAP), mcap for bare .mcap files.

Readers yield :class:`BagMessage` with the decoded message, whose attributes match rclpy's (``msg.header.stamp``,
``msg.data``...), so the conversions in :mod:`gvdepth_ros.conversions` work on them unchanged. Read errors (a
truncated or corrupt file, a damaged summary or chunk) are kept in ``BagReader.errors``: everything readable is
still used.
"""
from __future__ import annotations

import heapq
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gvdepth_core.geometry.formulas import Camera, quaternion_from_matrix

from ..conversions import array_to_image_fields, camera_info_fields, pointcloud2_fields
from . import mcap_file
from .mcap_file import BagMessage

#: rosbag2 storage formats `convert` and `--write-bag` can write, and rosbag1
FORMATS = ("mcap", "sqlite3", "rosbag1")


def mcap_files(path: Path) -> list[Path] | None:
    """The MCAP files of a bag, in recording order (a rosbag2 folder's by its metadata.yaml), or None for a bag
    rosbags reads (rosbag1, sqlite3)."""
    if path.is_file():
        if path.suffix != ".mcap":
            return None
        folder = path.parent
        return mcap_files(folder) if (folder / "metadata.yaml").is_file() else [path]  # a file of a rosbag2 bag: all of it
    found = sorted(path.glob("*.mcap"))
    if not found:
        return None
    try:
        import yaml

        info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        listed = [path / name for name in info.get("relative_file_paths", [])]
        if listed and all(p.is_file() for p in listed):
            return listed
    except (OSError, KeyError, TypeError, ValueError):
        pass  # no or a damaged metadata.yaml: the folder's files in name order
    return sorted(found, key=lambda p: (len(p.stem), p.stem))  # drive_2 before drive_10


class BagReader:
    """All messages of one or more bags in time order (rosbag1, rosbag2 folders or files, bare MCAP).

    MCAP files are read front to back (:mod:`.mcap_file`): a damaged summary or chunk is named in ``errors`` and
    costs only what it holds. rosbag1 and sqlite3 bags are read with rosbags.
    """

    def __init__(self, paths: Sequence[str | Path]):
        self.paths = [Path(p) for p in paths]
        missing = [str(p) for p in self.paths if not p.exists()]
        if missing:
            raise FileNotFoundError(f"bag not found: {', '.join(missing)}")
        self.errors: list[str] = []
        self.topics: dict[str, str] = {}
        self._mcap: list[Path] = []
        others = []
        for path in self.paths:
            files = mcap_files(path)
            if files is None:
                others.append(path.parent if path.is_file() and path.suffix == ".db3" else path)
            else:
                self._mcap += [f for f in files if f not in self._mcap]
        if self._mcap and others:
            raise ValueError("mix MCAP bags and rosbag1 / sqlite3 bags in separate runs")
        self._rosbags = others
        if self._rosbags:
            from rosbags.highlevel import AnyReader

            self._reader = AnyReader(self._rosbags)
            self._reader.open()
            self.topics = {c.topic: c.msgtype for c in self._reader.connections}
        for path in self._mcap:
            channels, damage = mcap_file.channels(path)
            if damage:
                self.errors.append(f"{path.name}: {damage}; read from the data section in order")
            for channel in channels.values():
                self.topics.setdefault(channel.topic, channel.schema_name)

    @property
    def error(self) -> str:
        """Every read problem so far, in one line ("" when none)."""
        return "; ".join(dict.fromkeys(self.errors))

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
        if self._mcap:
            yield from heapq.merge(*(self._mcap_messages(path, wanted, start_ns, stop_ns, decode=True)
                                     for path in self._mcap), key=lambda m: m.timestamp_ns)
            return
        try:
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
            self.errors.append(f"bag read stopped: {type(err).__name__}: {err}")

    def receive_stamps(self, topic: str) -> list[int]:
        """Receive times (ns) of ``topic``'s messages, without decoding them: what a fleet plans shards by."""
        if self._mcap:
            return [m.timestamp_ns for m in heapq.merge(*(self._mcap_messages(p, {topic}, None, None, decode=False)
                                                         for p in self._mcap), key=lambda m: m.timestamp_ns)]
        try:
            connections = [c for c in self._reader.connections if c.topic == topic]
            return [timestamp for _, timestamp, _ in self._reader.messages(connections=connections)]
        except Exception as err:  # truncated: the stamps before the cut (the frames replay can read)
            self.errors.append(f"bag read stopped: {type(err).__name__}: {err}")
            return []

    def _mcap_messages(self, path: Path, wanted: set[str] | None, start_ns: int | None, stop_ns: int | None,
                       decode: bool) -> Iterator[BagMessage]:
        for kind, item in mcap_file.stream(path, wanted, start_ns, stop_ns, decode=decode):
            if kind == "error":
                self.errors.append(f"{path.name}: {item}")
            else:
                yield item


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

    def compressed_image(self, topic: str, array: np.ndarray, encoding: str, stamp_ns: int, frame_id: str,
                         codec: str = "jpeg", quality: int = 95) -> None:
        """A sensor_msgs/CompressedImage as image_transport's compressed plugin writes it (colour as bgr8)."""
        import cv2

        if encoding not in ("rgb8", "bgr8", "mono8"):
            raise ValueError(f"cannot compress encoding {encoding!r}")
        pixels = cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if encoding == "rgb8" else array
        stored = "mono8" if encoding == "mono8" else "bgr8"
        ok, data = cv2.imencode(".jpg" if codec == "jpeg" else ".png", np.ascontiguousarray(pixels),
                                [cv2.IMWRITE_JPEG_QUALITY, quality] if codec == "jpeg" else [])
        if not ok or codec not in ("jpeg", "png"):
            raise ValueError(f"cannot write a {codec} CompressedImage")
        self.write(topic, "sensor_msgs/msg/CompressedImage", self._type("sensor_msgs/msg/CompressedImage")(
            header=self.header(stamp_ns, frame_id), format=f"{encoding}; {codec} compressed {stored}",
            data=data.ravel()), stamp_ns)

    def camera_info(self, topic: str, camera: Camera, stamp_ns: int, frame_id: str, lens=None,
                    baseline_m: float = 0.0) -> None:
        """CameraInfo of a pinhole camera, or with ``lens`` (a :class:`~gvdepth_core.inference.rectify.Lens`) that of a raw
        camera with a real lens whose rectified camera (P) is ``camera``; ``baseline_m``: the right camera of a
        rectified stereo pair."""
        RoI = self._type("sensor_msgs/msg/RegionOfInterest")
        names = {"k": "K", "r": "R", "p": "P", "d": "D"} if self.storage == "rosbag1" else {}
        fields = camera_info_fields(camera, baseline_m)
        if lens is not None:
            fields.update(distortion_model=lens.model, d=np.asarray(lens.d, np.float64),
                          k=np.asarray(lens.K, np.float64), r=np.asarray(lens.R, np.float64))
        msg = self._type("sensor_msgs/msg/CameraInfo")(
            header=self.header(stamp_ns, frame_id), binning_x=0, binning_y=0,
            roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            **{names.get(key, key): value for key, value in fields.items()})
        self.write(topic, "sensor_msgs/msg/CameraInfo", msg, stamp_ns)

    def point_cloud(self, topic: str, points: np.ndarray, stamp_ns: int, frame_id: str) -> None:
        fields = pointcloud2_fields(points)
        PointField = self._type("sensor_msgs/msg/PointField")
        fields["fields"] = [PointField(**f) for f in fields["fields"]]
        fields["data"] = np.frombuffer(fields["data"], np.uint8)
        self.write(topic, "sensor_msgs/msg/PointCloud2",
                   self._type("sensor_msgs/msg/PointCloud2")(header=self.header(stamp_ns, frame_id), **fields), stamp_ns)

    def laser_scan(self, topic: str, scan, stamp_ns: int, frame_id: str) -> None:
        """A sensor_msgs/LaserScan of a :class:`gvdepth_core.inference.scan.Scan`."""
        from ..conversions import laser_scan_fields

        self.write(topic, "sensor_msgs/msg/LaserScan",
                   self._type("sensor_msgs/msg/LaserScan")(header=self.header(stamp_ns, frame_id), **laser_scan_fields(scan)),
                   stamp_ns)

    def static_transform(self, topic: str, parent: str, child: str, transform: np.ndarray, stamp_ns: int) -> None:
        """A tf2_msgs/TFMessage with one transform that maps ``child`` points into ``parent`` (on /tf_static, or on
        /tf for a moving frame, one message per stamp)."""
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
                 child_frame_id: str = "base_link", pose: np.ndarray | None = None) -> None:
        """nav_msgs/Odometry with a pure-pitch orientation (REP-103: rotation about +y is nose down), or with the
        full 4x4 ``pose`` of ``child_frame_id`` in ``frame_id`` where given."""
        T = self._type
        if pose is None:
            half = -pitch_nose_up_rad / 2.0
            position, (qx, qy, qz, qw) = (0.0, 0.0, 0.0), (0.0, math.sin(half), 0.0, math.cos(half))
        else:
            position, (qx, qy, qz, qw) = tuple(float(v) for v in pose[:3, 3]), quaternion_from_matrix(pose[:3, :3])
        pose = T("geometry_msgs/msg/Pose")(position=T("geometry_msgs/msg/Point")(x=position[0], y=position[1], z=position[2]),
                                           orientation=T("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw))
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

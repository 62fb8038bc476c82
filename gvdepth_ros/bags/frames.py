"""What a bag frame is scored or calibrated against, shared by replay and the bag dataset.

:class:`BagContext` holds a bag's LiDAR scans, static TF and odometry (read in one pass); :class:`BagSamples`
turns a bag's Image/CameraInfo pairs and the scan nearest in time into dataset samples, so that
``gvdepth calibrate``, ``evaluate``, ``convert`` and training read bags like any other dataset.
"""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gvdepth_core.data.base import DepthDataset, Sample, lidar_sample
from gvdepth_core.inference.predictor import InputError, image_to_rgb8

from gvdepth_core.inference.rectify import RectifierCache

from ..conversions import frame_input, pointcloud2_to_array, stereo_baseline_m
from ..odometry import PitchHistory, odometry_pitch
from gvdepth_core import DEFAULT_CAMERA_HEIGHT_M
from ..sync import StampSync, StereoMatch, stamp_to_ns
from .io import BagReader
from ..tf import StaticTfTree, TfError

#: a shard of a bag reads CameraInfo this far around its images, LiDAR and odometry this far beyond the
#: offsets it accepts (receive time and header stamp differ by transport delays)
SHARD_MARGIN_NS = 1_000_000_000

TYPES = {"image": "sensor_msgs/msg/Image", "compressed_image": "sensor_msgs/msg/CompressedImage",
         "camera_info": "sensor_msgs/msg/CameraInfo",
         "lidar": "sensor_msgs/msg/PointCloud2", "tf_static": "tf2_msgs/msg/TFMessage"}


def widen(span: tuple[int, int], margin_ns: int) -> tuple[int, int]:
    """A receive-time span [start, stop) widened by ``margin_ns`` each side, within int64 (sqlite's limit)."""
    return max(0, span[0] - margin_ns), min(2 ** 63 - 1, span[1] + margin_ns)


class BagError(RuntimeError):
    """A bag cannot be used (topics not found, unreadable); the message says why."""


def _of_type(topics: dict[str, str], kind: str) -> list[str]:
    return sorted(t for t, typ in topics.items() if typ.replace("/msg/", "/") == TYPES[kind].replace("/msg/", "/"))


def pick_topic(topics: dict[str, str], kind: str, given: str | None, required: bool = True) -> str | None:
    """The topic named ``given``, or the only one of the ``kind``'s type; a clear error otherwise. Images (``kind``
    "image"): a sensor_msgs/Image topic, else, where the bag has none, a sensor_msgs/CompressedImage one (what
    robots record: image_transport's ``.../compressed``)."""
    flag = f"--{kind.replace('_', '-')}-topic"
    if given:
        if given not in topics:
            raise BagError(f"{flag} {given} is not in the bag; topics: {', '.join(sorted(topics))}")
        if kind == "image" and given not in _of_type(topics, "image") + _of_type(topics, "compressed_image"):
            raise BagError(f"{flag} {given} is a {topics[given]}, not a {TYPES['image']} or {TYPES['compressed_image']}")
        return given
    matches = _of_type(topics, kind)
    if kind == "image" and not matches:
        compressed = _of_type(topics, "compressed_image")
        if len(compressed) == 1:
            return compressed[0]
        if compressed:
            raise BagError(f"several {TYPES['compressed_image']} topics ({', '.join(compressed)}): name one with {flag}")
        raise BagError(f"no {TYPES['image']} or {TYPES['compressed_image']} topic in the bag (topics: "
                       f"{', '.join(f'{t} ({typ})' for t, typ in sorted(topics.items())) or 'none'})")
    if len(matches) == 1:
        return matches[0]
    if not matches and not required:
        return None
    raise BagError(f"{'no' if not matches else 'several'} {TYPES[kind]} topics ({', '.join(matches) or 'none'}): "
                   f"name one with {flag}")


def camera_info_topic_of(topics: dict[str, str], image_topic: str, given: str | None = None) -> str:
    """The CameraInfo topic of an image topic: the one named (``--camera-info-topic``), else the one beside it, else
    the bag's only one (a clear error where there are several and none beside it)."""
    if given:
        return pick_topic(topics, "camera_info", given)
    return sibling_camera_info(image_topic, topics) or pick_topic(topics, "camera_info", None)


def sibling_camera_info(image_topic: str, topics: dict[str, str]) -> str | None:
    """The CameraInfo topic beside an image topic, as image_transport names it (``/cam/image_raw`` and
    ``/cam/image_raw/compressed``: ``/cam/camera_info``), where the bag has it."""
    candidate = _uncompressed(image_topic).rsplit("/", 1)[0] + "/camera_info"
    return candidate if topics.get(candidate) == TYPES["camera_info"] else None


def stereo_partner(paths, topics: dict[str, str], image_topic: str, info_topic: str) -> str | None:
    """The bag's image topic that is the right camera of ``image_topic``'s rectified stereo pair: another image topic
    whose CameraInfo (beside it) makes a pair with ``info_topic``'s (:func:`~gvdepth_ros.conversions.stereo_baseline_m`,
    on their first messages); None where there is none."""
    candidates = {t: sibling_camera_info(t, topics) for t in _of_type(topics, "image") + _of_type(topics, "compressed_image")
                  if t != image_topic and not _same_camera(t, image_topic)}
    candidates = {t: info for t, info in candidates.items() if info and info != info_topic}
    if not candidates:
        return None
    first: dict[str, object] = {}
    with BagReader(paths) as reader:
        for item in reader.messages([info_topic, *candidates.values()]):
            if item.message is not None and item.topic not in first:
                first[item.topic] = item.message
            if len(first) == len(candidates) + 1:
                break
    if info_topic not in first:
        return None
    for topic, info in candidates.items():
        try:
            if info in first:
                stereo_baseline_m(first[info_topic], first[info])
                return topic
        except InputError:
            continue
    return None


def _same_camera(a: str, b: str) -> bool:
    """One camera's raw and compressed image topics (``/cam/image_raw`` and ``/cam/image_raw/compressed``)."""
    return _uncompressed(a) == _uncompressed(b)


def _uncompressed(topic: str) -> str:
    return topic[:-len("/compressed")] if topic.endswith("/compressed") else topic


@dataclass
class Scan:
    stamp_ns: int
    frame_id: str
    xyz: np.ndarray


@dataclass
class BagContext:
    """LiDAR scans (sorted by stamp), the static TF tree and the odometry of a bag, and what failed to read."""

    scans: list[Scan] = field(default_factory=list)
    tree: StaticTfTree = field(default_factory=StaticTfTree)
    odometry: PitchHistory = field(default_factory=PitchHistory)
    errors: list[str] = field(default_factory=list)

    @classmethod
    def read(cls, reader: BagReader, lidar_topic: str | None, tf_topic: str | None,
             odom_topic: str | None = None, odometry: PitchHistory | None = None,
             window: tuple[int, int] | None = None) -> "BagContext":
        """``window`` [start, stop) in receive ns: LiDAR and odometry of that stretch only (a shard of a long
        bag); static TF and the odometry's rest pitch (its first valid message) still come from the whole bag."""
        context = cls(odometry=odometry or PitchHistory(size=None))
        if window is None:
            wanted = [t for t in (lidar_topic, tf_topic, odom_topic) if t]
            items = reader.messages(wanted) if wanted else iter(())
        else:
            items = context._windowed(reader, lidar_topic, tf_topic, odom_topic, window)
        for item in items:
            if item.message is None:
                context.errors.append(f"{item.topic}: {item.error}")
            elif item.topic == tf_topic:
                context.tree.add_message(item.message)
            elif item.topic == odom_topic:
                try:
                    context.odometry.add(item.message)
                except InputError as err:
                    context.errors.append(f"{odom_topic} at {item.timestamp_ns}: {err}")
            else:
                try:
                    cloud = pointcloud2_to_array(item.message)
                except InputError as err:
                    context.errors.append(f"{item.topic} at {item.timestamp_ns}: {err}")
                    continue
                x, y, z = cloud["x"], cloud["y"], cloud["z"]
                finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)  # 1-D: ~10x faster than .all(axis=1)
                xyz = np.stack([x[finite], y[finite], z[finite]], 1)  # float32 clouds stay float32
                context.scans.append(Scan(stamp_to_ns(item.message.header.stamp), item.message.header.frame_id, xyz))
        context.errors.extend(reader.errors)
        context.scans.sort(key=lambda s: s.stamp_ns)
        return context

    def _windowed(self, reader: BagReader, lidar_topic, tf_topic, odom_topic, window):
        if tf_topic:
            yield from reader.messages([tf_topic])
        if odom_topic and self.odometry.rest_pitch is None:
            for item in reader.messages([odom_topic]):
                try:
                    self.odometry.rest_pitch = odometry_pitch(item.message)
                    break
                except (InputError, AttributeError):  # the same first valid message a whole-bag read keeps
                    continue
        wanted = [t for t in (lidar_topic, odom_topic) if t]
        if wanted:
            yield from reader.messages(wanted, *window)

    def nearest_scan(self, stamp_ns: int) -> tuple[Scan | None, float]:
        """The scan nearest in time to ``stamp_ns`` and its offset in ms (None, NaN without scans)."""
        if not self.scans:
            return None, float("nan")
        stamps = np.array([s.stamp_ns for s in self.scans])
        scan = self.scans[int(np.argmin(np.abs(stamps - stamp_ns)))]
        return scan, (scan.stamp_ns - stamp_ns) / 1e6


class BagSamples(DepthDataset):
    """The frames of a bag as samples: the image, a camera from its CameraInfo with the given h and θ, and
    the LiDAR scan nearest in time (within ``max_lidar_offset_s``) as sparse depth.

    Images are paired with CameraInfo by stamp, as in the node and replay. Frames without CameraInfo, a
    scan in time, or a TF chain to the camera are left out and listed in ``skipped`` (name, reason). Made for
    sequential reading (iteration streams the bag once); ``load(name)`` reads up to that frame.
    """

    format_name = "bag"
    sequential = True  # training caches it in one pass

    def __init__(self, paths: str | Path | Sequence[str | Path], *, height_m: float = DEFAULT_CAMERA_HEIGHT_M, pitch_rad: float = 0.0,
                 image_topic: str | None = None, camera_info_topic: str | None = None, lidar_topic: str | None = None,
                 lidar_to_camera: np.ndarray | None = None, max_lidar_offset_s: float = 0.1,
                 use_projection: bool = False, span: tuple[int, int] | None = None, lidar: bool = True,
                 odom_topic: str | None = None, ground_frame: str = "", right_image_topic: str | None = None,
                 right_camera_info_topic: str | None = None, right: bool = False, rectified_input: bool = False):
        """``lidar=False``: a camera-only bag (depth all NaN: for view synthesis). The camera's ego-motion
        (:meth:`ego_motion`) comes from ``odom_topic`` where given, else from the bag's ``/tf``. ``ground_frame`` (a
        frame on the ground, z up): each frame's h and θ from the bag's TF between it and the image's frame
        (:class:`~gvdepth_ros.bags.egomotion.GroundMounting`) instead of ``height_m`` and ``pitch_rad``.
        ``right_image_topic``: the right camera of a rectified stereo pair (its CameraInfo beside it, as
        image_transport names it, unless ``right_camera_info_topic``): each frame's ``Sample.right`` at the baseline
        of the two CameraInfos' P (:func:`~gvdepth_ros.conversions.stereo_baseline_m`), paired by stamp within 5 ms;
        ``right=True`` (what a ``stereo`` data entry asks) requires it."""
        self.paths = [paths] if isinstance(paths, (str, Path)) else list(paths)
        #: [start, stop) receive ns: only the images received in it (a fleet's shard), as in Replay
        self.span = span
        self.height_m, self.pitch_rad, self.use_projection = height_m, pitch_rad, use_projection
        self.rectified_input = rectified_input  # the images are rectified already: P, no D, no R
        self.lidar_to_camera, self.max_lidar_offset_s = lidar_to_camera, max_lidar_offset_s
        self.skipped: list[tuple[str, str]] = []
        self.lidar, self.odom_topic, self._track = lidar, odom_topic, None
        self._rectifiers = RectifierCache()
        with BagReader(self.paths) as reader:
            self.topics = dict(reader.topics)
            self.image_topic = pick_topic(reader.topics, "image", image_topic)
            self.info_topic = camera_info_topic_of(reader.topics, self.image_topic, camera_info_topic)
            if right and not right_image_topic:
                raise BagError("stereo needs the right camera's image topic (--right-image-topic); the bag's image "
                               f"topics: {', '.join(_of_type(reader.topics, 'image') + _of_type(reader.topics, 'compressed_image'))}")
            self.right_topic = self.right_info_topic = None
            if right_image_topic:
                self.right_topic = pick_topic(reader.topics, "image", right_image_topic)
                self.right_info_topic = right_camera_info_topic or sibling_camera_info(self.right_topic, reader.topics)
                if self.right_info_topic is None:
                    raise BagError(f"no CameraInfo beside {self.right_topic} (name it with --right-camera-info-topic)")
                pick_topic(reader.topics, "camera_info", self.right_info_topic)
            if odom_topic and odom_topic not in reader.topics:
                raise BagError(f"--odom-topic {odom_topic} is not in the bag; topics: {', '.join(sorted(reader.topics))}")
            lidar_name = pick_topic(reader.topics, "lidar", lidar_topic) if lidar else None
            window = None if span is None else widen(span, SHARD_MARGIN_NS + int(max_lidar_offset_s * 1e9))
            self.context = BagContext.read(reader, lidar_name, "/tf_static" if "/tf_static" in reader.topics else None,
                                           window=window)
            self.mounting = None
            if ground_frame:
                from .egomotion import GroundMounting

                self.mounting = GroundMounting(reader, ground_frame, self.context.tree)
        if lidar and not self.context.scans:
            raise BagError(f"no readable {TYPES['lidar']} on {lidar_name}" + (f" ({self.context.errors[0]})"
                                                                              if self.context.errors else ""))
        # index pass: pairing, camera, scan and TF checks, without converting images or projecting scans
        self.names = []
        for pair, right_pair in self._pairs():
            try:
                self._parts(pair, right_pair)
            except (InputError, TfError) as err:
                self.skipped.append((str(pair.stamp_ns), str(err)))
                continue
            self.names.append(str(pair.stamp_ns))

    def _pairs(self) -> Iterator:
        """(left pair, right pair or None) in time order: each image with its CameraInfo by stamp, and with a
        right camera, the right one's pair of the same stamp (:class:`~gvdepth_ros.sync.StereoMatch`)."""
        def sync():
            return StampSync(slop_ns=0, wait_ns=int(1e18), max_images=1000)
        syncs = {self.image_topic: sync()}
        infos = {self.info_topic: syncs[self.image_topic]}
        if self.right_topic:
            syncs[self.right_topic] = infos[self.right_info_topic] = sync()
        stereo = StereoMatch() if self.right_topic else None

        def out(topic, pairs):
            if stereo is None:
                return [(pair, None) for pair in pairs]
            return [x for pair in pairs for x in (stereo.add_left(pair) if topic == self.image_topic
                                                  else stereo.add_right(pair))]
        window = (None, None) if self.span is None else widen(self.span, SHARD_MARGIN_NS)
        with BagReader(self.paths) as reader:
            for item in reader.messages(list(syncs) + list(infos), *window):
                if item.message is None or (item.topic == self.image_topic and self.span is not None
                                            and not self.span[0] <= item.timestamp_ns < self.span[1]):
                    continue
                stamp = stamp_to_ns(item.message.header.stamp)
                if item.topic in infos:
                    for topic, s in syncs.items():
                        if s is infos[item.topic]:
                            yield from out(topic, s.add_info(stamp, item.message))
                else:
                    yield from out(item.topic, syncs[item.topic].add_image(stamp, item.message))
            for topic, s in syncs.items():
                yield from out(topic, s.flush())
            if stereo is not None:
                yield from stereo.flush()

    def _parts(self, pair, right_pair=None):
        """(image array, encoding, camera, scan, LiDAR-to-camera, right) of a pair (``right``: the right camera's
        FrameInput and the baseline, or None without a right camera), or InputError/TfError saying why it is no
        sample. The image array is a view of the message: cheap enough for the index pass."""
        if pair.info is None:
            raise InputError(pair.reason)
        height_m, pitch_rad = self.height_m, self.pitch_rad
        if self.mounting is not None:
            height_m, pitch_rad, _ = self.mounting.at(pair.image.header.frame_id, pair.stamp_ns)
        frame = frame_input(pair.image, pair.info, height_m=height_m, pitch_rad=pitch_rad,
                            use_projection=self.use_projection, rectifiers=self._rectifiers,
                            rectified=self.rectified_input)
        image, encoding, camera = frame.array, frame.encoding, frame.camera
        right = None
        if self.right_topic:
            if right_pair is None:
                raise InputError(f"no right image ({self.right_topic}) within 5 ms of the image stamp")
            if right_pair.info is None:
                raise InputError(f"right camera: {right_pair.reason}")
            right_frame = frame_input(right_pair.image, right_pair.info, height_m=height_m, pitch_rad=pitch_rad,
                                      use_projection=self.use_projection, rectifiers=self._rectifiers,
                                      rectified=self.rectified_input)
            if right_frame.array.shape[:2] != image.shape[:2]:
                raise InputError(f"the right image is {right_frame.array.shape[1]}x{right_frame.array.shape[0]}, "
                                 f"the left {image.shape[1]}x{image.shape[0]}: not one rectified pair")
            right = (right_frame, stereo_baseline_m(pair.info, right_pair.info))
        if not self.lidar:
            return image, encoding, camera, None, None, right
        scan, offset_ms = self.context.nearest_scan(pair.stamp_ns)
        if abs(offset_ms) > self.max_lidar_offset_s * 1e3:
            raise InputError(f"nearest LiDAR scan is {offset_ms:.0f} ms away (max {self.max_lidar_offset_s * 1e3:.0f})")
        transform = self.lidar_to_camera if self.lidar_to_camera is not None else \
            self.context.tree.lookup(pair.image.header.frame_id, scan.frame_id)
        return image, encoding, camera, scan, frame.raw_to_camera(transform), right

    def _stream(self) -> Iterator[Sample]:
        from dataclasses import replace

        from gvdepth_core.data.base import SourceFrame
        from gvdepth_core.training.stereo import right_from_left

        wanted = set(self.names)
        for pair, right_pair in self._pairs():
            name = str(pair.stamp_ns)
            if name not in wanted:
                continue
            image, encoding, camera, scan, transform, right = self._parts(pair, right_pair)
            rgb = np.ascontiguousarray(image_to_rgb8(image, encoding))
            if scan is None:  # camera only: no depth, the neighbours teach it
                sample = Sample(name, rgb, camera, np.full(rgb.shape[:2], np.nan, np.float32), pair.stamp_ns,
                                frames={"camera": pair.image.header.frame_id, "lidar": ""})
            else:
                sample = lidar_sample(name, rgb, camera, scan.xyz, transform, pair.stamp_ns,
                                      {"camera": pair.image.header.frame_id, "lidar": scan.frame_id})
            if right is not None:
                frame, baseline = right
                sample = replace(sample, right=SourceFrame(
                    np.ascontiguousarray(image_to_rgb8(frame.array, frame.encoding)), camera,
                    right_from_left(baseline), 0, "right"))
            yield sample

    def __iter__(self) -> Iterator[Sample]:
        return self._stream()

    def ego_motion(self):
        """The camera's pose track at the frames' stamps: from ``odom_topic``, else ``/tf`` (with ``/tf_static``
        down to the camera); None where the bag has neither. An unusable source raises EgoMotionError naming it."""
        from ..tf import tf_camera_track
        from .egomotion import TF_TOPIC, odometry_camera_track, read_dynamic_tf

        if self._track is not None or not self.names:
            return self._track
        camera_frame = self._camera_frame()
        with BagReader(self.paths) as reader:
            if self.odom_topic:
                self._track = odometry_camera_track(reader, self.odom_topic, self.context.tree, camera_frame)
            elif TF_TOPIC in reader.topics:
                self._track = tf_camera_track(read_dynamic_tf(reader), self.context.tree, camera_frame,
                                              [int(n) for n in self.names])
        return self._track

    def _camera_frame(self) -> str:
        for pair, _ in self._pairs():
            return pair.image.header.frame_id
        return ""

    def load(self, name: str) -> Sample:
        for sample in self._stream():
            if sample.name == name:
                return sample
        raise KeyError(f"no frame {name} in {', '.join(map(str, self.paths))}")

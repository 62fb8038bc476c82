"""Stamp-keyed pairing of images with CameraInfo (a small stand-in for message_filters).

Pure Python with no rclpy import, so it is unit-tested in-process and reused by bag replay. Stamps are
integer nanoseconds. Each image is paired with the CameraInfo of the same stamp, or the nearest one
within ``slop_ns``. An image is reported unmatched, so that every frame is accounted for, when CameraInfo
stamps have moved more than ``wait_ns`` past it (the CameraInfo stream is in order, so its info is not
coming), when it has waited ``wait_ns`` on the clock (:meth:`expire`, for a silent CameraInfo topic), or
at :meth:`flush`. Image stamps never expire other images: the two topics are delivered independently.
"""
from __future__ import annotations

import bisect
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

Image = TypeVar("Image")
Info = TypeVar("Info")


@dataclass
class Pair(Generic[Image, Info]):
    stamp_ns: int
    image: Image
    info: Info | None  # None when unmatched
    offset_ns: int = 0  # info stamp - image stamp
    reason: str = ""


class StampSync(Generic[Image, Info]):
    """Pairs images with CameraInfo by stamp.

    ``slop_ns`` = 0 asks for exact stamps. ``wait_ns`` is how far CameraInfo stamps may run ahead of an image,
    and how long it may wait on ``clock`` (seconds, monotonic by default), before it is given up. ``latch`` keeps using the newest CameraInfo when none
    is near in time (common for a fixed camera that publishes CameraInfo rarely); it is off by default.
    """

    def __init__(self, slop_ns: int = 0, wait_ns: int = 500_000_000, max_infos: int = 100, max_images: int = 30,
                 latch: bool = False, clock=time.monotonic):
        if slop_ns < 0 or wait_ns < 0:
            raise ValueError("slop_ns and wait_ns must be >= 0")
        self.slop_ns, self.wait_ns, self.latch = int(slop_ns), int(wait_ns), latch
        self.max_infos, self.max_images = max_infos, max_images
        self._info_stamps: list[int] = []
        self._infos: dict[int, Info] = {}
        self._images: OrderedDict[int, Image] = OrderedDict()
        self._arrived: dict[int, float] = {}
        self._clock = clock

    def add_info(self, stamp_ns: int, info: Info) -> list[Pair[Image, Info]]:
        """Store a CameraInfo; returns images that it completes or that can no longer be matched."""
        if stamp_ns not in self._infos:
            bisect.insort(self._info_stamps, stamp_ns)
        self._infos[stamp_ns] = info
        while len(self._info_stamps) > self.max_infos:
            del self._infos[self._info_stamps.pop(0)]
        return self._resolve()

    def add_image(self, stamp_ns: int, image: Image) -> list[Pair[Image, Info]]:
        """Store an image; returns it paired if its CameraInfo is already here, plus any images given up."""
        self._images[stamp_ns] = image
        self._arrived[stamp_ns] = self._clock()
        out = self._resolve()
        while len(self._images) > self.max_images:
            old, img = self._images.popitem(last=False)
            self._arrived.pop(old, None)
            out.append(Pair(old, img, None, reason="no CameraInfo arrived before the image queue overflowed"))
        return out

    def _nearest(self, stamp_ns: int) -> tuple[int, Info] | None:
        i = bisect.bisect_left(self._info_stamps, stamp_ns)
        candidates = [s for s in self._info_stamps[max(0, i - 1): i + 1]]
        if not candidates:
            return None
        best = min(candidates, key=lambda s: abs(s - stamp_ns))
        return (best, self._infos[best]) if abs(best - stamp_ns) <= self.slop_ns else None

    def _resolve(self) -> list[Pair[Image, Info]]:
        out: list[Pair[Image, Info]] = []
        newest = self._info_stamps[-1] if self._info_stamps else None
        for stamp in list(self._images):
            match = self._nearest(stamp)
            if match is not None:
                out.append(Pair(stamp, self._take(stamp), match[1], match[0] - stamp))
            elif newest is not None and self.latch:
                out.append(Pair(stamp, self._take(stamp), self._infos[newest], newest - stamp))
            elif newest is not None and newest - stamp > self.slop_ns + self.wait_ns:
                out.append(Pair(stamp, self._take(stamp), None,
                                reason=f"no CameraInfo within {self.slop_ns / 1e6:g} ms of the image stamp"))
        return out

    def _take(self, stamp: int) -> Image:
        self._arrived.pop(stamp, None)
        return self._images.pop(stamp)

    def expire(self) -> list[Pair[Image, Info]]:
        """Give up on images that have waited longer than ``wait_ns`` on the clock."""
        limit = self._clock() - self.wait_ns * 1e-9
        return [Pair(stamp, self._take(stamp), None,
                     reason=f"no CameraInfo arrived within {self.wait_ns * 1e-9:g} s")
                for stamp in list(self._images) if self._arrived.get(stamp, limit) < limit]

    def flush(self) -> list[Pair[Image, Info]]:
        """Give up on every waiting image (end of a bag, shutdown)."""
        out = [Pair(stamp, image, None, reason="no CameraInfo before the end of input") for stamp, image in self._images.items()]
        self._images.clear()
        self._arrived.clear()
        return out

    @property
    def waiting(self) -> int:
        return len(self._images)


class StereoMatch:
    """Pairs the left camera's (image, CameraInfo) pairs with the right camera's by stamp, within ``slop_ns`` (a
    stereo driver stamps both images of one trigger alike), for two streams each in time order. A left pair is
    given out with its right pair, or with None once a right pair later than its stamp + ``slop_ns`` has arrived
    (none can still match) or at :meth:`flush`: every left frame is given out once, in order."""

    def __init__(self, slop_ns: int = 5_000_000, max_rights: int = 64):
        self.slop_ns, self.max_rights = int(slop_ns), max_rights
        self._lefts: list[Pair] = []
        self._rights: dict[int, Pair] = {}
        self._newest_right: int | None = None

    def add_left(self, pair: Pair) -> list[tuple[Pair, Pair | None]]:
        self._lefts.append(pair)
        return self._resolve()

    def add_right(self, pair: Pair) -> list[tuple[Pair, Pair | None]]:
        self._rights[pair.stamp_ns] = pair
        self._newest_right = pair.stamp_ns if self._newest_right is None else max(self._newest_right, pair.stamp_ns)
        out = self._resolve()
        if len(self._rights) > self.max_rights:  # rights no left came for (a dropped left frame)
            for stamp in sorted(self._rights)[:len(self._rights) - self.max_rights]:
                del self._rights[stamp]
        return out

    def _match(self, stamp_ns: int) -> Pair | None:
        near = [s for s in self._rights if abs(s - stamp_ns) <= self.slop_ns]
        return self._rights.pop(min(near, key=lambda s: abs(s - stamp_ns))) if near else None

    def _resolve(self) -> list[tuple[Pair, Pair | None]]:
        out = []
        while self._lefts:
            left = self._lefts[0]
            right = self._match(left.stamp_ns)
            if right is None and (self._newest_right is None or self._newest_right <= left.stamp_ns + self.slop_ns):
                break  # its right image may still come
            out.append((self._lefts.pop(0), right))
        return out

    def flush(self) -> list[tuple[Pair, Pair | None]]:
        """Every waiting left pair, with the right pair nearest within ``slop_ns`` or None (end of input)."""
        out = [(left, self._match(left.stamp_ns)) for left in self._lefts]
        self._lefts.clear()
        return out


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (``sec``, ``nanosec``) -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

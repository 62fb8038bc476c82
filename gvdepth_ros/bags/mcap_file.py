"""MCAP files read front to back, trusting the summary only when it checks out.

A bag's summary section (channels, schemas, chunk indexes) is a copy of what the data section says; readers that
believe a damaged copy report the wrong topics ("/oitti/..." for "/kitti/...") and score nothing, although every
message is intact. So:

- :func:`summary_damage` checks the footer and the summary: its CRC where the writer stored one (rosbag2's C++
  writer does; rosbags and many Python writers store 0), else its channels against the data section's own.
- :func:`channels` lists the topics from the summary when it is sound, else from the data section.
- :func:`stream` reads the data section in order. A chunk that fails its CRC or cannot be parsed is named and
  skipped, and each message its index lists comes out as an undecodable :class:`BagMessage`, so a reader
  counts the frames it lost instead of never seeing them. Structural damage (a record length that runs off the
  file) ends the stream with the byte offset named: everything before it is kept.
"""
from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

MAGIC = b"\x89MCAP0\r\n"
# opcode, record length, summary_start, summary_offset_start, summary_crc
_FOOTER = struct.Struct("<BQQQI")
_FOOTER_OPCODE = 0x02
_CRC_COVERED = 1 + 8 + 8 + 8  # the footer's bytes the summary CRC covers (all but the CRC itself)


@dataclass
class BagMessage:
    """One message as every bag reader yields it (:class:`~.io.BagReader`, :func:`stream`)."""
    topic: str
    msgtype: str
    timestamp_ns: int  # the bag's receive time (an MCAP's log time)
    message: Any | None  # None when decoding failed or a damaged chunk lost it (see ``error``); bytes undecoded
    error: str = ""


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    schema_name: str
    message_encoding: str


@dataclass
class Summary:
    """What a file's summary section says, and why it cannot be trusted (``damage``; empty when sound)."""
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    damage: str = ""


def read_summary(path: Path) -> Summary:
    """The summary's channels, checked: the footer, then the CRC when stored, else the channels against the data
    section's first declaration of each."""
    from mcap.records import Channel, Schema
    from mcap.stream_reader import StreamReader

    size = path.stat().st_size
    with path.open("rb") as f:
        if size < 2 * len(MAGIC) + _FOOTER.size:
            return Summary(damage=f"{size} bytes: too short for an MCAP file")
        f.seek(size - len(MAGIC) - _FOOTER.size)
        tail = f.read()
        if tail[-len(MAGIC):] != MAGIC:
            return Summary(damage="no footer: the file ends early (cut short, or still being written)")
        opcode, length, summary_start, _, stored_crc = _FOOTER.unpack(tail[:_FOOTER.size])
        footer_at = size - len(MAGIC) - _FOOTER.size
        if opcode != _FOOTER_OPCODE or length != _FOOTER.size - 9:
            return Summary(damage=f"footer damaged (opcode {opcode:#x}, length {length})")
        if summary_start == 0:
            return Summary(damage="no summary section")
        if not len(MAGIC) <= summary_start < footer_at:
            return Summary(damage=f"footer damaged: summary start {summary_start} lies outside the file ({size} bytes)")
        f.seek(summary_start)
        section = f.read(footer_at - summary_start)
    if stored_crc:
        computed = zlib.crc32(section + tail[:_CRC_COVERED])
        if computed != stored_crc:
            return Summary(damage=f"summary CRC mismatch (stored {stored_crc:#010x}, computed {computed:#010x})")
    schemas: dict[int, str] = {}
    channels: dict[int, ChannelInfo] = {}
    try:
        for record in StreamReader(BytesIO(section + tail), skip_magic=True).records:  # ends at the footer
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = ChannelInfo(record.topic, schemas.get(record.schema_id, ""), record.message_encoding)
    except Exception as err:
        return Summary(damage=f"summary unreadable: {type(err).__name__}: {err}")
    if any(not c.schema_name for c in channels.values()):
        return Summary(damage="summary damaged: a channel names a schema the summary lacks")
    if not stored_crc:
        damage = _disagreement(path, channels)
        if damage:
            return Summary(damage=damage)
    return Summary(channels)


def _disagreement(path: Path, summary: dict[int, ChannelInfo]) -> str:
    """Where the summary's channels differ from the data section's (read until each has been declared)."""
    found: dict[int, ChannelInfo] = {}
    for kind, value in _declarations(path, stop=lambda: len(found) >= len(summary)):
        channel_id, info = value
        found.setdefault(channel_id, info)
        if channel_id not in summary:
            return f"summary damaged: it lacks channel {channel_id} ({info.topic}) of the data section"
        if summary[channel_id] != info:
            return (f"summary damaged: its channel {channel_id} ({summary[channel_id].topic}, "
                    f"{summary[channel_id].schema_name}) differs from the data section's ({info.topic}, {info.schema_name})")
    missing = [f"{i} ({c.topic})" for i, c in summary.items() if i not in found]
    return f"summary damaged: the data section never declares its channel {', '.join(missing)}" if missing else ""


def channels(path: Path) -> tuple[dict[int, ChannelInfo], str]:
    """The file's channels and the summary's damage ("" when sound): from the summary when it checks out, else
    from every channel record of the data section."""
    summary = read_summary(path)
    if not summary.damage:
        return summary.channels, ""
    found: dict[int, ChannelInfo] = {}
    for _, (channel_id, info) in _declarations(path):
        found.setdefault(channel_id, info)
    return found, summary.damage


def _declarations(path: Path, stop: Callable[[], bool] = lambda: False) -> Iterator[tuple[str, tuple[int, ChannelInfo]]]:
    """("channel", (id, ChannelInfo)) for each channel record of the data section, messages left undecoded."""
    schemas: dict[int, str] = {}
    for kind, record in _data_records(path, messages=False, stop=stop):
        if kind == "schema":
            schemas[record.id] = record.name
        elif kind == "channel":
            yield kind, (record.id, ChannelInfo(record.topic, schemas.get(record.schema_id, ""), record.message_encoding))


def _data_records(path: Path, *, lo: int = -1, hi: int = 2 ** 64, messages: bool = True,
                  stop: Callable[[], bool] = lambda: False) -> Iterator[tuple[str, Any]]:
    """The data section's records in order: ("schema", Schema), ("channel", Channel), ("message", Message) for
    log times in [lo, hi) (none when not ``messages``), ("chunk", its first log time) before each chunk's records,
    ("damage", text) for a chunk that fails its CRC or cannot be
    parsed, then ("lost", (channel id, log time, text)) for each message its index lists, and ("error", text)
    where the file's structure ends the read."""
    from mcap.records import Channel, Chunk, DataEnd, Message, MessageIndex, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    damage = ""  # the last chunk's, for the message indexes that follow it
    chunks = 0
    with path.open("rb") as f:
        try:
            for record in StreamReader(f, emit_chunks=True).records:
                if stop():
                    return
                if isinstance(record, Chunk):
                    chunks += 1
                    damage = ""
                    yield "chunk", record.message_start_time
                    wanted = messages and record.message_end_time >= lo and record.message_start_time < hi
                    try:
                        # outside the window a chunk still declares channels; only the wanted ones must pass the CRC
                        inner = breakup_chunk(record, validate_crc=wanted)
                    except Exception as err:
                        inner = []
                        if wanted:
                            damage = (f"chunk {chunks} (log times {record.message_start_time / 1e9:.3f}-"
                                      f"{record.message_end_time / 1e9:.3f} s, ending at byte {f.tell()}) is damaged "
                                      f"({type(err).__name__}: {err}): its messages are skipped")
                            yield "damage", damage
                elif isinstance(record, MessageIndex):
                    for log_time, _ in record.records if damage else ():
                        if lo <= log_time < hi:
                            yield "lost", (record.channel_id, log_time, damage)
                    continue
                elif isinstance(record, DataEnd):
                    return
                else:
                    inner = [record]
                for r in inner:
                    if isinstance(r, Schema):
                        yield "schema", r
                    elif isinstance(r, Channel):
                        yield "channel", r
                    elif messages and isinstance(r, Message) and lo <= r.log_time < hi:
                        yield "message", r
        except Exception as err:
            yield "error", f"stopped reading at byte {f.tell()}: {type(err).__name__}: {err}"


def stream(path: Path, topics: set[str] | None = None, start_ns: int | None = None, stop_ns: int | None = None,
           decode: bool = True) -> Iterator[tuple[str, Any]]:
    """The messages of ``topics`` (all when None) with a log time in [start_ns, stop_ns) in log-time order, as
    ("message", :class:`BagMessage`), and ("error", text) for each damage met (a skipped chunk, the end of a
    truncated file). ``decode=False`` leaves each message's bytes undecoded.

    Writers put messages in chunks in the order they receive them, a little out of log-time order across
    topics; a message is held until a chunk starting after it shows that no earlier one can follow (the order an
    indexed reader gives, as long as chunks start in time order)."""
    import heapq
    import itertools

    from mcap_ros2.decoder import DecoderFactory

    lo, hi = start_ns if start_ns is not None else -1, stop_ns if stop_ns is not None else 2 ** 64
    factory = DecoderFactory()
    schemas: dict[int, Any] = {}
    channel_of: dict[int, Any] = {}
    decoders: dict[int, Any] = {}
    held: list[tuple[int, int, Any]] = []
    order = itertools.count()  # file order among equal log times
    for kind, value in _data_records(path, lo=lo, hi=hi):
        if kind == "schema":
            schemas[value.id] = value
        elif kind == "channel":
            channel_of[value.id] = value
        elif kind == "chunk":
            while held and held[0][0] < value:
                yield "message", _decoded(heapq.heappop(held)[2], decode, decoders, factory, schemas)
        elif kind in ("damage", "error"):
            yield "error", value
        else:  # a message, or one a damaged chunk lost
            channel = channel_of.get(value.channel_id if kind == "message" else value[0])
            if channel is None or (topics and channel.topic not in topics):
                continue
            log_time = value.log_time if kind == "message" else value[1]
            heapq.heappush(held, (log_time, next(order), (kind, channel, value)))
    while held:
        yield "message", _decoded(heapq.heappop(held)[2], decode, decoders, factory, schemas)


def _decoded(item, decode: bool, decoders: dict, factory, schemas: dict) -> BagMessage:
    kind, channel, value = item
    schema = schemas.get(channel.schema_id)
    name = schema.name if schema else ""
    if kind == "lost":
        return BagMessage(channel.topic, name, value[1], None, value[2])
    if not decode:
        return BagMessage(channel.topic, name, value.log_time, value.data)
    try:
        if channel.id not in decoders:
            decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
        return BagMessage(channel.topic, name, value.log_time, decoders[channel.id](value.data))
    except Exception as err:
        return BagMessage(channel.topic, name, value.log_time, None, f"cannot decode: {type(err).__name__}: {err}")

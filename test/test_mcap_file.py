"""Damaged MCAP bags: a summary cut off, flipped bits in the summary, flipped bytes in a chunk. The data section
is the truth: what is intact is scored, and what is damaged is named."""
from __future__ import annotations

import shutil
import struct
from pathlib import Path

import pytest

from gvdepth_core.data.kitti import KittiObject
from gvdepth_core.inference.predictor import Predictor
from gvdepth_ros.bags import mcap_file
from gvdepth_ros.bags.convert import write_samples
from gvdepth_ros.bags.io import BagReader
from gvdepth_ros.bags.replay import Replay

FRAMES = 8


@pytest.fixture(scope="module")
def predictor(tiny_checkpoint):
    return Predictor(tiny_checkpoint, inference_height=96)


@pytest.fixture(scope="module")
def bags(kitti_object, tmp_path_factory):
    """The same 8 frames as rosbags writes them (no CRCs) and as the mcap library does (CRCs, one message per
    chunk, as rosbag2's own writer stores them)."""
    root = tmp_path_factory.mktemp("bags")
    plain = root / "rosbags"
    write_samples(KittiObject(kitti_object)[:FRAMES], plain, "mcap")
    return {"rosbags": plain, "crc": rewrite_with_crcs(plain, root / "crc")}


def rewrite_with_crcs(source: Path, target: Path) -> Path:
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    target.mkdir()
    shutil.copy(source / "metadata.yaml", target)
    [src] = source.glob("*.mcap")
    with src.open("rb") as f, (target / src.name).open("wb") as out:
        writer = Writer(out, chunk_size=1, compression=CompressionType.NONE)
        writer.start("ros2", "gvdepth-test")
        for record in StreamReader(f).records:
            if isinstance(record, Schema):
                writer.register_schema(record.name, record.encoding, record.data)  # the same ids, 1, 2, ...
            elif isinstance(record, Channel):
                writer.register_channel(record.topic, record.message_encoding, record.schema_id, record.metadata)
            elif isinstance(record, Message):
                writer.add_message(record.channel_id, record.log_time, record.data, record.publish_time)
        writer.finish()
    return target


def mcap_of(bag: Path) -> Path:
    [path] = bag.glob("*.mcap")
    return path


def damaged_copy(bag: Path, tmp_path: Path, damage) -> Path:
    copy = tmp_path / bag.name
    shutil.copytree(bag, copy)
    path = mcap_of(copy)
    data = bytearray(path.read_bytes())
    damage(data)
    path.write_bytes(bytes(data))
    return copy


def summary_start(data: bytes) -> int:
    return struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]


def flip_summary_topic_bits(data: bytearray) -> None:
    """Five flipped bits in the image topic's name where the summary declares it ('/camera' -> '/bamera' ...)."""
    at = data.index(b"/camera/image_raw", summary_start(data))
    for i, bit in ((1, 0), (2, 3), (4, 1), (9, 2), (12, 4)):
        data[at + i] ^= 1 << bit


def test_a_sound_file_is_read_from_its_summary(bags):
    for bag in bags.values():
        summary = mcap_file.read_summary(mcap_of(bag))
        assert summary.damage == ""
        assert {c.topic for c in summary.channels.values()} == {"/camera/image_raw", "/camera/camera_info",
                                                                "/lidar/points", "/tf_static"}


@pytest.mark.parametrize("writer,named", [("rosbags", "differs from the data section"), ("crc", "summary CRC mismatch")])
def test_flipped_bits_in_the_summary_are_named_and_every_frame_is_scored_from_the_data_section(
        bags, tmp_path, predictor, writer, named):
    bag = damaged_copy(bags[writer], tmp_path, flip_summary_topic_bits)
    assert named in mcap_file.read_summary(mcap_of(bag)).damage
    with BagReader([bag]) as reader:
        assert "/camera/image_raw" in reader.topics  # the data section's topics, not the damaged copy's
        assert not any(t.startswith("/camera/i") and t != "/camera/image_raw" for t in reader.topics)
    summary = Replay([bag], predictor).run().summary()
    assert (summary["frames_total"], summary["frames_scored"]) == (FRAMES, FRAMES)
    assert any(named in e and "read from the data section" in e for e in summary["read_errors"])
    intact = Replay([bags[writer]], predictor).run().summary()
    assert summary["metrics"]["fused"]["abs_rel"] == pytest.approx(intact["metrics"]["fused"]["abs_rel"], rel=1e-9)
    assert intact["read_errors"] == []


@pytest.mark.parametrize("writer", ["rosbags", "crc"])
def test_a_summary_cut_off_still_scores_every_frame(bags, tmp_path, predictor, writer):
    bag = damaged_copy(bags[writer], tmp_path, lambda data: data.__delitem__(
        slice(summary_start(data) + (len(data) - summary_start(data)) // 2, None)))
    assert "no footer" in mcap_file.read_summary(mcap_of(bag)).damage
    summary = Replay([bag], predictor).run().summary()
    assert (summary["frames_total"], summary["frames_scored"]) == (FRAMES, FRAMES)
    assert any("no footer" in e for e in summary["read_errors"])


def test_flipped_bytes_in_a_chunk_cost_that_chunks_frame_and_name_it(bags, tmp_path, predictor):
    """One message per chunk with its CRC: the third image's chunk fails its CRC, so that frame is counted as
    skipped with the damage named, and the other seven are scored exactly as from the intact file."""
    def flip_third_image(data: bytearray) -> None:
        from mcap.records import Chunk
        from mcap.stream_reader import StreamReader, breakup_chunk

        import io
        images = 0
        stream = io.BytesIO(bytes(data))
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, Chunk) and any(getattr(r, "channel_id", None) == image_channel
                                                 for r in breakup_chunk(record)):
                images += 1
                if images == 3:
                    at = bytes(data).index(record.data[1000:1064])
                    for i in range(0, 40, 8):
                        data[at + i] ^= 0xFF
                    return
        raise AssertionError("no third image chunk")

    image_channel = next(i for i, c in mcap_file.read_summary(mcap_of(bags["crc"])).channels.items()
                         if c.topic == "/camera/image_raw")
    bag = damaged_copy(bags["crc"], tmp_path, flip_third_image)
    summary = Replay([bag], predictor).run().summary()
    assert (summary["frames_total"], summary["frames_scored"], summary["frames_skipped"]) == (FRAMES, FRAMES - 1, 1)
    [skipped] = [f for f in summary["per_frame"] if f["status"] != "scored"]
    assert "chunk" in skipped["reason"] and "damaged" in skipped["reason"] and "CRC" in skipped["reason"]
    assert any("is damaged" in e for e in summary["read_errors"])
    intact = {f["stamp"]: f for f in Replay([bags["crc"]], predictor).run().summary()["per_frame"]}
    for frame in summary["per_frame"]:
        if frame["status"] == "scored":
            assert frame["fused"]["abs_rel"] == pytest.approx(intact[frame["stamp"]]["fused"]["abs_rel"], rel=1e-9)


def test_the_data_section_gives_the_messages_in_the_order_an_indexed_reader_does(bags):
    """Writers put messages in chunks in arrival order, a little out of log-time order across topics; the stream
    holds each until no earlier one can follow, so the order is rosbags' (index-sorted) order, message for message."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bags["rosbags"]]) as reader:
        indexed = [(c.topic, t) for c, t, _ in reader.messages()]
    streamed = [(m.topic, m.timestamp_ns) for kind, m in mcap_file.stream(mcap_of(bags["rosbags"])) if kind == "message"]
    assert streamed == indexed and len(streamed) > 3 * FRAMES
    assert [t for _, t in streamed] == sorted(t for _, t in streamed)

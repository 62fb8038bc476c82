import numpy as np
from rclpy.serialization import serialize_message

from harness import header_stamp_ns, image_message


def test_header_stamp_is_read_from_the_serialized_message():
    stamp = 1_234 * 1_000_000_000 + 567_890
    msg = image_message(np.zeros((2, 3), np.float32), "32FC1", stamp, frame_id="a_long_frame_id_to_move_offsets")
    assert header_stamp_ns(serialize_message(msg)) == stamp


def test_big_endian_encapsulation_is_understood():
    # CDR_BE encapsulation (0x0000), then sec and nanosec big-endian
    raw = bytes([0, 0, 0, 0]) + (7).to_bytes(4, "big") + (9).to_bytes(4, "big") + b"\0" * 8
    assert header_stamp_ns(raw) == 7 * 1_000_000_000 + 9

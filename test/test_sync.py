from gvdepth_ros.sync import StampSync

MS = 1_000_000


def test_exact_pairs_in_either_arrival_order():
    sync = StampSync(slop_ns=0)
    assert sync.add_image(100, "img100") == []
    [pair] = sync.add_info(100, "info100")
    assert (pair.image, pair.info, pair.offset_ns) == ("img100", "info100", 0)
    [pair] = sync.add_image(100, "again")
    assert pair.info == "info100"


def test_slop_picks_the_nearest_info():
    sync = StampSync(slop_ns=10 * MS)
    sync.add_info(0, "a")
    sync.add_info(33 * MS, "b")
    [pair] = sync.add_image(30 * MS, "img")
    assert pair.info == "b" and pair.offset_ns == 3 * MS


def test_unmatched_images_are_reported_not_dropped():
    sync = StampSync(slop_ns=5 * MS, wait_ns=100 * MS)
    assert sync.add_image(0, "orphan") == []
    assert sync.add_info(50 * MS, "too late") == []  # might still be matched by an out-of-order info
    [pair] = sync.add_info(200 * MS, "much later")
    assert pair.image == "orphan" and pair.info is None and "within 5 ms" in pair.reason
    sync.add_image(300 * MS, "left")
    [pair] = sync.flush()
    assert pair.image == "left" and pair.info is None and "end of input" in pair.reason


def test_image_queue_overflow_reports_the_oldest():
    sync = StampSync(max_images=2)
    sync.add_image(1, "a")
    sync.add_image(2, "b")
    [pair] = sync.add_image(3, "c")
    assert pair.image == "a" and pair.info is None and "overflowed" in pair.reason
    assert sync.waiting == 2


def test_latch_uses_the_newest_info_for_a_fixed_camera():
    sync = StampSync(slop_ns=0, latch=True)
    sync.add_info(0, "fixed")
    [pair] = sync.add_image(5_000 * MS, "img")
    assert pair.info == "fixed" and pair.offset_ns == -5_000 * MS


def test_an_image_on_a_silent_camera_info_topic_expires_on_the_clock():
    now = [0.0]
    sync = StampSync(slop_ns=0, wait_ns=500 * MS, clock=lambda: now[0])
    assert sync.add_image(0, "first") == []
    now[0] = 0.4
    assert sync.add_image(10 * 1000 * MS, "much later stamp") == [], "image stamps never expire other images"
    assert sync.expire() == []
    now[0] = 0.6
    [pair] = sync.expire()
    assert pair.image == "first" and pair.info is None and "within 0.5 s" in pair.reason
    assert sync.waiting == 1


def test_stereo_match_pairs_left_and_right_by_stamp_and_gives_out_every_left_frame_once():
    from gvdepth_ros.sync import Pair, StereoMatch

    def pair(stamp):
        return Pair(stamp, f"image {stamp}", "info")
    match = StereoMatch(slop_ns=5)
    assert match.add_right(pair(100)) == []
    out = match.add_left(pair(102))  # within 5 of a right already there
    assert [(left.stamp_ns, right.stamp_ns) for left, right in out] == [(102, 100)]
    assert match.add_left(pair(200)) == []  # its right may still come
    assert match.add_left(pair(300)) == []  # waits behind 200, in order
    out = match.add_right(pair(301))  # later than 200 + 5: 200 has no partner, 300 has
    assert [(left.stamp_ns, right and right.stamp_ns) for left, right in out] == [(200, None), (300, 301)]
    match.add_left(pair(400))
    assert [(left.stamp_ns, right) for left, right in match.flush()] == [(400, None)]
    assert match.flush() == []

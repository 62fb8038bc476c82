import math

from gvdepth_ros.stats import FrameStats


def test_every_frame_is_out_dropped_or_pending_and_times_are_summarised():
    stats = FrameStats(window=3)
    for _ in range(5):
        stats.frame_in()
    for inference, latency in ((10.0, 12.0), (20.0, 24.0), (30.0, 36.0), (40.0, 48.0)):
        stats.frame_out(inference, latency, latency + 100.0)
    stats.drop("busy")
    stats.odometry_received()
    stats.reject("odometry", "NaN pitch")
    snap = stats.snapshot()
    assert (snap["frames_in"], snap["frames_out"], snap["frames_dropped"], snap["frames_pending"]) == ("5", "4", "1", "0")
    assert (snap["inference_ms_p50"], snap["latency_ms_p50"]) == ("30.0", "36.0")  # the last 3 frames
    assert (snap["stamp_latency_ms_p50"], snap["stamp_latency_ms_p95"]) == ("136.0", "146.8")  # of 124, 136, 148
    assert (snap["dropped.busy"], snap["rejected.odometry"], snap["odometry_in"]) == ("1", "1", "1")
    assert snap["last_error"] == "NaN pitch"


def test_no_frames_yet_reads_na():
    snap = FrameStats().snapshot()
    assert snap["inference_ms_p50"] == snap["latency_ms_p50"] == "n/a"
    assert not math.isnan(float(snap["frames_pending"]))

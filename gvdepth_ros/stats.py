"""Frame accounting for /diagnostics: every frame that comes in is either published or dropped with a reason."""
from __future__ import annotations

import threading
from collections import Counter, deque

import numpy as np


class FrameStats:
    """Thread-safe counters and a window of inference times."""

    def __init__(self, window: int = 200):
        self._lock = threading.Lock()
        self.frames_in = 0
        self.frames_out = 0
        self.odometry_in = 0
        self.dropped: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()  # inputs other than frames: odometry, parameters
        self.last_error = ""
        self._times: deque[float] = deque(maxlen=window)
        self._latencies: deque[float] = deque(maxlen=window)
        self._stamp_latencies: deque[float] = deque(maxlen=window)

    def frame_in(self) -> None:
        with self._lock:
            self.frames_in += 1

    def odometry_received(self) -> None:
        with self._lock:
            self.odometry_in += 1

    def frame_out(self, inference_ms: float, latency_ms: float = float("nan"),
                  stamp_latency_ms: float = float("nan")) -> None:
        """A published frame: its predictor time, the time from pairing to `depth` sent, and from the image's stamp
        to `depth` sent (ROS time: what a consumer of the depth sees, camera and transport included)."""
        with self._lock:
            self.frames_out += 1
            self._times.append(inference_ms)
            self._latencies.append(latency_ms)
            self._stamp_latencies.append(stamp_latency_ms)

    def drop(self, reason: str, detail: str = "") -> None:
        """A frame that will not be published; ``reason`` is a short key, ``detail`` the log line."""
        with self._lock:
            self.dropped[reason] += 1
            if detail:
                self.last_error = detail

    def reject(self, what: str, detail: str) -> None:
        with self._lock:
            self.rejected[what] += 1
            self.last_error = detail

    def snapshot(self) -> dict[str, str]:
        """Key/values for a DiagnosticStatus (strings, as diagnostic_msgs/KeyValue holds)."""
        with self._lock:
            times = np.array(self._times) if self._times else None
            latencies = np.array(self._latencies) if self._latencies else None
            stamped = np.array(self._stamp_latencies) if self._stamp_latencies else None
            values = {
                "frames_in": self.frames_in,
                "frames_out": self.frames_out,
                "frames_dropped": sum(self.dropped.values()),
                "frames_pending": self.frames_in - self.frames_out - sum(self.dropped.values()),
                "odometry_in": self.odometry_in,
                "inference_ms_p50": f"{np.percentile(times, 50):.1f}" if times is not None else "n/a",
                "inference_ms_p90": f"{np.percentile(times, 90):.1f}" if times is not None else "n/a",
                "latency_ms_p50": f"{np.percentile(latencies, 50):.1f}" if latencies is not None else "n/a",
                "latency_ms_p90": f"{np.percentile(latencies, 90):.1f}" if latencies is not None else "n/a",
                "stamp_latency_ms_p50": f"{np.percentile(stamped, 50):.1f}" if stamped is not None else "n/a",
                "stamp_latency_ms_p95": f"{np.percentile(stamped, 95):.1f}" if stamped is not None else "n/a",
                **{f"dropped.{k}": v for k, v in sorted(self.dropped.items())},
                **{f"rejected.{k}": v for k, v in sorted(self.rejected.items())},
                "last_error": self.last_error,
            }
        return {k: str(v) for k, v in values.items()}

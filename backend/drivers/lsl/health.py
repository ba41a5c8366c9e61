"""Per-stream health of an LSL inlet: nominal and measured rate, dropouts, jitter, clock offset and drift, age.

Computed from the device time stamps of the samples received (``StreamTracker.add``) over a sliding window:

* measured rate: samples in the window over its span (``(n - 1) / (t_last - t_first)``);
* dropouts: for a clocked stream, every gap between consecutive device time stamps longer than 1.5 nominal
  periods counts ``round(gap / period) - 1`` lost samples (the gap rule of device_check);
* jitter: the standard deviation of the inter-sample intervals, divided by sqrt(2) (the intervals of a stream with
  independent time-stamp errors of SD s have SD s * sqrt(2));
* clock offset and drift: the smoothed offset line of :mod:`backend.drivers.lsl.timebase`;
* age: session time now minus the corrected time of the last sample.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from backend.domain.devices.station_config import StreamHealth


class StreamTracker:
    def __init__(self, name: str, nominal_rate_hz: float, *, clocked: bool, window_s: float) -> None:
        self.name = name
        self.nominal_rate_hz = nominal_rate_hz
        self.period_s = 1.0 / nominal_rate_hz
        self.clocked = clocked
        self.window_s = window_s
        self.times: deque[float] = deque()
        self.count = 0
        self.dropouts = 0
        self.last_device_t: float | None = None
        self.last_session_t: float | None = None
        self.first_device_t: float | None = None

    def add(self, device_t: float, session_t: float) -> None:
        last = self.last_device_t
        if last is not None and self.clocked:
            gap = device_t - last
            if gap > 1.5 * self.period_s:
                self.dropouts += max(0, round(gap / self.period_s) - 1)
        if self.first_device_t is None:
            self.first_device_t = device_t
        self.last_device_t = device_t
        self.last_session_t = session_t
        self.count += 1
        times = self.times
        times.append(device_t)
        while len(times) > 2 and device_t - times[0] > self.window_s:
            times.popleft()

    def window_full(self) -> bool:
        """The window spans its whole length (and at least 20 samples): the measured rate means something."""
        t = self.times
        return len(t) >= 20 and t[-1] - t[0] >= 0.9 * self.window_s

    def measured_rate_hz(self) -> float | None:
        t = self.times
        if len(t) < 3 or t[-1] <= t[0]:
            return None
        return (len(t) - 1) / (t[-1] - t[0])

    def jitter_s(self) -> float | None:
        """In numpy: a 1 kHz stream's 2 s window is 2000 intervals, and the runner reads this on its loop thread
        once a second for the live frames (``LslStation.live_health``)."""
        if len(self.times) < 4:
            return None
        d = np.diff(np.fromiter(self.times, dtype=float, count=len(self.times)))
        if self.clocked:
            d = d[d <= 1.5 * self.period_s]
        if d.size < 3:
            return None
        return float(np.std(d, ddof=1)) / math.sqrt(2.0)

    def report(self, *, now_session_t: float | None, connected: bool, offset_s: float | None,
               drift_ppm: float | None, channel_count: int | None, units: tuple[str, ...] | None,
               problem: str | None = None, time_scale: float = 1.0) -> StreamHealth:
        age = None
        if now_session_t is not None and self.last_session_t is not None:
            age = max(0.0, (now_session_t - self.last_session_t) / time_scale)
        rate = self.measured_rate_hz()
        jit = self.jitter_s()
        return StreamHealth(
            name=self.name, expected_rate_hz=self.nominal_rate_hz, connected=connected,
            measured_rate_hz=None if rate is None else round(rate, 4), last_sample_age_s=age,
            dropouts=self.dropouts, clock_offset_s=offset_s, clock_drift_ppm=drift_ppm,
            jitter_ms=None if jit is None else round(jit * 1e3, 4), channel_count=channel_count, units=units,
            problem=problem)

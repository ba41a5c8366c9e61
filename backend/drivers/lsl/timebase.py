"""LSL time stamps onto the session clock, and the clock-offset line.

A device app stamps each sample with ``local_clock()`` of its own host (or lets LSL stamp it at push).  An inlet's
``time_correction()`` estimates the offset between the device host's clock and ours (liblsl probes the outlet
every few seconds and keeps the NTP-like estimate with the smallest round trip).  Single estimates jitter by the
probe's round trip, and two clocks drift apart by tens of ppm, so the offset is smoothed with a fitted line
``offset(t) = a + b (t - t_ref)`` over the recent estimates, as XDF importers do for recordings (pyxdf's clock
synchronisation fits a line to the ``(clock_time, clock_value)`` pairs of each stream; liblsl's ``proc_clocksync``
only adds the latest estimate).  ``b`` is the drift between the clocks.

Session time: the station notes LSL's clock at the session start (``Station.start(0)``, called right after the
runner's clock starts), so ``session_t = (device_t + offset(device_t) - t0) * time_scale``.  ``time_scale`` is 1
except in accelerated tests and benchmarks, where device and host both run their clocks that many times faster.
"""

from __future__ import annotations

from collections import deque


class OffsetLine:
    """Least-squares line through the last ``n`` clock-offset estimates ``(local time, offset)``."""

    def __init__(self, n: int = 30) -> None:
        self.points: deque[tuple[float, float]] = deque(maxlen=n)
        self.a = 0.0
        self.b = 0.0
        self.t_ref = 0.0

    def add(self, t_local: float, offset: float) -> None:
        if self.points and self.points[-1][1] == offset:
            return  # liblsl hands back its last estimate until it makes a new one
        self.points.append((t_local, offset))
        self._fit()

    def _fit(self) -> None:
        pts = self.points
        n = len(pts)
        t_ref = sum(p[0] for p in pts) / n
        mean_o = sum(p[1] for p in pts) / n
        self.t_ref = t_ref
        if n < 3:
            self.a, self.b = mean_o, 0.0
            return
        sxx = sum((p[0] - t_ref) ** 2 for p in pts)
        if sxx <= 1e-12:
            self.a, self.b = mean_o, 0.0
            return
        self.b = sum((p[0] - t_ref) * (p[1] - mean_o) for p in pts) / sxx
        self.a = mean_o

    @property
    def known(self) -> bool:
        return bool(self.points)

    def offset(self, t_local: float) -> float:
        return self.a + self.b * (t_local - self.t_ref)

    @property
    def drift_ppm(self) -> float | None:
        return self.b * 1e6 if len(self.points) >= 3 else None

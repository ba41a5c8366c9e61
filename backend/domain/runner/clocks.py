"""Clocks injected into the runner.

``RealClock`` sleeps to absolute deadlines (``time.sleep`` until shortly before, then a short spin on
``time.perf_counter``), so lateness does not accumulate; it runs in the runner's dedicated thread, never on the
asyncio loop (ARCHITECTURE.md: the event loop wakes ~1 ms late and is stalled by CPU-bound work).
``SimClock`` advances instantly: simulated time runs as fast as the computation allows.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """Session time in seconds since the clock was started."""

    realtime: bool

    def start(self) -> None: ...

    def now(self) -> float: ...

    def sleep_until(self, t_s: float) -> float:
        """Block until session time ``t_s``; return the lateness (s) of the wake-up (0 for SimClock)."""
        ...


class RealClock:
    """Wall-clock time from ``time.perf_counter`` with absolute-deadline sleeping.

    ``spin_s`` is the final stretch spent polling instead of sleeping; 0.2 ms keeps p99 lateness near 0.3 ms
    on a 2-core machine without a real-time kernel while costing a fraction of a core at 1 kHz.
    """

    realtime = True

    def __init__(self, spin_s: float = 0.0002) -> None:
        self.spin_s = spin_s
        self._t0 = 0.0

    def start(self) -> None:
        self._t0 = time.perf_counter()

    @property
    def t0_perf_s(self) -> float:
        """``time.perf_counter()`` (CLOCK_MONOTONIC, the same in every process) at session time 0."""
        return self._t0

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def sleep_until(self, t_s: float) -> float:
        deadline = self._t0 + t_s
        remaining = deadline - time.perf_counter()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while True:
            now = time.perf_counter()
            if now >= deadline:
                return now - deadline
            # yield the GIL briefly while spinning so the web threads keep running
            time.sleep(0)


class SimClock:
    """Simulated time: ``sleep_until`` jumps there at once."""

    realtime = False

    def __init__(self) -> None:
        self._t = 0.0

    def start(self) -> None:
        self._t = 0.0

    def now(self) -> float:
        return self._t

    def sleep_until(self, t_s: float) -> float:
        if t_s > self._t:
            self._t = t_s
        return 0.0

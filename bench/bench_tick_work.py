"""How long one control tick's own work takes (read, supervise, step, limit, write, buffer, flush, live frames), from
the tick's wake-up to its next sleep: a loop can only keep its deadlines if this stays well inside the period.

``device_check`` on the simulated bench station at 1 kHz in RealClock, in this process set up like a session process
(SCHED_FIFO 99 when allowed, GIL switch interval 0.5 ms) with a thread pickling every document as the session
process's sender does.

    .venv/bin/python -m bench.bench_tick_work --seconds 20
"""

from __future__ import annotations

import argparse
import os
import pickle
import queue
import sys
import threading
import time

from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import RealClock
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets


class TimedClock(RealClock):
    """RealClock that records the time from each wake-up to the next call of ``sleep_until``."""

    def __init__(self) -> None:
        super().__init__()
        self.work_s: list[float] = []
        self._woke: float | None = None

    def sleep_until(self, t_s: float) -> float:
        if self._woke is not None:
            self.work_s.append(time.perf_counter() - self._woke)
        late = super().sleep_until(t_s)
        self._woke = time.perf_counter()
        return late


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    a = ap.parse_args()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
        policy = "SCHED_FIFO 99"
    except (AttributeError, PermissionError, OSError):
        policy = "SCHED_OTHER"
    sys.setswitchinterval(0.0005)
    out: "queue.SimpleQueue[object]" = queue.SimpleQueue()

    def sender() -> None:
        while (doc := out.get()) is not None:
            pickle.dumps(doc, protocol=pickle.HIGHEST_PROTOCOL)

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    d = default_registry().get("device_check")
    clock = TimedClock()
    r = SessionRunner(session_id=1, definition=d,
                      params=d.parse_params({"tare_s": 0.5, "duration_s": a.seconds, "control_rate_hz": a.rate}),
                      station=presets.get("bench").make_station(1, {}), clock=clock, subscribers=[out.put])
    r.run_blocking()
    out.put(None)
    th.join(5)
    w = sorted(clock.work_s)
    n = len(w)
    period_ms = 1e3 / a.rate
    print(f"device_check at {a.rate:g} Hz for {a.seconds:g} s ({policy}), {n} ticks: work per tick "
          f"p50 {w[n // 2] * 1e3:.3f} ms, p99 {w[int(n * 0.99)] * 1e3:.3f} ms, p99.9 {w[int(n * 0.999)] * 1e3:.3f} ms, "
          f"max {w[-1] * 1e3:.3f} ms; over half a period: {sum(1 for x in w if x * 1e3 > period_ms / 2)}, "
          f"over a period: {sum(1 for x in w if x * 1e3 > period_ms)}")


if __name__ == "__main__":
    main()

"""The platform floor for wake-up lateness on this machine, with nothing else running: ``cyclictest`` (C,
SCHED_FIFO 99, mlockall, one thread per CPU) at 100 Hz and 1 kHz, and the same in a plain Python loop
(SCHED_FIFO, sleeping to absolute deadlines like ``RealClock``) to show what the interpreter adds.

    .venv/bin/python -m bench.bench_platform_floor --seconds 60
"""

from __future__ import annotations

import argparse
import json
import os
import time

from bench._platform_floor import Cyclictest, count_misses, steal_ticks


def python_loop(rate_hz: float, seconds: float, priority: int = 50) -> dict[str, object]:
    """A bare RealClock-style loop in this process at SCHED_FIFO ``priority`` (when allowed)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        policy = f"SCHED_FIFO {priority}"
    except (PermissionError, OSError):
        policy = "SCHED_OTHER"
    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    late = []
    steal0 = steal_ticks()
    t0 = time.perf_counter() + 0.01
    for k in range(n):
        target = t0 + k * period
        d = target - time.perf_counter()
        if d > 2e-4:
            time.sleep(d - 2e-4)
        while time.perf_counter() < target:
            pass
        late.append((time.perf_counter() - target) * 1e6)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    late = late[int(rate_hz):]
    missed, stalls = count_misses(late, period * 1e6)
    srt = sorted(late)
    return {"tool": f"python loop ({policy})", "rate_hz": rate_hz, "seconds": seconds,
            "steal_ms": (steal_ticks() - steal0) * 10.0, "p99_ms": round(srt[int(len(srt) * 0.99)] / 1000, 3),
            "max_ms": round(srt[-1] / 1000, 2), "missed": missed, "stalls": stalls}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", default="100,1000")
    args = ap.parse_args()
    rows = []
    for rate in [float(r) for r in args.rates.split(",")]:
        res = Cyclictest(rate, args.seconds).result()
        print(json.dumps(res.summary()), flush=True)
        for cpu, c in res.per_cpu.items():
            rows.append((f"cyclictest cpu{cpu}", rate, c["p99_ms"], c["max_ms"], c["missed"], c["stalls"],
                         res.steal_ms))
        py = python_loop(rate, args.seconds)
        print(json.dumps(py), flush=True)
        rows.append((py["tool"], rate, py["p99_ms"], py["max_ms"], py["missed"], py["stalls"], py["steal_ms"]))
    print("\nloop                        rate_hz  p99_ms  max_ms  missed  stalls  steal_ms")
    for name, rate, p99, mx, missed, stalls, steal in rows:
        print(f"{name:27s} {rate:7.0f}  {p99:6.3f}  {mx:6.2f}  {missed:6d}  {stalls:6d}  {steal:8.0f}")


if __name__ == "__main__":
    main()

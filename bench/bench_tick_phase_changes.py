"""One tick's own work through ``aba_gait``'s phase changes at 250 Hz (issue 12: no design or fit on the
loop).

A short trainer A-B-A (tare, A1, B, A2) on the simulated NDT station in RealClock, in this process set up like
a session process (SCHED_FIFO 99 when allowed, GIL switch interval 0.5 ms, a thread pickling every document as
the session process's sender does).  Work per tick is the time from the tick's wake-up to its next sleep; it
is reported over the whole session and over the ticks at the phase changes (the tick a phase starts at and the
``--around`` ticks before and after it: a phase held for an offloaded job ends some ticks after it was due):
there the gait detector's calibration, the force loop's design (A1 -> B), the
therapist's profile and the block analyses used to run in the loop.  For comparison, the force-loop design
(``design_force_loop`` and the two ropes' discrete loops) is also timed on its own: what the B start's tick
cost when it ran there.

Each tick's work is split into whose time it is: the simulated station's (its ``read`` and ``write`` calls,
timed one by one; of which the motion-capture rendering: a stride's start, its frames rendered as they fall
due, the next stride's random draws) and the runner's and protocol's (the rest).  On a real device ``read`` and
``write`` are a driver's I/O; in the simulator they also integrate the rope drives and render the walker, work
a real device does in its own hardware.  The target (below 1 ms at p99.9) applies to the whole tick.

    .venv/bin/python -m bench.bench_tick_phase_changes [--visit single|therapist_then_trainer] [--a-s 30]
"""

from __future__ import annotations

import argparse
import gc
import os
import pickle
import queue
import sys
import threading
import time
from typing import Any

from backend.domain.protocols.aba_gait import _build_force_loops
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import RealClock
from backend.domain.runner.documents import EventDoc
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets


class TimedClock(RealClock):
    """RealClock that records, per tick, its session time, the time from its wake-up to the next sleep, and
    the part of it spent in the station's ``read``/``write`` (and in its stride rendering), as
    :func:`time_station` accumulates them."""

    def __init__(self) -> None:
        super().__init__()
        self.ticks: list[tuple[float, float]] = []
        self.station_s: list[float] = []  # per tick, parallel to ``ticks``
        self.render_s: list[float] = []  # per tick: of the station's part, the mocap rendering
        self.stride_ticks: set[int] = set()  # the ticks that started a stride (index into ``ticks``)
        self.in_station = 0.0  # accumulated over the current tick
        self.in_render = 0.0
        self._woke: float | None = None
        self._t: float = 0.0

    def sleep_until(self, t_s: float) -> float:
        if self._woke is not None:
            self.ticks.append((self._t, time.perf_counter() - self._woke))
            self.station_s.append(self.in_station)
            self.render_s.append(self.in_render)
        self.in_station = 0.0
        self.in_render = 0.0
        late = super().sleep_until(t_s)
        self._woke = time.perf_counter()
        self._t = t_s
        return late


#: the NDT station's mocap rendering inside ``read``: a stride's start, one frame, one marker's draws ahead
RENDER_METHODS = ("_render_current", "_render_frame", "_draw_ahead")


def time_station(station: Any, clock: TimedClock) -> None:
    """Time ``station.read``/``station.write`` (and the NDT station's mocap rendering inside ``read``) on this
    instance, adding each call's duration to ``clock``'s current tick."""
    read, write = station.read, station.write

    def timed_read(t_s: float, period_s: float) -> Any:
        t0 = time.perf_counter()
        try:
            return read(t_s, period_s)
        finally:
            clock.in_station += time.perf_counter() - t0

    def timed_write(t_s: float, period_s: float, commands: Any) -> None:
        t0 = time.perf_counter()
        try:
            write(t_s, period_s, commands)
        finally:
            clock.in_station += time.perf_counter() - t0

    station.read, station.write = timed_read, timed_write
    for name in RENDER_METHODS:
        method = getattr(station, name, None)
        if method is not None:
            setattr(station, name, _timed_render(method, clock, name == "_render_current"))


def _timed_render(method: Any, clock: TimedClock, starts_stride: bool) -> Any:
    def timed(*args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return method(*args)
        finally:
            clock.in_render += time.perf_counter() - t0
            if starts_stride:
                clock.stride_ticks.add(len(clock.ticks))

    return timed


def _pct(w: list[float], q: float) -> float:
    return w[min(len(w) - 1, int(len(w) * q))] * 1e3


def _summary(w: list[float]) -> str:
    w = sorted(w)
    return (f"p50 {_pct(w, 0.5):.3f} ms, p99 {_pct(w, 0.99):.3f} ms, p99.9 {_pct(w, 0.999):.3f} ms, "
            f"max {w[-1] * 1e3:.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--visit", default="single", choices=["single", "therapist_then_trainer"])
    ap.add_argument("--a-s", type=float, default=30.0, help="A1, B and A2 durations (s, at least 20)")
    ap.add_argument("--around", type=int, default=25, help="ticks counted after each phase change")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-freeze", action="store_true",
                    help="skip gc.freeze() before the loop (the session process freezes what it built)")
    a = ap.parse_args()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
        policy = "SCHED_FIFO 99"
    except (AttributeError, PermissionError, OSError):
        policy = "SCHED_OTHER"
    sys.setswitchinterval(0.0005)

    # the design alone, as it ran in the B start's tick before (warm: the first call imports and caches)
    _build_force_loops("two_dof", 0.7, 250.0, {"left": 1.0, "right": 1.0})
    design_ms = []
    for i in range(20):
        t0 = time.perf_counter()
        _build_force_loops("two_dof", 0.6 + 0.01 * i, 250.0, {"left": 1.0, "right": 1.0})
        design_ms.append(time.perf_counter() - t0)

    out: "queue.SimpleQueue[object]" = queue.SimpleQueue()
    phase_starts: list[tuple[str, float]] = []

    def subscriber(doc: Any) -> None:
        if (isinstance(doc, EventDoc) and doc.kind == "phase" and doc.message.endswith("started")
                and doc.t_s is not None):
            phase_starts.append((doc.data["phase"], doc.t_s))
        out.put(doc)

    def sender() -> None:
        while (doc := out.get()) is not None:
            pickle.dumps(doc, protocol=pickle.HIGHEST_PROTOCOL)

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    pr = presets.get("ndt_patient_1")
    patient = {**pr.patient, "code": "ndt_patient_1"}
    d = default_registry().get("aba_gait")
    params = {"guide": "trainer", "visit": a.visit, "tare_s": 2.0, "a1_s": a.a_s, "b_s": a.a_s, "a2_s": a.a_s,
              "rest_s": 0.0, "rest_phase_s": 5.0, "loop_rate_hz": 250.0}
    clock = TimedClock()
    gc_pauses: list[tuple[float, int, float]] = []  # (session time, generation, s): the collector's pauses
    gc_start = [0.0]

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            gc_start[0] = time.perf_counter()
        else:
            gc_pauses.append((clock._t, info["generation"], time.perf_counter() - gc_start[0]))

    gc.callbacks.append(on_gc)
    station = pr.make_station(a.seed, patient)
    time_station(station, clock)
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(params),
                      station=station, clock=clock, patient=patient,
                      subscribers=[subscriber])
    if not a.no_freeze:  # as backend/services/process_runner.py does before its loop
        gc.collect()
        gc.freeze()
    r.run_blocking()
    gc.callbacks.remove(on_gc)
    out.put(None)
    th.join(5)
    period = r.period_s
    ticks = clock.ticks
    work = [w for _, w in ticks]
    index = {round(t / period): i for i, (t, _) in enumerate(ticks)}
    print(f"aba_gait ({a.visit}, A/B/A' {a.a_s:g} s) at {1 / period:g} Hz ({policy}): {r.state.value}, "
          f"{len(ticks)} ticks, {r.t_s:.1f} s")
    print(f"  every tick: {_summary(work)}; over half a period: {sum(1 for x in work if x > period / 2)}, "
          f"over a period: {sum(1 for x in work if x > period)}, over 1 ms: {sum(1 for x in work if x > 1e-3)}")
    st_s, rn_s = clock.station_s, clock.render_s
    print(f"    runner + protocol: {_summary([w - s for w, s in zip(work, st_s)])}")
    print(f"    station read + write: {_summary(st_s)}")
    print(f"    of the station's part, the mocap rendering: {_summary(rn_s)}")
    starts = sorted(i for i in clock.stride_ticks if i < len(ticks))
    if starts:
        print(f"    the {len(starts)} ticks that started a stride: whole tick {_summary([work[i] for i in starts])}; "
              f"station {_summary([st_s[i] for i in starts])}")
    near: list[float] = []
    for name, t in phase_starts:
        found = index.get(round(t / period))
        if found is None:
            continue
        i = found
        before = [w for _, w in ticks[max(0, i - a.around):i]]
        seg = [w for _, w in ticks[i:i + 1 + a.around]]
        near += before + seg
        print(f"  {name:6s} starts at {t:7.3f} s: its tick {seg[0] * 1e3:.3f} ms, max of the {a.around} before "
              f"{max(before or [0.0]) * 1e3:.3f} ms and after {max(seg[1:] or [0.0]) * 1e3:.3f} ms")
    if near:
        print(f"  ticks at the phase changes ({len(near)}): {_summary(near)}")
    slow = sorted(range(len(ticks)), key=lambda i: -ticks[i][1])[:8]
    print("  slowest ticks (whole / station / of it rendering): " + ", ".join(
        f"{ticks[i][1] * 1e3:.2f}/{st_s[i] * 1e3:.2f}/{rn_s[i] * 1e3:.2f} ms at {ticks[i][0]:.2f} s"
        for i in sorted(slow)))
    long_gc = [g for g in gc_pauses if g[2] > 1e-3]
    print(f"  garbage collections: {len(gc_pauses)}, over 1 ms: "
          + (", ".join(f"gen {g} {d * 1e3:.1f} ms at {t:.2f} s" for t, g, d in long_gc) or "none"))
    print(f"  load average at the end: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    design_ms.sort()
    print(f"  force-loop design alone (now off the loop): min {design_ms[0] * 1e3:.1f} ms, median "
          f"{design_ms[len(design_ms) // 2] * 1e3:.1f} ms, max {design_ms[-1] * 1e3:.1f} ms over 20")


if __name__ == "__main__":
    main()

"""Many stations at once (issue 19): N realtime device_check sessions at 200 Hz, each in its own session process
(as the service runs them), at the same time; then one alone, in the same run, for comparison.

Per session: wake-up lateness p50 / p99 / max, late ticks (later than one period) and stalls (the first of a run
of late ticks), how many stalls were its own (no platform probe stalled as long at the same time: the probe is a
bare Python loop at SCHED_FIFO 98 per CPU, ``bench/_platform_floor.py``, attributed as ``bench_loop_lateness``
does), and the CPU its process used while the loop ran (``/proc/<pid>/stat`` utime + stime, all its threads: loop,
pipe sender, command listener; per second of session time, start-up and results excluded).

The probes run from before the first Start until every session is done, and a stall outside their span is counted
``uncov`` (no probe watched then), never ``own``.  ``own_old`` is what this bench counted before, in the same run:
its probes stopped a fixed ``seconds + 6`` s after they started, while 8 session processes took 48-162 s to start
on the loaded machine (``start_s``: Start to the loop's session time 0), so every stall after the probes' end was
"own" (docs/realtime_loop.md, "Many sessions at once").  ``pickle_ms`` is the session's longest single pickle in
its pipe sender; the header gives the load average and the CPU time the hypervisor stole (``/proc/stat``).

With ``--trace`` it also records every CPU's context switches and timer expiries with ``perf`` while all the
loops run (``SilentCpuTrace``), and says how many of each session's stalls fell in a span in which a CPU recorded
no event at all: the CPU was not running (on this VM: the host had descheduled the vCPU).

    .venv/bin/python -m bench.bench_many_stations [--sessions 8] [--seconds 30] [--rate 200] [--live-fps 30] [--trace]
"""

from __future__ import annotations

import argparse
import os
import threading
import time

import backend  # noqa: F401  (first: the service's BLAS threading)
from bench._platform_floor import SilentCpuTrace, StallProbe, attribute_stalls, count_misses, steal_ticks
from bench._service import percentiles
from backend.services.process_runner import ProcessRunner

_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float | None:
    """utime + stime of process ``pid`` (s), None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            parts = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(parts[11]) + int(parts[12])) / _TICK


def _loop_cpu_pct(samples: list[tuple[float, float]]) -> float:
    """CPU of the session process while its loop ran (% of one core): from 2 s of session time on (the process's
    start, imports and station build excluded) to the last sample while running (the results excluded)."""
    inside = [(t, c) for t, c in samples if t >= 2.0]
    if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
        return float("nan")
    (t0, c0), (t1, c1) = inside[0], inside[-1]
    return 100.0 * (c1 - c0) / (t1 - t0)


def run(n: int, seconds: float, rate_hz: float, first_id: int, live_fps: float = 30.0,
        trace: bool = False) -> list[dict]:
    """``n`` sessions started together; per-session figures (the first second skipped: warm-up)."""
    spec0 = {"protocol": "device_check", "params": {"tare_s": 0.5, "duration_s": seconds, "control_rate_hz": rate_hz},
             "preset": "bench", "seed": 1, "patient": {}, "station": "bench", "modes": {}, "batch_s": 0.5,
             "live_fps": live_fps, "priority": 99}
    runners = [ProcessRunner({**spec0, "session_id": first_id + i, "seed": 1 + i}, []) for i in range(n)]
    probe = StallProbe(rate_hz)  # runs until every session is done (stalls() stops it)
    time.sleep(0.5)
    started = time.perf_counter()
    for r in runners:
        r.command("start")
    cpu: dict[int, list[tuple[float, float]]] = {r.session_id: [] for r in runners}
    stop = threading.Event()

    def sample_cpu() -> None:  # (session time, CPU time) of each session process while its loop runs
        while not stop.is_set():
            for r in runners:
                if r.child_pid is not None and r.state.value == "running":
                    c = _cpu_s(r.child_pid)
                    if c is not None:
                        cpu[r.session_id].append((r.t_s, c))
            time.sleep(0.2)

    th = threading.Thread(target=sample_cpu, daemon=True)
    th.start()
    tracer = None
    if trace:  # from the moment every loop runs (the start-up can take minutes: not traced)
        while not all(r.t_s > 1.0 or r.done for r in runners):
            time.sleep(0.05)
        tracer = SilentCpuTrace()
    for r in runners:
        r.wait(seconds + 600)
    stop.set()
    th.join(2)
    silent, traced = tracer.stop() if tracer is not None else ([], (0.0, 0.0))
    platform = probe.stalls()
    period_ms = 1000.0 / rate_hz
    out = []
    for r in runners:
        late_s = list(r.lateness_s[int(rate_hz):])
        late_ms = [x * 1e3 for x in late_s]
        st = percentiles(late_ms)
        missed, stalls = count_misses(late_ms, period_ms)
        att = attribute_stalls(late_s, r.clock_t0_perf_s or 0.0, 1.0 / rate_hz, int(rate_hz), platform,
                               coverage=probe.coverage)
        # what this bench counted before its probe watched the whole run: the probe ran a fixed seconds + 6 s,
        # and every stall after its end was "own"
        old_end = min(a for a, _ in probe.coverage) + seconds + 6.0 if probe.coverage else float("inf")
        att_old = attribute_stalls(late_s, r.clock_t0_perf_s or 0.0, 1.0 / rate_hz, int(rate_hz),
                                   [(a, b) for a, b in platform if a < old_end])
        # the trace's witness: stalls during which a CPU recorded no event at all (not running), and stalls traced
        att_cpu = attribute_stalls(late_s, r.clock_t0_perf_s or 0.0, 1.0 / rate_hz, int(rate_hz), silent,
                                   coverage=[traced])
        out.append({"session": r.session_id, "state": r.state.value, "p50_ms": st["p50"], "p99_ms": st["p99"],
                    "max_ms": st["max"], "late_ticks": missed, "stalls": stalls, "own": att["own"],
                    "uncovered": att["uncovered"], "own_old": att_old["own"], "own_stalls": att["own_stalls"][:3],
                    "cpu_off": att_cpu["shared_with_platform"], "traced": stalls - att_cpu["uncovered"],
                    "cpu_pct": _loop_cpu_pct(cpu[r.session_id]), "warm": r.warm_start, "fifo": r.realtime_priority,
                    # from Start to the loop's session time 0 (spawn, imports, station and run built)
                    "start_s": (r.clock_t0_perf_s or started) - started,
                    "max_pickle_ms": (r.transport_stats or {}).get("max_pickle_ms", float("nan"))})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--live-fps", type=float, default=30.0, help="live frames per second (0: none, nobody watches)")
    ap.add_argument("--trace", action="store_true",
                    help="perf-trace every CPU while the loops run: which stalls fell where a CPU was not running")
    a = ap.parse_args()
    print(f"load average at the start: {os.getloadavg()[0]:.1f}")
    for label, n, first in ((f"{a.sessions} at once", a.sessions, 1), ("one alone", 1, 100)):
        load0, steal0 = os.getloadavg()[0], steal_ticks()
        rows = run(n, a.seconds, a.rate, first, a.live_fps, a.trace)
        steal_ms = (steal_ticks() - steal0) * 1000.0 / _TICK
        print(f"\n{label}, device_check {a.rate:g} Hz, {a.seconds:g} s (load average {load0:.1f} at its start, "
              f"{os.getloadavg()[0]:.1f} at its end; CPU time stolen by the hypervisor meanwhile {steal_ms:.0f} ms)")
        print("session  p50_ms  p99_ms  max_ms  late  stalls  own  uncov  own_old  cpu_%  start_s  pickle_ms  fifo  "
              "state")
        for r in rows:
            print(f"{r['session']:7d}  {r['p50_ms']:6.3f}  {r['p99_ms']:6.3f}  {r['max_ms']:6.1f}  "
                  f"{r['late_ticks']:4d}  {r['stalls']:6d}  {r['own']:3d}  {r['uncovered']:5d}  {r['own_old']:7d}  "
                  f"{r['cpu_pct']:5.1f}  {r['start_s']:7.1f}  {r['max_pickle_ms']:9.2f}  {str(r['fifo']):5s} "
                  f"{r['state']}")
        if a.trace:
            print("  perf trace (every CPU, while all loops ran): stalls traced / of them while a CPU recorded no "
                  "event at all: " + ", ".join(f"{r['session']}: {r['traced']}/{r['cpu_off']}" for r in rows))
        for r in rows:
            if r["own_stalls"]:
                print(f"  session {r['session']} own stalls: {r['own_stalls']}")


if __name__ == "__main__":
    main()

"""LSL bridge: time to detect a lost stream, and eight emulated stations with eight sessions at once.

Every session runs in its own process at the real-time priority the service gives a session process
(``process_runner._try_realtime_priority``: SCHED_FIFO 99 for the loop, the GIL switch interval at 0.5 ms); the
station is built first, at ordinary priority, as there (its liblsl threads stay ordinary).  ``--no-rt`` runs
them at ordinary priority.  The device emulators run at ordinary priority unless ``--device-priority N``
(``chrt -f -a``: every thread of the emulator at SCHED_FIFO N).

``--runs N`` (default 5) realtime ``device_check`` sessions (bench kind, 100 Hz loop) over ``rehabloop
device-emulator``, three ways of losing the device:

* ``kill``: the emulator is killed (SIGKILL, a pulled plug) 1.5 s into the session; detection = the session time of
  the fault minus the session time of the kill (read by the killing thread);
* ``drop``: the emulator stops sending ``load_cells`` (``--drop``); detection = fault time minus the last
  ``load_cells`` sample's time;
* ``stall``: the whole device app freezes 2 s (``--stall``); as ``drop``, from the last sample of any stream.

``--eight``: eight emulators and eight sessions, each in its own process (``device_check`` 12 s at 200 Hz); one
emulator drops ``load_cells`` 6 s in.  Prints each session's loop lateness (p99, max, missed deadlines), the
faulted one's detection time, the spurious faults among the seven others, and the load average.

Each row also carries the station's watchdog figures (``backend/drivers/lsl/watchdog.py``): per stream the newest
sample's age at every read (p50 / p99 / max, ms: the healthy margin is its limit minus this) and how often a
verdict was held for a host stall or a late delivery.

    .venv/bin/python -m bench.bench_lsl_detection --runs 5
    .venv/bin/python -m bench.bench_lsl_detection --eight [--transport-ms 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.integration.lsl_helpers import (  # noqa: E402
    lsl_station,
    run_over_lsl,
    start_emulator,
    stop_emulators,
    wait_ready,
)

PARAMS = {"tare_s": 0.5, "duration_s": 8.0, "control_rate_hz": 100.0}
EIGHT_PARAMS = {"tare_s": 0.5, "duration_s": 12.0, "control_rate_hz": 200.0}


def _loadavg() -> float:
    return round(os.getloadavg()[0], 1)


def _session_child(name: str, q: Any, options: dict[str, Any], params: dict[str, Any], rt: bool,
                   way: str, kill_pid: int | None, barrier: Any = None) -> None:
    """One session in this process, as the service's session process runs it (``process_runner._child_main``)."""
    import gc

    from backend.services.process_runner import LOOP_PRIORITY, _try_realtime_priority

    out: dict[str, Any] = {"name": name}
    try:
        st = lsl_station("bench", name, **options)
    except Exception as exc:  # noqa: BLE001 - reported as the row
        q.put({**out, "state": "refused", "reason": str(exc)})
        return
    sys.setswitchinterval(0.0005)
    gc.collect()
    gc.freeze()
    if barrier is not None:
        barrier.wait(120)  # --barrier: every session's station is built before any starts
    out["realtime"] = _try_realtime_priority(LOOP_PRIORITY) if rt else False  # the loop thread inherits it
    killed: list[float] = []
    box: list[Any] = []

    def during() -> None:
        if kill_pid is not None:
            t = box[0].clock.now() if box else float("nan")
            os.kill(kill_pid, signal.SIGKILL)
            killed.append(t)

    import backend.domain.runner.runner as runner_mod

    orig = runner_mod.SessionRunner.__init__

    def keep(self: Any, *a: Any, **kw: Any) -> None:
        orig(self, *a, **kw)
        box.append(self)

    runner_mod.SessionRunner.__init__ = keep  # type: ignore[method-assign]
    try:
        runner, _ = run_over_lsl("device_check", st, params, timeout_s=60,
                                 during=during if kill_pid is not None else None, during_at_s=1.5)
    except BaseException as exc:  # reported as the row, then raised
        q.put({**out, "state": "error", "reason": repr(exc)})
        raise
    fault = runner.supervisor.fault
    rec = runner.record_data
    t_lost = None
    if way == "kill":
        t_lost = killed[0] if killed else None
    elif rec is not None and len(rec.stream("load_cells")):
        lost = ("load_cells", "mocap") if way == "stall" else ("load_cells",)
        t_lost = max(float(rec.stream(s).t_s[-1]) for s in lost if len(rec.stream(s)))
    res = runner.results_data or {}
    out.update({"state": runner.state.value, "fault": fault.code if fault else None, "reason": runner.reason,
                "detect_ms": round((fault.t_s - t_lost) * 1e3, 2) if fault and t_lost is not None else None,
                "limit_ms": {s: round(st.silence_limit_s(s) * 1e3, 1) for s in ("load_cells", "mocap")},
                "holds": st.watch.holds, "held_ms": round(st.watch.held_s * 1e3, 1),
                "age_at_read": st.watch.age_summary(), "loop_timing": res.get("loop_timing"),
                # the clock offset applied (same host: truly 0): the line's first estimate and its last
                "offset_ms": {r.name: [round(p[1] * 1e3, 2) for p in (r.offset.points[0], r.offset.points[-1])]
                              for r in st.readers if r.offset.points}})
    q.put(out)


def _spawn(name: str, q: Any, options: dict[str, Any], params: dict[str, Any], rt: bool, way: str,
           kill_pid: int | None = None, barrier: Any = None) -> Any:
    p = mp.get_context("spawn").Process(target=_session_child,
                                        args=(name, q, options, params, rt, way, kill_pid, barrier))
    p.start()
    return p


def _device_priority(proc: subprocess.Popen[str], priority: int | None) -> None:
    if priority:
        subprocess.run(["chrt", "-f", "-a", "-p", str(priority), str(proc.pid)], check=True,
                       stdout=subprocess.DEVNULL)


def one(way: str, options: dict[str, Any], rt: bool, device_priority: int | None) -> dict[str, Any]:
    flags = {"kill": (), "drop": ("--drop", "load_cells", "--fault-at", "1.5"),
             "stall": ("--stall", "2000", "--fault-at", "1.5")}[way]
    name, proc = start_emulator("bench", "bench", 5, *flags)
    try:
        wait_ready(proc)
        _device_priority(proc, device_priority)
        q = mp.get_context("spawn").Queue()
        load = _loadavg()
        p = _spawn(name, q, options, PARAMS, rt, way, proc.pid if way == "kill" else None)
        row = q.get(timeout=120)
        p.join()
        return {"way": way, "load": load, **row}
    finally:
        stop_emulators([proc], kill=True)


def eight(options: dict[str, Any], rt: bool, device_priority: int | None, barrier: bool = False) -> dict[str, Any]:
    started = [start_emulator("bench", "bench", 10 + i, *(("--drop", "load_cells", "--fault-at", "6") if i == 0
                                                           else ())) for i in range(8)]
    try:
        for _, p in started:
            wait_ready(p)
            _device_priority(p, device_priority)
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        load0 = _loadavg()
        bar = ctx.Barrier(len(started)) if barrier else None
        procs = [_spawn(name, q, options, EIGHT_PARAMS, rt, "drop", None, bar) for name, _ in started]
        out = [q.get(timeout=180) for _ in procs]
        for p in procs:
            p.join(30)
        load1 = _loadavg()
        dropped = started[0][0]
        for r in sorted(out, key=lambda r: r["name"]):
            print(json.dumps({"dropper": r["name"] == dropped, **r}), flush=True)
        healthy = [r for r in out if r["name"] != dropped]
        faulted = next(r for r in out if r["name"] == dropped)
        summary = {"eight": True, "spurious_faults": sum(r["state"] != "completed" for r in healthy),
                   "spurious_reasons": [r["reason"] for r in healthy if r["state"] != "completed"],
                   "dropper_state": faulted["state"], "dropper_detect_ms": faulted["detect_ms"],
                   "dropper_limit_ms": faulted["limit_ms"]["load_cells"],
                   "holds": [r.get("holds") for r in out], "barrier": barrier, "load_before": load0,
                   "load_after": load1}
        print(json.dumps(summary), flush=True)
        return summary
    finally:
        stop_emulators([p for _, p in started], kill=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--eight", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, help="--eight: how many times")
    ap.add_argument("--transport-ms", type=float, default=None, help="the stations' transport allowance")
    ap.add_argument("--no-rt", action="store_true", help="sessions at ordinary priority")
    ap.add_argument("--device-priority", type=int, default=None, help="emulators at SCHED_FIFO N (chrt -f -a)")
    ap.add_argument("--ways", default="kill,drop,stall")
    ap.add_argument("--barrier", action="store_true",
                    help="--eight: every session's station built before any session starts")
    args = ap.parse_args()
    options = {} if args.transport_ms is None else {"transport_ms": args.transport_ms}
    rt = not args.no_rt
    if args.eight:
        for _ in range(args.repeat):
            eight(options, rt, args.device_priority, args.barrier)
        return
    for way in args.ways.split(","):
        rows = [one(way, options, rt, args.device_priority) for _ in range(args.runs)]
        for r in rows:
            print(json.dumps(r), flush=True)
        ms = [r["detect_ms"] for r in rows if r.get("detect_ms") is not None]
        if ms:
            print(json.dumps({"way": way, "runs": len(rows), "faulted": len(ms),
                              "detect_ms_median": statistics.median(ms), "detect_ms_min": min(ms),
                              "detect_ms_max": max(ms), "limit_ms": rows[0].get("limit_ms")}), flush=True)


if __name__ == "__main__":
    main()

"""LSL bridge: time to detect a lost stream, and eight emulated stations with eight sessions at once.

``--runs N`` (default 5) realtime ``device_check`` sessions (bench kind, 100 Hz loop) over ``rehabloop
device-emulator``, three ways of losing the device:

* ``kill``: the emulator is killed (SIGKILL, a pulled plug) 1.5 s into the session; detection = the session time of
  the fault minus the session time of the kill (read by the killing thread);
* ``drop``: the emulator stops sending ``load_cells`` (``--drop``); detection = fault time minus the last
  ``load_cells`` sample's time;
* ``stall``: the whole device app freezes 2 s (``--stall``); as ``drop``, from the last sample of any stream.

``--eight``: eight emulators and eight sessions, each in its own process as the service runs them
(``device_check`` 12 s at 200 Hz); one emulator drops ``load_cells`` 6 s in.  Prints each session's loop lateness
(p99, max, missed deadlines) and the faulted one's detection time.

    .venv/bin/python bench/bench_lsl_detection.py --runs 5
    .venv/bin/python bench/bench_lsl_detection.py --eight [--transport-ms 50]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import threading
import time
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


def one(way: str) -> dict[str, Any]:
    flags = {"kill": (), "drop": ("--drop", "load_cells", "--fault-at", "1.5"),
             "stall": ("--stall", "2000", "--fault-at", "1.5")}[way]
    name, proc = start_emulator("bench", "bench", 5, *flags)
    try:
        wait_ready(proc)
        st = lsl_station("bench", name)
        killed: list[float] = []
        runner_box: list[Any] = []

        def kill() -> None:
            time.sleep(1.5)
            killed.append(runner_box[0].clock.now() if runner_box else float("nan"))
            proc.kill()

        if way == "kill":
            threading.Thread(target=kill, daemon=True).start()
        runner, _ = run_over_lsl("device_check", st, PARAMS, timeout_s=30,
                                 during=lambda: None, during_at_s=0.0) if way != "kill" else _run_kill(st, runner_box)
        fault = runner.supervisor.fault
        rec = runner.record_data
        if way == "kill":
            t_lost = killed[0]
        elif way == "drop":
            t_lost = float(rec.stream("load_cells").t_s[-1])
        else:
            t_lost = max(float(rec.stream(s).t_s[-1]) for s in ("load_cells", "mocap"))
        return {"way": way, "state": runner.state.value, "fault": fault.code if fault else None,
                "reason": runner.reason, "detect_ms": round((fault.t_s - t_lost) * 1e3, 2) if fault else None}
    finally:
        stop_emulators([proc], kill=True)


def _run_kill(st: Any, box: list[Any]) -> tuple[Any, list[Any]]:
    from backend.domain.protocols.registry import default_registry
    from backend.domain.runner.clocks import RealClock
    from backend.domain.runner.runner import SessionRunner

    d = default_registry().get("device_check")
    docs: list[Any] = []
    runner = SessionRunner(session_id=1, definition=d, params=d.parse_params(PARAMS), station=st, clock=RealClock(),
                           subscribers=[docs.append], live_fps=0)
    box.append(runner)
    runner.command("start")
    runner.wait(30)
    return runner, docs


def _eight_child(name: str, q: Any, transport_ms: float) -> None:
    from backend.domain.runner.runner import SessionRunner  # noqa: F401 - imported before the clock starts

    st = lsl_station("bench", name, transport_ms=transport_ms)
    runner, _ = run_over_lsl("device_check", st, {"tare_s": 0.5, "duration_s": 12.0, "control_rate_hz": 200.0},
                             timeout_s=60)
    res = runner.results_data or {}
    fault = runner.supervisor.fault
    rec = runner.record_data
    detect = None
    if fault is not None and rec is not None and len(rec.stream("load_cells")):
        detect = round((fault.t_s - float(rec.stream("load_cells").t_s[-1])) * 1e3, 2)
    q.put({"name": name, "state": runner.state.value, "reason": runner.reason, "detect_ms": detect,
           "loop_timing": res.get("loop_timing")})


def eight(transport_ms: float) -> None:
    started = [start_emulator("bench", "bench", 10 + i, *(("--drop", "load_cells", "--fault-at", "6") if i == 0
                                                           else ())) for i in range(8)]
    try:
        for _, p in started:
            wait_ready(p)
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        procs = [ctx.Process(target=_eight_child, args=(name, q, transport_ms)) for name, _ in started]
        for p in procs:
            p.start()
        out = [q.get(timeout=120) for _ in procs]
        for p in procs:
            p.join()
        for r in sorted(out, key=lambda r: r["name"]):
            print(json.dumps(r), flush=True)
    finally:
        stop_emulators([p for _, p in started], kill=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--eight", action="store_true")
    ap.add_argument("--transport-ms", type=float, default=50.0, help="the stations' transport allowance (--eight)")
    args = ap.parse_args()
    if args.eight:
        eight(args.transport_ms)
        return
    for way in ("kill", "drop", "stall"):
        rows = [one(way) for _ in range(args.runs)]
        for r in rows:
            print(json.dumps(r), flush=True)
        ms = [r["detect_ms"] for r in rows if r["detect_ms"] is not None]
        if ms:
            print(json.dumps({"way": way, "runs": len(rows), "faulted": len(ms),
                              "detect_ms_median": statistics.median(ms), "detect_ms_max": max(ms)}), flush=True)


if __name__ == "__main__":
    main()

"""Which real-time priority the session loop needs on this machine: the loop side by side with loops at the top
priorities that run none of RehabLoop's code.

For each loop priority (default 50, 90, 99): a 1 kHz ``device_check`` session for --seconds while 10 WebSocket
clients watch, the recorder writes and a CPU-bound thread runs in the web process; in the same minute cyclictest at
SCHED_FIFO 99, a bare Python probe loop at 98 and a bare C probe loop at 97 (``bench/c/stall_probe.c``, compiled
here with gcc) on each CPU.  Prints every stall longer than 8 ms of each, in session time, and the longest of each.

    .venv/bin/python -m bench.bench_priority --seconds 90
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench._platform_floor import _PROBE, Cyclictest, available
from bench._service import Service
from bench.bench_loop_lateness import burn, run_watchers

HERE = Path(__file__).resolve().parent


def compile_probe(tmp: Path) -> Path:
    exe = tmp / "stall_probe"
    subprocess.run([shutil.which("gcc") or "gcc", "-O2", "-o", str(exe), str(HERE / "c" / "stall_probe.c")],
                   check=True)
    return exe


def one(priority: int, seconds: float, c_probe: Path) -> dict[str, object]:
    rate = 1000.0
    svc = Service(realtime_priority=priority)
    try:
        sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": seconds, "control_rate_hz": rate})
        stop = threading.Event()
        run_watchers(f"ws://127.0.0.1:{svc.port}/api/v1/ws/sessions/{sid}?token={svc.token}", 10, stop, [0] * 10)
        threading.Thread(target=burn, args=(stop,), daemon=True).start()
        time.sleep(0.5)
        cyc = Cyclictest(rate, seconds + 3) if available() else None
        args = ["0.001", repr(seconds + 3), "0.0003"]
        py = {c: subprocess.Popen([sys.executable, "-c", _PROBE, str(c), *args], stdout=subprocess.PIPE, text=True)
              for c in (0, 1)}
        cp = {c: subprocess.Popen([str(c_probe), str(c), *args, "97"], stdout=subprocess.PIPE, text=True)
              for c in (0, 1)}
        svc.start(sid)
        r = svc.app.state.manager.runners[sid]
        r.wait(seconds + 30)
        stop.set()
        t0 = r.clock_t0_perf_s
        events: list[tuple[float, str, float]] = []
        for name, procs in (("python98", py), ("c97", cp)):
            for cpu, p in procs.items():
                for due, late in json.loads(p.communicate(timeout=seconds + 60)[0]):
                    if late > 0.008:
                        events.append((due - t0, f"{name}/cpu{cpu}", late * 1e3))
        prev = False
        for i, late in enumerate(r.lateness_s):
            if late > 0.008 and not prev:
                events.append((i / rate, f"loop{priority}", late * 1e3))
            prev = late > 0.001
        floor = cyc.result() if cyc else None
    finally:
        svc.close()
    events = _first_of_each_stall(sorted(events))
    longest: dict[str, float] = {}
    for _, src, late in events:
        key = src.split("/")[0]
        longest[key] = max(longest.get(key, 0.0), late)
    if floor:
        longest["cyclictest99"] = max(c["max_ms"] for c in floor.per_cpu.values())
    return {"loop_priority": priority, "seconds": seconds,
            "longest_ms": {k: round(v, 1) for k, v in longest.items()},
            "stalls_over_8ms": [(round(t, 3), src, round(late, 1)) for t, src, late in events]}


def _first_of_each_stall(events: list[tuple[float, str, float]]) -> list[tuple[float, str, float]]:
    """A probe lists every late wake-up while it catches up after a stall: keep the first of each run per source."""
    out = []
    ends: dict[str, float] = {}
    for t, src, late_ms in events:
        if t < ends.get(src, -1e9):
            continue
        ends[src] = t + late_ms / 1e3
        out.append((t, src, late_ms))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=90.0)
    ap.add_argument("--priorities", default="50,90,99")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        exe = compile_probe(Path(tmp))
        rows = [one(int(p), a.seconds, exe) for p in a.priorities.split(",")]
    for r in rows:
        print(json.dumps(r), flush=True)
    print("\nlongest stall (ms) in the same run, by loop priority:")
    for r in rows:
        longest = ", ".join(f"{k} {v}" for k, v in sorted(r["longest_ms"].items()))
        print(f"  loop at {r['loop_priority']:2d}: {longest}")


if __name__ == "__main__":
    main()

"""Loop lateness of the RealClock runner inside the running service.

For 100 Hz and 1 kHz: a realtime device_check session runs for --seconds while 10 WebSocket clients watch and the
recorder writes to SQLite; then the same with a CPU-bound pure-Python thread in the web process.  Prints lateness
p50/p99/max (ms) and the number of missed deadlines (lateness > one period).

During each run ``cyclictest`` (Debian rt-tests; see bench/_platform_floor.py) measures the platform's own floor
under the same conditions: a C loop at SCHED_FIFO 99 on each CPU.  The misses it sees come from the kernel and the
hypervisor and no program here can avoid them; the runner's misses are to be read against them.

    .venv/bin/python bench/bench_loop_lateness.py --seconds 60
"""

from __future__ import annotations

import argparse
import asyncio
import json
import threading
import time

import websockets

from bench._platform_floor import Cyclictest, StallProbe, attribute_stalls, available, count_misses
from bench._service import Service, percentiles


async def watch(url: str, stop: threading.Event, counts: list[int], i: int) -> None:
    async with websockets.connect(url, max_size=2**22) as ws:
        while not stop.is_set():
            try:
                await asyncio.wait_for(ws.recv(), 0.5)
                counts[i] += 1
            except asyncio.TimeoutError:
                pass


def run_watchers(url: str, n: int, stop: threading.Event, counts: list[int]) -> threading.Thread:
    def main() -> None:
        async def all_() -> None:
            await asyncio.gather(*(watch(url, stop, counts, i) for i in range(n)))

        asyncio.run(all_())

    th = threading.Thread(target=main, daemon=True)
    th.start()
    return th


def burn(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        for i in range(10000):
            x += i * i


def one(svc: Service, rate_hz: float, seconds: float, cpu_load: bool) -> dict:
    sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": seconds, "control_rate_hz": rate_hz})
    stop = threading.Event()
    counts = [0] * 10
    url = f"ws://127.0.0.1:{svc.port}/api/v1/ws/sessions/{sid}?token={svc.token}"
    watchers = run_watchers(url, 10, stop, counts)
    burner = threading.Thread(target=burn, args=(stop,), daemon=True) if cpu_load else None
    if burner:
        burner.start()
    time.sleep(0.5)
    floor = Cyclictest(rate_hz, seconds + 3.0) if available() else None
    probe = StallProbe(rate_hz, seconds + 3.0)
    svc.start(sid)
    runner = svc.app.state.manager.runners[sid]
    runner.wait(seconds + 30)
    stop.set()
    watchers.join(5)
    floor_res = floor.result() if floor else None
    platform_stalls = probe.stalls()
    late_ms = [x * 1000 for x in runner.lateness_s[int(rate_hz):]]  # skip the first second (warm-up)
    period_ms = 1000.0 / rate_hz
    stats = percentiles(late_ms)
    missed, stalls = count_misses(late_ms, period_ms)
    t0 = getattr(runner, "clock_t0_perf_s", None) or runner.clock.t0_perf_s
    attribution = attribute_stalls([x / 1000 for x in late_ms], t0, 1.0 / rate_hz, int(rate_hz), platform_stalls)
    return {"rate_hz": rate_hz, "cpu_load_thread": cpu_load, "seconds": seconds,
            "lateness_ms": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in stats.items()},
            # a stall makes several consecutive ticks late while the loop catches up: count the stalls too
            "missed_deadlines": missed, "stalls": stalls, "stall_attribution": attribution,
            "probe_stalls": len(platform_stalls), "transport": getattr(runner, "transport_stats", None),
            "platform_floor": floor_res.summary() if floor_res else "cyclictest not installed",
            "ws_frames_per_client": round(sum(counts) / len(counts)), "state": runner.state.value,
            "runner": type(runner).__name__, "realtime_priority": getattr(runner, "realtime_priority", None)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", default="100,1000")
    args = ap.parse_args()
    svc = Service()
    try:
        results = []
        for cpu in (False, True):
            for rate in [float(r) for r in args.rates.split(",")]:
                res = one(svc, rate, args.seconds, cpu)
                results.append(res)
                print(json.dumps(res), flush=True)
    finally:
        svc.close()
    print("\n'missed' = ticks later than one period (the runner runs every tick, catching up after a stall);")
    print("cyclictest skips the periods it overran, so compare stalls; 'own' = runner stalls during which no")
    print("probe loop (bare Python, FIFO 98, one per CPU) stalled too")
    print("\n                      RehabLoop runner                         | cyclictest, same run")
    print("rate_hz  cpu_thread  p50_ms  p99_ms  max_ms  missed  stalls  own | max_ms  stalls/cpu  steal_ms")
    for r in results:
        s = r["lateness_ms"]
        f = r["platform_floor"]
        cpus = list(f["per_cpu"].values()) if isinstance(f, dict) else []
        fl = (f"{max(c['max_ms'] for c in cpus):6.2f}  {'/'.join(str(c['stalls']) for c in cpus):>9s}  "
              f"{f['steal_ms']:8.0f}" if cpus else "   n/a")
        print(f"{r['rate_hz']:7.0f}  {str(r['cpu_load_thread']):10s}  {s['p50']:6.3f}  {s['p99']:6.3f}  "
              f"{s['max']:6.2f}  {r['missed_deadlines']:6d}  {r['stalls']:6d}  "
              f"{r['stall_attribution']['own']:3d} | {fl}")


if __name__ == "__main__":
    main()

"""Benchmark: a model fit during a real-time session does not stall the control loop.

A SET (thesis 4.3.11) with short phases runs in RealClock in a child process set up like a session process
(SCHED_FIFO 99, GIL switch interval 0.5 ms), with the orthosis sampled at 100 Hz and the loop at 100 Hz.  At the
end of the primary passive phase the passive force model is fitted (thesis 4.3.5-4.3.8) by ``ctx.offload`` in the
session's worker thread while the loop runs on.  Printed: how long the fit took, the loop's worst lateness while it
ran, and, for comparison, the same fit timed in the loop's thread (what a tick would have waited before).  Once on
a quiet machine, once with a CPU-bound ordinary process per core.

    .venv/bin/python -m bench.bench_offload
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from typing import Any

from bench._platform_floor import StallProbe, attribute_stalls

CTX = mp.get_context("spawn")


def burn() -> None:
    x = 0
    while True:
        x = (x + 1) % 1_000_003


def measure(seed: int, out: Any) -> None:
    from backend.domain.protocols.registry import default_registry
    from backend.domain.runner.clocks import RealClock
    from backend.domain.runner.documents import EventDoc
    from backend.domain.runner.runner import SessionRunner
    from backend.services.process_runner import _try_realtime_priority
    from sim_devices import presets
    from sim_devices.lokomat.presets import make_lokomat_station

    fifo = _try_realtime_priority()
    sys.setswitchinterval(0.0005)
    patient = dict(presets.get("lokomat_s1").patient)
    station = make_lokomat_station("lokomat_s1", seed, patient, sample_rate_hz=100.0)
    d = default_registry().get("set")
    rest_s, passive_s = 5.0, 60.0
    params = d.parse_params({"rest_s": rest_s, "passive_s": passive_s, "settle_s": 15.0, "active_s": 30.0,
                             "final_passive_s": 10.0, "control_rate_hz": 100.0})
    events: list[EventDoc] = []
    r = SessionRunner(session_id=1, definition=d, params=params, station=station, clock=RealClock(),
                      patient=patient, seed=seed, subscribers=[lambda doc: events.append(doc)
                                                               if isinstance(doc, EventDoc) else None])
    r.run_blocking()
    fit = next(e for e in events if e.kind == "setting" and "fit_wait_s" in e.data)
    wait_s = fit.data["fit_wait_s"]
    period = r.period_s
    due = rest_s + passive_s
    window = list(r.lateness_s[int(due / period): int((due + wait_s) / period) + 2])
    t0 = time.perf_counter()
    r.run.collector.calibrate()  # the same fit again, in this (the loop's) thread
    inline_s = time.perf_counter() - t0
    warmup_ticks = int(1.0 / period)  # the first second is not counted
    rest = list(r.lateness_s[warmup_ticks:])
    i_due = int(due / period)
    out.put({"t0_perf_s": r.clock.t0_perf_s, "period_s": period, "fit_window_first_tick": i_due,
             "fit_window_late_s": window, "state": r.state.value, "fifo": fifo,
             "passive_samples": len(r.run.collector.samples),
             "fit_wait_s": wait_s, "ticks_during_fit": len(window),
             "max_late_during_fit_ms": round(max(window) * 1e3, 2),
             "max_late_whole_session_ms": round(max(rest) * 1e3, 2),
             "missed_whole_session": sum(1 for x in rest if x > period),
             "same_fit_in_loop_thread_s": round(inline_s, 3), "skipped_ticks": warmup_ticks})


def one(seed: int, load: bool) -> dict[str, Any]:
    burners = [CTX.Process(target=burn, daemon=True) for _ in range(2)] if load else []
    for b in burners:
        b.start()
    try:
        probe = StallProbe(100.0, 130.0)
        q = CTX.Queue()
        p = CTX.Process(target=measure, args=(seed, q))
        p.start()
        res = q.get(timeout=600)
        p.join(30)
    finally:
        for b in burners:
            b.terminate()
    platform = probe.stalls()
    # was the worst tick during the fit a stall of the platform (a probe loop per CPU stalled as long)?
    attribution = attribute_stalls(res.pop("fit_window_late_s"), res.pop("t0_perf_s"), res["period_s"],
                                   res.pop("fit_window_first_tick"), platform)
    return {"cpu_burners": len(burners), **res, "fit_window_stalls": attribution}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rows = [one(a.seed, load) for load in (False, True)]
    for r in rows:
        print(json.dumps(r), flush=True)
    print("\n'own' = stalls during the fit that no probe loop (bare Python, FIFO 98, one per CPU) shared")
    print("burners  passive_samples  fit_s  ticks_during  max_late_ms  own  session_max_ms  missed  fit_in_loop_s")
    for r in rows:
        print(f"{r['cpu_burners']:7d}  {r['passive_samples']:15d}  {r['fit_wait_s']:5.2f}  "
              f"{r['ticks_during_fit']:12d}  "
              f"{r['max_late_during_fit_ms']:11.2f}  {r['fit_window_stalls']['own']:3d}  "
              f"{r['max_late_whole_session_ms']:14.2f}  {r['missed_whole_session']:6d}  "
              f"{r['same_fit_in_loop_thread_s']:13.3f}")


if __name__ == "__main__":
    main()

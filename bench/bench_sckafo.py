"""SCKAFO at 1 kHz (issue 17): ``.venv/bin/python bench/bench_sckafo.py [minutes]``.

1. The cost of one step of each knee controller as it runs (``sckafo_knee.make_controller``: I^alpha(PD) and
   PI^lambda with the order-6 Oustaloup filter, the same with Grunwald-Letnikov, 300 samples, and the integer
   PID), and of the decision law for both legs on a fixed gait estimate: best of 5 runs, microseconds per step,
   against the 1000 us of a 1 kHz period.
2. A fast (SimClock) ``sckafo_walk`` session of about ``minutes`` (default 10) minutes of walking: the
   protocol's phases scaled to it, CPU and wall time, and the real-time factor.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.domain.control.sckafo_knee import DecisionKneeLaw, ReferenceBounds, make_controller
from backend.domain.protocols.sckafo_walk import SckafoWalk, SckafoWalkParams, design_controllers
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets

N = 20000


def best_us(fn: Callable[[int], Any]) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for i in range(N):
            fn(i)
        best = min(best, (time.perf_counter() - t0) / N)
    return best * 1e6


def main(minutes: float) -> None:
    designs = design_controllers(3.58, 0.01, 100.0, 40.0, 0.68)
    print("controller step at 1 kHz (us per step, best of 5; budget 1000 us):")
    for kind in ("i_alpha_pd", "pi_lambda", "pid"):
        for method in (("oustaloup", "gl") if kind != "pid" else ("-",)):
            c = make_controller(kind, designs[kind], 12.0, method if method != "-" else "oustaloup")  # type: ignore[arg-type]
            print(f"  {kind:11s} {method:9s} {best_us(lambda i, c=c: c.step(0.5, 0.001 * (i % 97))):7.2f}")
    g = {"part": 6.0, "fault": 0.0, "calibrated": 1.0, "part_elapsed_s": 0.05, "part_expected_s": 0.25,
         "stance_right": 0.0, "stance_left": 1.0, "loaded_right": 0.0, "loaded_left": 1.0,
         "knee_right_deg": 20.0, "knee_left_deg": 5.0}
    law = DecisionKneeLaw(lambda: g, "i_alpha_pd", designs["i_alpha_pd"], ReferenceBounds())
    print(f"  decision law, both legs (I^alpha(PD) Oustaloup): {best_us(lambda i: law.step(i * 1e-3)):7.2f}")
    walk_s = minutes * 60.0 / 3.0
    params = SckafoWalkParams(walk_s=min(600.0, walk_s), rest_s=5.0)
    pr = presets.get("sckafo_asia_d")
    runner = SessionRunner(session_id=1, definition=SckafoWalk(), params=params,
                           station=pr.make_station(1, dict(pr.patient)), clock=SimClock(), subscribers=[],
                           live_fps=0, seed=1, patient=dict(pr.patient))
    c0, w0 = time.process_time(), time.perf_counter()
    runner.run_blocking()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    res = runner.results_data or {}
    sim_s = sum(p.duration_s or 0.0 for p in SckafoWalk().phases(params))
    print(f"session: {sim_s:.0f} s simulated ({3 * params.walk_s:.0f} s walking, 1 kHz), state "
          f"{runner.state.value}: CPU {cpu:.1f} s, wall {wall:.1f} s, {sim_s / wall:.1f}x real time")
    print("  knee RMSE (deg):", {k: v["knee_rmse_deg"] for k, v in res.get("controllers", {}).items()},
          "phase detection:", res.get("phase_detection", {}).get("accuracy"),
          res.get("phase_detection", {}).get("latency_ms"), "ms")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)

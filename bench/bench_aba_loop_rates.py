"""aba_gait's outcome and force tracking at the force loop's rates (250, 500, 1000 Hz), seeds 1-5.

A loop rate is the researcher's choice (``loop_rate_hz``, 200-1000 Hz); the physics and the outcome must not depend
on it.  Printed per seed and rate: Asym_SP per phase (NDT paper Table II), the force tracking RMSE per rope over
the trainer's B, and how long the force governor had to hold a rope's command back.  This is how the conditional
integration latch of the state-space controller was found: at 500 Hz the rope loops stuck at +cap (RMSE 4.5-9 lb,
governor engaged for 260-610 s of the 360 s B and A2), at 250 Hz they tracked to 0.4-0.9 lb
(``backend/domain/control/statespace.py``, anti-windup "clamp").

    .venv/bin/python -m bench.bench_aba_loop_rates [--rates 250 500 1000] [--seeds 5]
"""

from __future__ import annotations

import argparse
import os
import time

from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices.presets import get


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", type=float, nargs="*", default=[250.0, 500.0, 1000.0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--preset", default="ndt_patient_1")
    a = ap.parse_args()
    d = default_registry().get("aba_gait")
    print(f"aba_gait 12 min (trainer) on {a.preset}; load average {os.getloadavg()[0]:.1f}")
    for rate in a.rates:
        for seed in range(1, a.seeds + 1):
            patient = {"paretic_side": "left", "code": "bench"}
            station = get(a.preset).make_station(seed, patient)
            r = SessionRunner(session_id=1, definition=d, params=d.parse_params({"loop_rate_hz": rate}),
                              station=station, clock=SimClock(), patient=patient, live_fps=0, seed=seed)
            c0 = time.process_time()
            r.run_blocking()
            res = r.results_data or {}
            if r.state.value != "completed":
                print(f"{rate:6g} Hz seed {seed}: {r.state.value}: {r.reason}", flush=True)
                continue
            ph, f = res["phases"], res["force_tracking_rmse_lb"]
            held = sum(v["engaged_s"] for v in res["force_governor"].values())
            print(f"{rate:6g} Hz seed {seed}: Asym_SP A1 {ph['A1']['asym_sp_pct']['mean']:.1f} B "
                  f"{ph['B']['asym_sp_pct']['mean']:.1f} A2 {ph['A2']['asym_sp_pct']['mean']:.1f} %; force RMSE "
                  f"left {f['left']:.2f} right {f['right']:.2f} lb; governor engaged {held:.1f} s; "
                  f"{time.process_time() - c0:.1f} s CPU", flush=True)


if __name__ == "__main__":
    main()

"""Does the V-slope detector find the VO2 simulator's gas-exchange threshold? (issue 18)

Runs the ``iet`` protocol (rest 30 s, passive 120 s, the default 10-minute ramp, final passive 10 s) under
SimClock on each ``lokomat_vo2`` preset for a few seeds and prints, per session, the simulator's true
gas-exchange threshold (``sim_truth``: the VO2 of walking at the threshold work rate, where the bicarbonate
buffering of lactate starts, sim_devices/vo2/kinetics.py), the detector's V-slope VO2 and the ventilatory
equivalents' VO2, and their errors; then the mean, SD and worst absolute error.

    .venv/bin/python -m bench.bench_ventilatory_threshold [vo2_sa,vo2_sb,...] [1,2,3]
"""

from __future__ import annotations

import sys
import time
from typing import Any

from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices.vo2.presets import PATIENT_RECORDS, make_vo2_station

PARAMS: dict[str, Any] = {"rest_s": 30.0, "passive_s": 120.0, "final_passive_s": 10.0}


def one(preset: str, seed: int) -> dict[str, Any]:
    """The IET's results of one seeded session on ``preset``."""
    d = default_registry().get("iet")
    patient = dict(PATIENT_RECORDS[preset])
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(dict(PARAMS)),
                      station=make_vo2_station(preset, seed, patient), clock=SimClock(), patient=patient,
                      seed=seed, subscribers=[], live_fps=1.0)
    r.run_blocking()
    out: dict[str, Any] = r.results_data or {}
    return out


def main() -> None:
    presets = sys.argv[1].split(",") if len(sys.argv) > 1 else list(PATIENT_RECORDS)
    seeds = [int(s) for s in sys.argv[2].split(",")] if len(sys.argv) > 2 else [1, 2, 3]
    print(f"{'preset':8} {'seed':>4} {'truth':>7} {'V-slope':>8} {'err %':>6} {'equiv':>7} {'err %':>6} "
          f"{'conf':>8} {'W at VT':>7}  reason")
    errs: list[float] = []
    eq_errs: list[float] = []
    t0 = time.perf_counter()
    for p in presets:
        for s in seeds:
            res = one(p, s)
            vt = res.get("ventilatory_threshold") or {}
            truth = (res.get("simulator_truth") or {}).get("gas_exchange_threshold_vo2_ml_min")
            x = vt.get("vo2_ml_min")
            eq = (vt.get("equivalents") or {}).get("vo2_ml_min")
            e = None if x is None or not truth else 100.0 * (x - truth) / truth
            ee = None if eq is None or not truth else 100.0 * (eq - truth) / truth
            if e is not None:
                errs.append(e)
            if ee is not None:
                eq_errs.append(ee)

            def f(v: float | None, w: int, d: int = 0) -> str:
                return f"{v:{w}.{d}f}" if v is not None else f"{'-':>{w}}"

            print(f"{p:8} {s:4d} {f(truth, 7)} {f(x, 8)} {f(e, 6, 1)} {f(eq, 7)} {f(ee, 6, 1)} "
                  f"{str(vt.get('confidence')):>8} {f(vt.get('work_rate_w'), 7, 1)}  {vt.get('reason') or ''}")
    for name, v in (("V-slope", errs), ("equivalents", eq_errs)):
        if v:
            m = sum(v) / len(v)
            sd = (sum((x - m) ** 2 for x in v) / max(1, len(v) - 1)) ** 0.5
            print(f"{name}: n {len(v)}, error mean {m:+.1f} %, SD {sd:.1f} %, worst |error| "
                  f"{max(abs(x) for x in v):.1f} %")
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

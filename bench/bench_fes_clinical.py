"""A 20-minute FES-cycling clinical session (thesis Fig. 3.12) in fast simulated time: wall time and the results.

The plan of ``fes_cadence`` with ``session=clinical`` on the virtual child ``fes_child_sci_a``: rest 60 s,
passive (motor only) 120 s, "0 W" (stimulation sustains the motion) 120 s, active against the trainer 840 s,
cool-down 60 s, cadence reference 20 rpm, the RST of eq. 3.1.  Prints the wall and CPU time (the machine is
shared: CPU time is the steadier figure), the simulated time, and the results the thesis's figure shows: the
motor-voltage trend over the active phase (the fatigue indicator), the rider's torque per phase, the tracking
RMSE per phase and the time in saturation.

    .venv/bin/python -m bench.bench_fes_clinical [--seed 1] [--preset fes_child_sci_a]
"""

from __future__ import annotations

import argparse
import time

from backend.domain.protocols.fes_cadence import FesCadence, FesCadenceParams
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--preset", default="fes_child_sci_a")
    args = ap.parse_args()
    preset = presets.get(args.preset)
    params = FesCadenceParams(session="clinical", level_rpm=20.0, active_trainer_level=2.0, rest_s=60.0,
                              passive_s=120.0, zero_watt_s=120.0, active_s=840.0, cooldown_s=60.0)
    definition = FesCadence()
    patient = dict(preset.patient)
    definition.check_patient(params, patient)
    station = preset.make_station(args.seed, patient)
    runner = SessionRunner(session_id=1, definition=definition, params=params, station=station, clock=SimClock(),
                           subscribers=[], live_fps=0, seed=args.seed, patient=patient)
    t0, c0 = time.perf_counter(), time.process_time()
    runner.run_blocking()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    res = runner.results_data or {}
    print(f"fes_cadence clinical on {args.preset} seed {args.seed}: {runner.state.value}, "
          f"{runner.t_s:.0f} s simulated in {wall:.1f} s wall, {cpu:.1f} s CPU "
          f"({1000 * wall / max(runner.t_s, 1e-9):.1f} ms wall per simulated second)")
    print(f"  motor-voltage trend over the active phase: {res.get('voltage_trend_active_v_per_min')} V/min")
    print(f"  rider torque by phase (N m): {res.get('rider_torque_nm_by_phase')}")
    segs = res.get("segments", [])
    print("  tracking RMSE by phase (rpm): " + ", ".join(f"{s['phase']} {s['rmse_rpm']}" for s in segs))
    sat = res.get("saturation") or {}
    print(f"  time in saturation: {sat.get('time_s')} s ({len(sat.get('episodes', []))} episodes)")
    dose = res.get("stimulation_dose") or {}
    print("  stimulation charge (mC): " + ", ".join(f"{k} {v['charge_uc'] / 1000:.1f}" for k, v in dose.items()))
    truth = (res.get("simulator_truth") or {}).get("rider") or {}
    print(f"  (simulator truth) fitness at the end: {truth.get('fitness')}, spasms: {truth.get('spasms')}")


if __name__ == "__main__":
    main()

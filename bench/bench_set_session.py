"""Benchmark: a whole SET (thesis 4.3.11: rest 2 min, passive 4, active 10 at 40 % of the maximum, passive 4)
in
fast simulated time, through the real runner.

Two ways: the runner alone (no storage), and ``rehabloop simulate`` (session manager, recorder writing every
sample, event and the results to SQLite).  Prints wall time, simulated seconds per wall second, and the
session's
main results (estimates against the simulator's truth).

    .venv/bin/python -m bench.bench_set_session [--preset lokomat_s1] [--seed 1] [--rate 5] [--feedback
    corrected]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from backend.core.settings import Settings
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from backend.services.simulate import simulate_session
from sim_devices import presets
from sim_devices.lokomat.presets import SUBJECTS, make_lokomat_station


def summary(res: dict[str, Any]) -> None:
    pm, tr = res["passive_model"], res["tracking"]
    print(
        f"  passive model {pm['type']} order {pm['order']}, fit {pm['fit_pct']:.1f} %, offset "
        f"{res['passive_calibration']['offset_w']:.2f} W"
    )
    print(
        f"  target {res['target_w']:.2f} W ({res['step_fraction']:.0%} of {res['max_work_rate_w']} W), displayed "
        f"'{tr['estimate']}' estimate: mean {tr['mean_w']:.2f} W, RMSE {tr['rmse_w']:.2f} W, within +-10 % "
        f"{tr['within_10pct_fraction']:.2f}"
    )
    st = res.get("simulator_truth")
    if st:
        emt = st["estimate_minus_truth"]
        print(
            f"  simulator truth: {st['active_mean_true_w']:.2f} W active; estimate - truth: thesis "
            f"{emt['thesis']['mean_w']:+.2f} W, corrected {emt['corrected']['mean_w']:+.2f} W"
        )
    sec = res["secondary_passive"]
    print(
        f"  secondary passive (estimate {'shown' if sec['estimate_visible'] else 'hidden'}): displayed "
        f"{sec['offset_w']} W, thesis estimate {sec['thesis_estimate_mean_w']} W"
        + (f", true {st['secondary_passive_true_mean_w']} W" if st else "")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="lokomat_s1", choices=sorted(SUBJECTS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rate", type=float, default=5.0, help="orthosis sample rate (Hz), runner-only run")
    ap.add_argument("--feedback", default="corrected", choices=("corrected", "thesis"))
    a = ap.parse_args()
    params = {"feedback_estimate": a.feedback}
    d = default_registry().get("set")
    patient = dict(presets.get(a.preset).patient)
    st = make_lokomat_station(a.preset, a.seed, patient, sample_rate_hz=a.rate)
    r = SessionRunner(
        session_id=1,
        definition=d,
        params=d.parse_params(params),
        station=st,
        clock=SimClock(),
        patient=patient,
        seed=a.seed,
    )
    t0 = time.perf_counter()
    r.run_blocking()
    wall = time.perf_counter() - t0
    print(
        f"SET {a.preset} seed {a.seed}, orthosis at {a.rate:g} Hz, runner only: {r.t_s:.0f} s simulated in "
        f"{wall:.2f} s wall = {r.t_s / wall:.0f} simulated s per wall s ({r.state.value})"
    )
    summary(r.results_data or {})
    with tempfile.TemporaryDirectory() as tmp:
        s = Settings(database_url=f"sqlite:///{Path(tmp) / 'set.db'}", var_dir=Path(tmp), viser_enabled=False)
        out = simulate_session(s, "set", preset=a.preset, params=params, seed=a.seed)
        print(
            f"rehabloop simulate set --preset {a.preset} (5 Hz, recorded to SQLite): {out['simulated_s']:.0f} s "
            f"simulated in {out['wall_s']:.2f} s wall = {out['simulated_s'] / out['wall_s']:.0f} simulated s per "
            f"wall s ({out['state']})"
        )


if __name__ == "__main__":
    main()

"""A full 12-minute aba_gait session (3-6-3 min, trainer) in fast simulated time: wall time, and where it goes.

    .venv/bin/python -m bench.bench_aba_session
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from backend.core.settings import Settings
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from backend.services.simulate import simulate_session
from sim_devices.presets import get


def main() -> None:
    d = default_registry().get("aba_gait")
    for rate in (250.0, 500.0):
        patient = {"paretic_side": "left", "code": "bench"}
        station = get("ndt_patient_1").make_station(1, patient)
        # live_fps 0: nobody watches, as in `rehabloop simulate` (no live frame is made)
        r = SessionRunner(session_id=1, definition=d, params=d.parse_params({"loop_rate_hz": rate}),
                          station=station, clock=SimClock(), patient=patient, live_fps=0)
        t0, c0 = time.perf_counter(), time.process_time()
        r.run_blocking()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        ph = r.results_data["phases"]
        print(f"aba_gait 12 min (trainer, {rate:g} Hz loop), runner only: {wall:.2f} s wall "
              f"({r.t_s / wall:.0f} x real time), {cpu:.2f} s CPU ({r.t_s / cpu:.0f} x); load average "
              f"{os.getloadavg()[0]:.1f}; Asym_SP A1 {ph['A1']['asym_sp_pct']['mean']:.1f} -> "
              f"B {ph['B']['asym_sp_pct']['mean']:.1f} -> A2 {ph['A2']['asym_sp_pct']['mean']:.1f} %")
    with tempfile.TemporaryDirectory() as tmp:
        s = Settings(database_url=f"sqlite:///{Path(tmp) / 'a.db'}", var_dir=Path(tmp), viser_enabled=False)
        c0 = time.process_time()
        res = simulate_session(s, "aba_gait", preset="ndt_patient_1", params={"guide": "trainer"}, seed=1)
        cpu = time.process_time() - c0  # (with the migration and the database set-up before the run)
        print(f"rehabloop simulate aba_gait (12 min, recorded to SQLite): {res['wall_s']:.2f} s wall "
              f"({res['simulated_s'] / res['wall_s']:.0f} x real time), {cpu:.2f} s CPU; target <= 4.8 s; "
              f"force RMSE {res['results']['force_tracking_rmse_lb']}")


if __name__ == "__main__":
    main()

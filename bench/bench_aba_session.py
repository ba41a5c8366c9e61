"""A full 12-minute aba_gait session (3-6-3 min, trainer) in fast simulated time: wall time, and where it goes.

    .venv/bin/python -m bench.bench_aba_session
"""

from __future__ import annotations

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
        r = SessionRunner(session_id=1, definition=d, params=d.parse_params({"loop_rate_hz": rate}),
                          station=station, clock=SimClock(), patient=patient)
        t0 = time.perf_counter()
        r.run_blocking()
        wall = time.perf_counter() - t0
        ph = r.results_data["phases"]
        print(f"aba_gait 12 min (trainer, {rate:g} Hz loop), runner only: {wall:.2f} s wall "
              f"({r.t_s / wall:.0f} x real time); Asym_SP A1 {ph['A1']['asym_sp_pct']['mean']:.1f} -> "
              f"B {ph['B']['asym_sp_pct']['mean']:.1f} -> A2 {ph['A2']['asym_sp_pct']['mean']:.1f} %")
    with tempfile.TemporaryDirectory() as tmp:
        s = Settings(database_url=f"sqlite:///{Path(tmp) / 'a.db'}", var_dir=Path(tmp), viser_enabled=False)
        res = simulate_session(s, "aba_gait", preset="ndt_patient_1", params={"guide": "trainer"}, seed=1)
        print(f"rehabloop simulate aba_gait (12 min, recorded to SQLite): {res['wall_s']:.2f} s wall; "
              f"force RMSE {res['results']['force_tracking_rmse_lb']}")


if __name__ == "__main__":
    main()

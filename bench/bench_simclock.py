"""SimClock speed: simulated seconds per wall second for device_check (no database, and through the service's
session manager with the recorder writing to SQLite), and the simulated NDT station's own step cost at 1 kHz
(one simulated minute of walking with a rope pulling; formerly a timed unit test).

    .venv/bin/python -m bench.bench_simclock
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
from sim_devices.bench_station.station import BenchStation
from sim_devices.presets import get as preset


def main() -> None:
    d = default_registry().get("device_check")
    for rate in (200.0, 1000.0):
        params = d.parse_params({"tare_s": 2, "duration_s": 300, "control_rate_hz": rate})
        r = SessionRunner(session_id=1, definition=d, params=params, station=BenchStation(1), clock=SimClock())
        t0 = time.perf_counter()
        r.run_blocking()
        wall = time.perf_counter() - t0
        print(f"device_check {r.t_s:.0f} s simulated at {rate:g} Hz loop, no storage: {wall:.2f} s wall = "
              f"{r.t_s / wall:.0f} x real time")
    st = preset("ndt_patient_1").make_station(5, {})
    st.start(0.0)
    period = 1e-3
    t0 = time.perf_counter()
    for k in range(1, 60_001):
        st.read(k * period, period)
        st.write(k * period, period, {"left_motor_rate_khz": 1.0, "right_motor_rate_khz": 0.0})
    wall = time.perf_counter() - t0
    print(f"NDT station (ndt_patient_1) read + write at 1 kHz, 60 s simulated: {wall:.2f} s wall = "
          f"{60.0 / wall:.0f} x real time ({wall / 60e3 * 1e6:.1f} us a tick)")
    with tempfile.TemporaryDirectory() as tmp:
        s = Settings(database_url=f"sqlite:///{Path(tmp) / 's.db'}", var_dir=Path(tmp), viser_enabled=False)
        res = simulate_session(s, "device_check", params={"tare_s": 2, "duration_s": 300}, seed=1)
        print(f"rehabloop simulate device_check (302 s, recorded to SQLite): {res['wall_s']:.2f} s wall = "
              f"{res['simulated_s'] / res['wall_s']:.0f} x real time")


if __name__ == "__main__":
    main()

"""Virtual SCKAFO walkers (incomplete SCI, ASIA C/D, on crutches): body mass, speed and knee weakness.

* ``sckafo_asia_d``: 70 kg, cycle 1.9 s, weakness 0.8 (the walker's defaults);
* ``sckafo_asia_c_heavy``: 90 kg, slower (2.4 s), weakness 0.95, more variable (cv 8 %);
* ``sckafo_light_fast``: 55 kg, 1.5 s, weakness 0.6;
* ``sckafo_sensor_fault``: the default walker whose right heel sensor (PS1) dies 20 s into the session.
"""

from __future__ import annotations

from typing import Any

from sim_devices.presets import Preset, register
from sim_devices.sckafo.station import STATION_KIND, SckafoStation
from sim_devices.sckafo.walker import WalkerParams

PROTOCOLS = ("sckafo_walk",)


def _make(cycle_s: float, weakness: float, cv: float, default_mass: float, fault_at_s: float | None = None) -> Any:
    def make(seed: int, patient: dict[str, Any]) -> SckafoStation:
        mass = float(patient.get("body_mass_kg") or default_mass)
        st = SckafoStation(seed, WalkerParams(body_mass_kg=mass, cycle_s=cycle_s, cycle_cv=cv, weakness=weakness))
        if fault_at_s is not None:
            st.inject_sensor_fault(fault_at_s, "right", 1, "dead")
        return st
    return make


for _id, _title, _args, _mass in (
        ("sckafo_asia_d", "SCKAFO walker, ASIA D, 70 kg, cycle 1.9 s", (1.9, 0.8, 0.05), 70.0),
        ("sckafo_asia_c_heavy", "SCKAFO walker, ASIA C, 90 kg, cycle 2.4 s, very weak knee", (2.4, 0.95, 0.08), 90.0),
        ("sckafo_light_fast", "SCKAFO walker, ASIA D, 55 kg, cycle 1.5 s", (1.5, 0.6, 0.05), 55.0)):
    register(Preset(_id, _title, PROTOCOLS, STATION_KIND, _make(*_args, _mass), patient={"body_mass_kg": _mass}))
register(Preset("sckafo_sensor_fault", "SCKAFO walker whose right heel sensor dies at 20 s", PROTOCOLS, STATION_KIND,
                _make(1.9, 0.8, 0.05, 70.0, fault_at_s=20.0), patient={"body_mass_kg": 70.0}))

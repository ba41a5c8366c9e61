"""Virtual riders of the paediatric FES trike (thesis chapter 3): the empty trike and children with SCI.

* ``fes_trike_empty``: no rider, the set-up of the thesis's identification and first control tests (3.3.1:
  "the initial control tests were undertaken with no subject in the apparatus").
* ``fes_trike_pushes``: the empty trike pushed by hand at 20 s and 40 s (the disturbance test of Fig. 3.11).
* ``fes_child_sci_a``: a child of about 10 years with a complete thoracic SCI, moderate spasticity, the nominal
  child of ``sim_devices/fes_trike/rider.py`` drawn from the seed.
* ``fes_child_sci_b``: a smaller, weaker child (strength x0.7) with marked spasticity (x3 spasm rates).

The model sources are in ``rider.py``'s docstring (Riener & Fuhr 1998; Riener & Quintern 1997; Riener & Edrich
1999; Gfoehler & Lugner 2000; Bellman et al. 2016).  The stimulation limits are the protocols'
safety parameters (the patient record has no field for them).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from sim_devices.fes_trike.rider import RiderParams, draw_rider
from sim_devices.fes_trike.station import STATION_KIND, FesTrikeStation
from sim_devices.presets import Preset, register

PROTOCOLS = ("fes_identification", "fes_cadence")


def _child(seed: int, strength: float, spasticity: float, mass_kg: float) -> RiderParams:
    base = RiderParams()
    base = dataclasses.replace(base, body_mass_kg=mass_kg,
                               max_moment_nm={m: (v[0] * strength, v[1] * strength)
                                              for m, v in base.max_moment_nm.items()})
    return draw_rider(np.random.default_rng(seed + 101), base, spasticity=spasticity)


def _station(rider: str | None) -> Any:
    def make(seed: int, patient: dict[str, Any]) -> FesTrikeStation:
        if rider is None:
            return FesTrikeStation(seed)
        if rider == "a":
            return FesTrikeStation(seed, rider=_child(seed, 1.0, 1.0, float(patient.get("body_mass_kg", 30.0))))
        return FesTrikeStation(seed, rider=_child(seed, 0.7, 3.0, float(patient.get("body_mass_kg", 24.0))))
    return make


def _pushed(seed: int, patient: dict[str, Any]) -> FesTrikeStation:
    st = FesTrikeStation(seed)
    for t0 in (20.0, 40.0):
        st.push(t0, 0.5, 4.0)
    return st


register(Preset(
    id="fes_trike_empty", title="FES trike, no rider (identification set-up)", protocols=PROTOCOLS,
    station=STATION_KIND, make_station=_station(None),
    description="The empty paediatric trike with its magnetic trainer at level 1 and the hub motor.",
))
register(Preset(
    id="fes_trike_pushes", title="FES trike, no rider, pushed by hand at 20 s and 40 s (Fig. 3.11)",
    protocols=("fes_cadence",), station=STATION_KIND, make_station=_pushed,
    description="The empty trike; an accelerating torque of 4 N m for 0.5 s is applied at the crank at 20 s and "
                "40 s of the session (thesis 3.4.3's disturbance test).",
))
register(Preset(
    id="fes_child_sci_a", title="Child with SCI on the FES trike (moderate spasticity)", protocols=PROTOCOLS,
    station=STATION_KIND, make_station=_station("a"),
    description="About 10 years, 30 kg, complete thoracic SCI; FES of quadriceps, hamstrings, gluteals.",
    patient={"body_mass_kg": 30.0},
))
register(Preset(
    id="fes_child_sci_b", title="Child with SCI on the FES trike (weaker, marked spasticity)", protocols=PROTOCOLS,
    station=STATION_KIND, make_station=_station("b"),
    description="About 8 years, 24 kg; muscles 30 % weaker, spasms three times as frequent.",
    patient={"body_mass_kg": 24.0},
))

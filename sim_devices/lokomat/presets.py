"""Virtual Lokomat subjects ``lokomat_s1..s3`` from thesis Table 4.1 (incomplete SCI, ASIA C/C/D).

From Table 4.1: sex, age, body mass, body-weight support (BWS), lesion level, ASIA grade.  Chosen here
(the thesis does not report them; plausible values, documented): body height, the maximal work rate in
the thesis's measure (eq. 4.32), its left/right split, spasticity, postural variability and the
volitional-controller constants.  The thesis reports that S3 was relatively weaker and showed more
spasticity (so lower passive fits and worse tracking, section 4.5), which S3's constants reflect.

Each ``make_station(seed, patient)`` builds a new session: the seed draws a new strap fitting (so a
passive model from another seed fits worse, Table 4.2) and new noise.  ``patient["body_mass_kg"]``, if
given, replaces the table's mass; the subject's *true* maximal work rate stays the preset's (the
protocol measures it; a ``max_work_rate_w`` stored on the patient is a measurement, not the truth).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from sim_devices.lokomat.station import LokomatStation
from sim_devices.lokomat.subject import SubjectParams
from sim_devices.presets import Preset, register

PROTOCOLS = ("max_effort", "set", "iet", "device_check")

#: the patient record a simulation creates for each virtual patient: Table 4.1's mass and the maximal work rate
#: our ``max_effort`` measures on the preset (seed 1, the default rectification-corrected estimate at 5 Hz), as if
#: it came from the thesis's familiarisation session (4.3.11), so that ``set``/``iet`` run on their own.  It is a
#: measurement: the subject's true maximum stays the preset's (35, 40, 18 W), which the estimate reads low.
PATIENT_RECORDS: dict[str, dict[str, Any]] = {
    "lokomat_s1": {"body_mass_kg": 102.0, "max_work_rate_w": 29.0},
    "lokomat_s2": {"body_mass_kg": 112.0, "max_work_rate_w": 31.0},
    "lokomat_s3": {"body_mass_kg": 70.0, "max_work_rate_w": 15.0},
}

#: Table 4.1 (age, sex, mass, BWS, lesion, ASIA) and our chosen constants
SUBJECTS: dict[str, dict[str, Any]] = {
    "lokomat_s1": {
        "table_4_1": {"age_yr": 41, "sex": "m", "mass_kg": 102, "bws_kg": 40, "lesion": "T6", "asia": "C"},
        "params": SubjectParams(
            body_mass_kg=102.0,
            height_m=1.80,
            bws_kg=40.0,
            max_work_rate_w=35.0,
            left_strength_fraction=0.55,
            spasm_rate_per_min=0.4,
            spasm_torque_nm=6.0,
            gain_error=0.1,
            perception_gain=0.9,
        ),
    },
    "lokomat_s2": {
        "table_4_1": {"age_yr": 32, "sex": "m", "mass_kg": 112, "bws_kg": 45, "lesion": "T11/12", "asia": "C"},
        "params": SubjectParams(
            body_mass_kg=112.0,
            height_m=1.84,
            bws_kg=45.0,
            max_work_rate_w=40.0,
            left_strength_fraction=0.48,
            spasm_rate_per_min=0.3,
            spasm_torque_nm=6.0,
            gain_error=-0.1,
            perception_gain=1.1,
            reaction_delay_s=0.5,
        ),
    },
    "lokomat_s3": {
        "table_4_1": {"age_yr": 42, "sex": "f", "mass_kg": 70, "bws_kg": 35, "lesion": "T9", "asia": "D"},
        "params": SubjectParams(
            body_mass_kg=70.0,
            height_m=1.66,
            bws_kg=35.0,
            max_work_rate_w=18.0,
            left_strength_fraction=0.6,
            spasm_rate_per_min=2.0,
            spasm_torque_nm=9.0,
            posture_noise_nm=2.0,
            posture_share_sd=0.18,
            effort_noise_sd=0.08,
            dead_band_fraction=0.08,
            gain_error=0.25,
            reaction_delay_s=0.8,
            perception_gain=0.8,
        ),
    },
}


def subject_params(preset_id: str, patient: dict[str, Any] | None = None) -> SubjectParams:
    """The preset's subject, with the patient record's body mass if it has one."""
    p = SUBJECTS[preset_id]["params"]
    if patient and patient.get("body_mass_kg"):
        p = dataclasses.replace(p, body_mass_kg=float(patient["body_mass_kg"]))
    return p


def make_lokomat_station(
    preset_id: str, seed: int, patient: dict[str, Any] | None = None, **station_options: Any
) -> LokomatStation:
    """Build a preset's station; ``station_options`` go to :class:`LokomatStation` (e.g. ``sample_rate_hz``)."""
    t = SUBJECTS[preset_id]["table_4_1"]
    title = f"Lokomat, subject {preset_id[-2:].upper()} ({t['sex']}, {t['age_yr']} y, {t['lesion']} ASIA {t['asia']})"
    return LokomatStation(subject_params(preset_id, patient), seed, title=title, **station_options)


def _factory(preset_id: str) -> Callable[[int, dict[str, Any]], LokomatStation]:
    def make_station(seed: int, patient: dict[str, Any]) -> LokomatStation:
        return make_lokomat_station(preset_id, seed, patient)

    return make_station


for _pid, _s in SUBJECTS.items():
    _t = _s["table_4_1"]
    register(
        Preset(
            id=_pid,
            title=f"Lokomat subject {_pid[-2:].upper()} (thesis Table 4.1)",
            protocols=PROTOCOLS,
            station="lokomat",
            make_station=_factory(_pid),
            patient=dict(PATIENT_RECORDS[_pid]),
            description=(
                f"{_t['sex']}, {_t['age_yr']} y, {_t['mass_kg']} kg, BWS {_t['bws_kg']} kg, lesion {_t['lesion']}, "
                f"ASIA {_t['asia']}; true maximal work rate {_s['params'].max_work_rate_w:g} W (chosen)"
            ),
        )
    )

"""NDT virtual patients: ``ndt_patient_1`` and ``ndt_patient_2``, matching NDT paper Table II's A columns.

Table II gives, per patient, the mean (SD) over gait cycles of Asym_SP and Asym_SL before treatment (A_th, the
first A phase of the visit): Patient I 41 (6) % and -25 (15) %, Patient II 6 (29) % and -11 (10) %.  Those are
*measured* values (event detection included); the walkers' true per-cycle asymmetry is set so that what our
analysis measures on the simulated markers matches them (tests/unit/sim/test_ndt_walker.py checks it over seeds):
the paretic heel strike of a long, flat-footed swing is detected ~35 ms early and its toe off ~30 ms late by the
coordinate method (as in a lab), which shortens the measured paretic swing, so the true Asym_SP mean is set a
few points higher, and the detection noise adds to the SD.

Not in the paper, chosen: paretic side (I: left, II: right; a patient record's ``paretic_side`` overrides it),
belt speed and cadence (slow post-stroke treadmill walking with body-weight support), the pull response.
"""

from __future__ import annotations

from typing import Any

from sim_devices.ndt.station import NdtStation, NdtStationParams
from sim_devices.ndt.therapist import TherapistParams
from sim_devices.ndt.walker import WalkerParams
from sim_devices.presets import Preset, register

PATIENT_1 = NdtStationParams(
    walker=WalkerParams(
        paretic_side="left", belt_speed_m_s=0.35, cadence_steps_min=70.0,
        asym_sp_mean_pct=44.0, asym_sp_sd_pct=5.5, asym_sl_mean_pct=-23.0, asym_sl_sd_pct=15.0,
        swing_non_paretic_frac=0.28,
    ),
    therapist=TherapistParams(peak_lb=7.5),
)
PATIENT_2 = NdtStationParams(
    walker=WalkerParams(
        paretic_side="right", belt_speed_m_s=0.45, cadence_steps_min=80.0,
        asym_sp_mean_pct=6.5, asym_sp_sd_pct=33.0, asym_sl_mean_pct=-10.5, asym_sl_sd_pct=9.5,
        swing_non_paretic_frac=0.30, paretic_heel_strike_pitch_deg=9.0,
    ),
    therapist=TherapistParams(peak_lb=7.0),
)

#: Table II, A_th columns (the measured targets)
TABLE_II_A = {
    "ndt_patient_1": {"asym_sp_pct": (41.0, 6.0), "asym_sl_pct": (-25.0, 15.0)},
    "ndt_patient_2": {"asym_sp_pct": (6.0, 29.0), "asym_sl_pct": (-11.0, 10.0)},
}


def make_ndt_station(seed: int, patient: dict[str, Any] | None, base: NdtStationParams) -> NdtStation:
    """A seeded station for one session; the patient record's ``paretic_side`` (if set) wins over the preset's."""
    params = base.model_copy(deep=True)
    side = (patient or {}).get("paretic_side")
    if side in ("left", "right"):
        params.walker.paretic_side = side
    return NdtStation(seed, params)


register(
    Preset(
        id="ndt_patient_1",
        title="NDT Patient I (Table II): swing asymmetry 41 %, step-length asymmetry -25 %",
        protocols=("aba_gait", "device_check"),
        station="ndt",
        make_station=lambda seed, patient: make_ndt_station(seed, patient, PATIENT_1),
        patient={"paretic_side": "left", "rope_force_limit_lb": 15.0},
        description="Hemiparetic walker on a BWS treadmill, left paretic, 70 steps/min at 0.35 m/s; "
        "two rope drives around G0, DPM-3 load cells, VZ4000 markers (Helen Hayes).",
    )
)
register(
    Preset(
        id="ndt_patient_2",
        title="NDT Patient II (Table II): swing asymmetry 6 % (SD 29), step-length asymmetry -11 %",
        protocols=("aba_gait", "device_check"),
        station="ndt",
        make_station=lambda seed, patient: make_ndt_station(seed, patient, PATIENT_2),
        patient={"paretic_side": "right", "rope_force_limit_lb": 15.0},
        description="Hemiparetic walker with very variable swing times, right paretic, 80 steps/min at "
        "0.45 m/s; same trainer hardware as Patient I.",
    )
)

"""Virtual subjects ``vo2_sa`` .. ``vo2_se`` (thesis Table 5.1) for the VO2 identification and control.

Each preset's station is a :class:`~sim_devices.composite.CompositeStation` named ``lokomat_vo2`` of two
parts, in this order: the gait-orthosis part (the subject who walks and follows the displayed work-rate
target) and the :class:`~sim_devices.vo2.gas_analyser.GasAnalyserStation`, whose subject metabolises the
orthosis subject's *actual* active work rate (read from that part's ground truth each period, never from its
estimate) and walks when the orthosis walks (``gait_speed_m_s`` above 0.05 m/s).

The orthosis part is the Lokomat simulator, ``sim_devices.lokomat.station.LokomatStation``, when that module
is importable (checked with ``importlib`` when a station is built), with an able-bodied subject made from
Table 5.1 (mass, height, BWS) and our choices below; otherwise the stand-in
:class:`~sim_devices.vo2.work_rate_follower.WorkRateFollowerStation`, which has the same actuators
(``gait_speed_m_s``, ``target_work_rate_w``, ``estimate_work_rate_w``, ``estimate_visible``) and
``show_target``, but streams a work-rate estimate instead of orthosis forces and angles.

Which work rate drives VO2: the Lokomat's truth ``active_work_rate_w``, the thesis's measure (eq. 4.32 applied
to the subject's true segment powers, filtered like the estimate).  The VO2 gain of thesis eq. 5.2 is per W of
that measure (the subject followed a reference in it), so the gain carries over without conversion.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from backend.domain.devices.base import Station
from sim_devices.composite import CompositeStation
from sim_devices.presets import Preset, register
from sim_devices.vo2.gas_analyser import GasAnalyserStation
from sim_devices.vo2.subjects import SUBJECTS, VirtualSubject, draw_subject
from sim_devices.vo2.work_rate_follower import WorkRateFollowerStation

STATION_KIND = "lokomat_vo2"
#: ``iet`` too: an incremental test with the gas analyser gives the ventilatory threshold (issue 18)
PROTOCOLS = ("vo2_identification", "vo2_control", "max_effort", "device_check", "iet")
#: the patient record a simulation creates: Table 5.1's mass, the maximal work rate our ``max_effort`` measures
#: on the preset (seed 1, rectification-corrected estimate at 5 Hz; thesis 5.3.6: the first, familiarisation
#: session determined it) and the VO2 peak of the subject (as from an earlier exercise test) for the suspender.
#: Measurements, not the truth: the subjects' true maxima are 120, 115, 120, 85, 110 W.
PATIENT_RECORDS: dict[str, dict[str, Any]] = {
    "vo2_sa": {"body_mass_kg": 72.0, "max_work_rate_w": 98.0, "vo2_peak_ml_min": 3456.0},
    "vo2_sb": {"body_mass_kg": 72.0, "max_work_rate_w": 92.0, "vo2_peak_ml_min": 3312.0},
    "vo2_sc": {"body_mass_kg": 98.0, "max_work_rate_w": 99.0, "vo2_peak_ml_min": 4116.0},
    "vo2_sd": {"body_mass_kg": 62.0, "max_work_rate_w": 68.0, "vo2_peak_ml_min": 2480.0},
    "vo2_se": {"body_mass_kg": 71.0, "max_work_rate_w": 88.0, "vo2_peak_ml_min": 3550.0},
}
LOKOMAT_MODULES = ("sim_devices.lokomat.station", "sim_devices.lokomat.subject")
WALKING_SPEED_M_S = 0.05


def lokomat_classes() -> tuple[type, type] | None:
    """``(LokomatStation, SubjectParams)`` if the Lokomat simulator is there, else ``None``."""
    try:
        station_mod = importlib.import_module(LOKOMAT_MODULES[0])
        subject_mod = importlib.import_module(LOKOMAT_MODULES[1])
    except ModuleNotFoundError as exc:
        if exc.name is not None and any(m.startswith(exc.name) for m in LOKOMAT_MODULES):
            return None
        raise
    station_cls = getattr(station_mod, "LokomatStation", None)
    params_cls = getattr(subject_mod, "SubjectParams", None)
    if station_cls is None or params_cls is None:
        return None
    return station_cls, params_cls


def able_bodied_lokomat_params(params_cls: type, subject: VirtualSubject, rng: np.random.Generator) -> Any:
    """An able-bodied Lokomat subject for Table 5.1 (our choices, stated).

    No spasticity; symmetric strength; quick and fairly accurate volitional tracking ("the greater
    neurological control and physical strength of these subjects ... closer following of reference work rate
    signals", thesis 5.3.2): reaction 0.4 s, gain error drawn with SD 5 %, dead band 3 %; critical power at 70
    % of the maximum, so the protocols' 25-50 % is sustainable (and below the VO2 slow-component threshold of
    62 %). Fields the installed ``SubjectParams`` does not have are left out.
    """
    wanted = {
        "body_mass_kg": float(subject.body_mass_kg),
        "height_m": subject.height_cm / 100.0,
        "bws_kg": float(subject.bws_kg),
        "max_work_rate_w": float(subject.max_work_rate_w),
        "left_strength_fraction": 0.5,
        "critical_power_fraction": 0.7,
        "reaction_delay_s": 0.4,
        "gain_error": float(0.05 * rng.standard_normal()),
        "dead_band_fraction": 0.03,
        "effort_noise_sd": 0.03,
        "spasm_rate_per_min": 0.0,
        "posture_noise_nm": 1.0,
    }
    fields = {f.name for f in dataclasses.fields(params_cls)}
    return params_cls(**{k: v for k, v in wanted.items() if k in fields})


def _truth_sources(station: Any) -> tuple[Callable[[float], float], Callable[[float], bool]]:
    """Work rate and walking from the orthosis station's ``truth()``, read once per time ``t_s``."""
    cache: dict[str, Any] = {"t": None, "truth": {}}

    def truth(t_s: float) -> dict[str, Any]:
        if cache["t"] != t_s:
            cache["t"], cache["truth"] = t_s, station.truth()
        return cache["truth"]

    def work_rate(t_s: float) -> float:
        return float(truth(t_s).get("active_work_rate_w", 0.0))

    def walking(t_s: float) -> bool:
        return float(truth(t_s).get("gait_speed_m_s", 0.0)) > WALKING_SPEED_M_S

    return work_rate, walking


def orthosis_part(
    seed: int, subject: VirtualSubject, *, use_lokomat: bool | None = None
) -> tuple[Station, Callable[[float], float], Callable[[float], bool]]:
    """The orthosis part and the two sources the gas analyser reads (actual work rate, walking)."""
    classes = lokomat_classes() if use_lokomat in (None, True) else None
    if use_lokomat and classes is None:
        raise RuntimeError("the Lokomat simulator (sim_devices.lokomat.station) is not available")
    if classes is not None:
        station_cls, params_cls = classes
        params = able_bodied_lokomat_params(params_cls, subject, np.random.default_rng([seed, 1]))
        station = station_cls(params, seed, title=f"Lokomat (simulated), {subject.title}")
        wr, walking = _truth_sources(station)
        return station, wr, walking
    follower = WorkRateFollowerStation(seed, subject.max_work_rate_w)
    return follower, follower.actual_work_rate_w, lambda t_s: follower.walking


def make_vo2_station(
    subject_id: str, seed: int, patient: dict[str, Any] | None = None, *, use_lokomat: bool | None = None
) -> CompositeStation:
    """A seeded session's station for one of the Table 5.1 subjects (see the module docstring)."""
    patient = dict(patient or {})
    ss = np.random.SeedSequence(seed)
    s_subject, s_orthosis, s_gas = (int(s.generate_state(1)[0]) for s in ss.spawn(3))
    subject = draw_subject(SUBJECTS[subject_id], np.random.default_rng(s_subject), patient=patient)
    part, work_rate, walking = orthosis_part(s_orthosis, subject, use_lokomat=use_lokomat)
    gas = GasAnalyserStation(subject, s_gas, work_rate, walking)
    return CompositeStation(STATION_KIND, f"Gait orthosis with gas analyser: {subject.title}", [part, gas])


def _station_maker(subject_id: str) -> Callable[[int, dict[str, Any]], Station]:
    """``make_station`` for one subject (a closure per subject, not a lambda with a default argument)."""

    def make(seed: int, patient: dict[str, Any]) -> Station:
        return make_vo2_station(subject_id, seed, patient)

    return make


def _register() -> None:
    for sid, subject in SUBJECTS.items():
        register(
            Preset(
                id=sid,
                title=subject.title,
                protocols=PROTOCOLS,
                station=STATION_KIND,
                make_station=_station_maker(sid),
                description=subject.description,
                patient=dict(PATIENT_RECORDS[sid]),
            )
        )


_register()

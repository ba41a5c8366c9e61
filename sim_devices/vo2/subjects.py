"""The five able-bodied subjects of thesis Table 5.1 as virtual subjects for the VO2 experiments.

Table 5.1 gives sex, mass, body-weight support (BWS) and height; everything else is ours and stated here:

- resting VO2: 3.5 ml/kg/min (1 MET) times mass;
- passive walking in the orthosis: ``1.5 ml/min per kg`` of body mass (moving the limbs, posture) plus
  ``4 ml/min per kg`` of *unsupported* mass (mass - BWS, the weight the legs still carry); S_A: 108 + 88 =
  196 ml/min, i.e. passive walking at 6.2 ml/kg/min, in the range reported for guided Lokomat walking;
- phase-II gain: S_A's 5.80 ml/min per W is thesis eq. 5.2's static gain 0.0806 ml/kg/min/W times 72 kg (units
  inferred in ``kinetics.py``); the others within +-10 %, since "for exercise below the anaerobic threshold,
  the steady state gain ... should be approximately constant across subjects" (thesis 5.2.3, [119]); S_C and
  S_E a little lower, which gives them larger vector margins under S_A's controller, as thesis 5.4.3 reports;
- phase-II kinetics: S_A's time constant 140 s, transport delay 10 s and a 20 % phase-I share for changes of
  work rate were calibrated so that S_A's 20 s-averaged response has the shape of eq. 5.2: a first-order model
  with one sample of delay fitted to its step response gives the pole 0.86 and b = 0.0113 ml/kg/min/W, and
  arx111 is the best of Table 5.2's structures with k = 1 (as in the thesis, k = 1 beats k = 2).  A longer
  phase-II delay (15-20 s, usual after rest-to-exercise transitions in cycling) would make k = 2 win, unlike
  Table 5.2.  See ``tests/unit/sim/test_vo2_kinetics.py``.  The others vary around S_A ("approximately 200 s
  to reach a steady state" for S_A, S_C and S_E, thesis 5.5);
- maximal work rate in the orthosis (W): our choice (not in the thesis); a heavy-domain threshold at 62 % of
  it, above which a slow component appears; the protocols' 25-50 % of the maximum stays below it, as in the
  thesis;
- gas-exchange threshold: the same 62 % of the maximum (the heavy domain starts at the lactate threshold); above
  it VCO2 gains 0.30-0.45 ml/min per ml/min of VO2 (``vco2_buffer_slope``, the V-slope's S2 - S1; below it the
  local slope S1 is 0.9-1.0).  Our choice inside what V-slope plots of healthy subjects show (S1 near 1, S2
  clearly steeper: Beaver, Wasserman & Whipp 1986, J Appl Physiol 60:2020; they call a break only above 0.1);
- VO2 peak (ml/kg/min): 40-50, usual for young able-bodied students; age 22-27, HR max = 208 - 0.7 age
  (Tanaka);
- noise: most of it is a slow physiological disturbance (``drift_sd_ml_min``, correlation time 150 s, close to
  the ``d(t)/A`` of the ARX structure, eq. 2.3) with white breath noise on top; S_C's is larger (Table 5.2:
  its fits are lower); S_B and S_D have hyperventilation episodes while walking, more frequent as the session
  goes on ("greater levels of discomfort during ambulation", thesis 5.5), which make their fits mostly
  negative, as in 5.4.1.  The levels were set so that a thesis-like identification (PRBS 25-50 % of the
  maximum with holds of 40-200 s, 20 s averaging, 2000 s, half for estimation, half for validation) gives
  median arx111 fits near Table 5.2 and, for S_A, an identified model near eq. 5.2 (measured values in
  ``docs/vo2.md``).

``draw_subject`` adds day-to-day variation (a few per cent) for each seeded session; ``truth()`` of the
station reports the parameters actually drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sim_devices.vo2.breathing import BreathingParams
from sim_devices.vo2.kinetics import KineticsParams, thesis_eq_5_2_static_gain_ml_kg_min_per_w


@dataclass(frozen=True, slots=True)
class VirtualSubject:
    """One subject: Table 5.1's record, our assumptions, and the kinetics and breathing parameters."""

    id: str
    title: str
    sex: str
    body_mass_kg: float
    bws_kg: float
    height_cm: float
    age_years: float
    max_work_rate_w: float
    kinetics: KineticsParams
    breathing: BreathingParams
    description: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "title": self.title,
            "sex": self.sex,
            "body_mass_kg": self.body_mass_kg,
            "bws_kg": self.bws_kg,
            "height_cm": self.height_cm,
            "age_years": self.age_years,
            "max_work_rate_w": self.max_work_rate_w,
            "kinetics": self.kinetics.to_dict(),
            "breathing": self.breathing.to_dict(),
        }


#: S_A's phase-II delay, phase-I share for work-rate changes and time constant (calibrated, see module doc)
SA_DELAY2_S = 10.0
SA_PHASE1_FRACTION_WORK = 0.2
SA_TAU2_S = 140.0


def _subject(
    sid: str,
    letter: str,
    sex: str,
    mass: float,
    bws: float,
    height: float,
    *,
    age: float,
    max_wr: float,
    gain_factor: float,
    tau2_s: float,
    vo2_peak_ml_kg_min: float,
    hr_rest: float,
    drift_sd: float,
    breathing: BreathingParams,
    description: str,
    vco2_buffer_slope: float = 0.35,
) -> VirtualSubject:
    gain = thesis_eq_5_2_static_gain_ml_kg_min_per_w() * 72.0 * gain_factor  # ml/min per W
    kin = KineticsParams(
        body_mass_kg=mass,
        vo2_rest_ml_min=3.5 * mass,
        walking_vo2_ml_min=1.5 * mass + 4.0 * (mass - bws),
        gain_ml_min_per_w=gain,
        tau1_s=8.0,
        phase1_fraction_walk=0.35,
        phase1_fraction_work=SA_PHASE1_FRACTION_WORK,
        delay2_s=SA_DELAY2_S,
        tau2_s=tau2_s,
        threshold_work_rate_w=0.62 * max_wr,
        slow_gain_ml_min_per_w=0.35 * gain,
        slow_delay_s=100.0,
        tau_slow_s=250.0,
        vo2_peak_ml_min=vo2_peak_ml_kg_min * mass,
        rer_rest=0.82,
        rer_peak=1.15,
        tau_co2_extra_s=30.0,
        vco2_buffer_slope=vco2_buffer_slope,
        hr_rest_bpm=hr_rest,
        hr_max_bpm=208.0 - 0.7 * age,
        tau_hr_s=25.0,
        drift_sd_ml_min=drift_sd,
        drift_tau_s=150.0,
    )
    return VirtualSubject(
        id=sid,
        title=f"Able-bodied subject {letter} (thesis Table 5.1)",
        sex=sex,
        body_mass_kg=mass,
        bws_kg=bws,
        height_cm=height,
        age_years=age,
        max_work_rate_w=max_wr,
        kinetics=kin,
        breathing=breathing,
        description=description,
    )


SUBJECTS: dict[str, VirtualSubject] = {
    s.id: s
    for s in (
        _subject(
            "vo2_sa",
            "S_A",
            "M",
            72,
            50,
            173,
            age=23,
            max_wr=120,
            gain_factor=1.0,
            tau2_s=SA_TAU2_S,
            vo2_peak_ml_kg_min=48,
            hr_rest=66,
            drift_sd=12.0,
            breathing=BreathingParams(vo2_noise_sd_ml_min=10.0, vo2_noise_cv=0.01),
            description="regular responses; its arx111 model (thesis eq. 5.2) designs the controller",
            vco2_buffer_slope=0.40,
        ),
        _subject(
            "vo2_sb",
            "S_B",
            "M",
            72,
            50,
            178,
            age=25,
            max_wr=115,
            gain_factor=1.04,
            tau2_s=150.0,
            vo2_peak_ml_kg_min=46,
            hr_rest=70,
            drift_sd=12.0,
            breathing=BreathingParams(
                vo2_noise_sd_ml_min=10.0,
                vo2_noise_cv=0.01,
                hyperventilation_rate_per_min=0.2,
                hyperventilation_growth_per_min=0.1,
                hyperventilation_vo2_ml_min=(150.0, 380.0),
            ),
            description="discomfort while walking: hyperventilation episodes spoil the fits (thesis 5.5)",
            vco2_buffer_slope=0.35,
        ),
        _subject(
            "vo2_sc",
            "S_C",
            "M",
            98,
            70,
            182,
            age=27,
            max_wr=120,
            gain_factor=0.92,
            tau2_s=155.0,
            vo2_peak_ml_kg_min=42,
            hr_rest=72,
            drift_sd=22.0,
            breathing=BreathingParams(vo2_noise_sd_ml_min=18.0, vo2_noise_cv=0.015),
            description="heavier subject, noisier data (lower fits in Table 5.2)",
            vco2_buffer_slope=0.30,
        ),
        _subject(
            "vo2_sd",
            "S_D",
            "F",
            62,
            45,
            160,
            age=22,
            max_wr=85,
            gain_factor=0.95,
            tau2_s=160.0,
            vo2_peak_ml_kg_min=40,
            hr_rest=74,
            drift_sd=12.0,
            breathing=BreathingParams(
                breath_period_rest_s=3.5,
                breath_period_walk_s=2.9,
                vo2_noise_sd_ml_min=10.0,
                vo2_noise_cv=0.01,
                hyperventilation_rate_per_min=0.2,
                hyperventilation_growth_per_min=0.1,
                hyperventilation_vo2_ml_min=(120.0, 320.0),
            ),
            description="discomfort while walking: hyperventilation episodes spoil the fits (thesis 5.5)",
            vco2_buffer_slope=0.35,
        ),
        _subject(
            "vo2_se",
            "S_E",
            "M",
            71,
            50,
            174,
            age=24,
            max_wr=110,
            gain_factor=0.94,
            tau2_s=128.0,
            vo2_peak_ml_kg_min=50,
            hr_rest=62,
            drift_sd=13.0,
            breathing=BreathingParams(vo2_noise_sd_ml_min=12.0, vo2_noise_cv=0.01),
            description="regular responses, slightly faster kinetics",
            vco2_buffer_slope=0.45,
        ),
    )
}


def draw_subject(
    base: VirtualSubject,
    rng: np.random.Generator,
    *,
    day_to_day_cv: float = 0.04,
    patient: dict[str, Any] | None = None,
) -> VirtualSubject:
    """The subject on the day of one session: parameters varied by a few per cent, patient record respected.

    ``patient`` (the clinic's record) may set ``body_mass_kg`` (resting and walking VO2 scale with it; the
    work-rate gain, an efficiency, does not) and ``vo2_peak_ml_min``.  A ``max_work_rate_w`` on the record is
    a measurement (from a ``max_effort`` session), not the truth: the subject's true maximum stays the
    preset's, as in the Lokomat simulator; ``true_max_work_rate_w`` in the record overrides it (for tests).
    """
    patient = dict(patient or {})
    k = base.kinetics
    mass = float(patient.get("body_mass_kg") or base.body_mass_kg)
    max_wr = float(patient.get("true_max_work_rate_w") or base.max_work_rate_w)
    peak = float(patient.get("vo2_peak_ml_min") or k.vo2_peak_ml_min * mass / base.body_mass_kg)

    def vary(x: float, cv: float = day_to_day_cv) -> float:
        return x * float(np.exp(cv * rng.standard_normal())) if cv > 0 else x

    scale = mass / base.body_mass_kg
    kin = replace(
        k,
        body_mass_kg=mass,
        vo2_rest_ml_min=vary(k.vo2_rest_ml_min * scale),
        walking_vo2_ml_min=vary(k.walking_vo2_ml_min * scale, 2 * day_to_day_cv),
        gain_ml_min_per_w=vary(k.gain_ml_min_per_w),
        tau2_s=vary(k.tau2_s, 1.5 * day_to_day_cv),
        threshold_work_rate_w=k.threshold_work_rate_w * max_wr / base.max_work_rate_w,
        vo2_peak_ml_min=peak,
        hr_rest_bpm=k.hr_rest_bpm + (3.0 * float(rng.standard_normal()) if day_to_day_cv > 0 else 0.0),
    )
    return replace(base, body_mass_kg=mass, max_work_rate_w=max_wr, kinetics=kin)

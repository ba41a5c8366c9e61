"""Oxygen-uptake (VO2), CO2-output (VCO2) and heart-rate kinetics of a virtual subject (thesis 5.2.3).

Units
-----
Every rate of gas exchange here is in **ml/min (STPD)**, the unit a breath-by-breath analyser such as the
MetaMax 3B of thesis 5.3.1 reports; work rates are in W; times in s; heart rate in beats/min.

The thesis gives no units for its identified model (5.2), ``y = 0.01127 q^-1 / (1 - 0.8602 q^-1) u`` at a 20 s
sample time.  We infer that ``u`` is the (reference) work rate in **W** (chapter 4 reports Lokomat work rates
in W) and ``y`` is VO2 in **ml/kg/min** (mass-normalised), because that is the only common VO2 unit for which
the model's static gain, ``0.01127 / (1 - 0.8602) = 0.0806`` per W, is physiologically possible:

- in l/min it would be 80 ml/min per W, eight times the ~10 ml/min per W of cycling (a delta efficiency
  of about 3 %);
- in ml/min it would be 0.08 ml/min per W: a 20 W PRBS would move VO2 by 1.6 ml/min, far below breath noise,
  and no fit of 42.5 % (Table 5.2) would be possible;
- in ml/kg/min, for subject S_A's 72 kg (Table 5.1), it is 5.8 ml/min per W, about half the cycling value,
  which fits a work-rate *estimate* of the leg work against a driven orthosis (chapter 4: absolute-value sum
  over four segments, treadmill shear work not counted), so the W on the abscissa is not all the mechanical
  work done.

So the simulator's S_A has a phase-II gain of 0.0806 ml/kg/min/W x 72 kg = 5.80 ml/min/W (see
``subjects.py``).

Model (continuous time, integrated exactly for piecewise-constant inputs)
------------------------------------------------------------------------
Inputs: ``walking`` (the orthosis walks the subject: the metabolic cost of being walked with body-weight
support) and ``work_rate_w``, the subject's *actual* active work rate (not the estimate, not the target).

Demands (ml/min above rest): ``d_walk = walking_vo2_ml_min * walking`` and ``d_work = gain * work_rate_w``.

- Phase I, cardiodynamic (thesis 5.2.3, Whipp [123]): a fast first-order response (``tau1_s``) of a fraction
  of each demand, larger for the transition from rest (``phase1_fraction_walk``) than for a change of work
  rate during walking (``phase1_fraction_work``), as Whipp observed.
- Phase II: the rest of the demand through a transport delay (``delay2_s``, muscle-to-lung transit) and a
  first-order lag with the subject's time constant ``tau2_s``: the exponential of thesis eq. 5.1.
- Phase III: the steady state, phase-I level plus the phase-II increase ``DeltaVO2ss`` (thesis 5.2.3).
- Slow component (thesis 5.2.3, [4, 122]): above a threshold work rate (``threshold_work_rate_w``: the
  subject's heavy-exercise domain) VO2 keeps rising: ``slow_gain_ml_min_per_w * (W - threshold)`` through its
  own delay (``slow_delay_s``) and a slow lag (``tau_slow_s``).  Below the threshold it is exactly zero.
- VO2 peak: the total cannot exceed ``vo2_peak_ml_min`` (a smooth saturation above 90 % of it).
- A slow physiological disturbance ``d(t)`` (thermoregulation, posture, attention: the ``d(t)`` of eq. 5.2),
  an Ornstein-Uhlenbeck process of SD ``drift_sd_ml_min`` and correlation time ``drift_tau_s``.

VCO2 follows VO2 times a respiratory exchange ratio rising with relative intensity, through an extra lag:
"similar in form to those of oxygen but slower due to the larger capacitance ... for CO2 storage" (thesis
5.2.3).  Above the gas-exchange threshold (the VO2 of the steady state at ``threshold_work_rate_w`` while
walking, unless ``gas_exchange_threshold_vo2_ml_min`` sets it) lactate is buffered by bicarbonate
(HCO3- + H+ -> H2O + CO2) and VCO2 gains ``vco2_buffer_slope`` ml/min per ml/min of VO2 above it: the
breakpoint of the V-slope plot (Beaver, Wasserman & Whipp 1986, J Appl Physiol 60:2020).  The threshold is
the one of the slow component: the lower boundary of the heavy-exercise domain is the lactate (gas-exchange)
threshold (Whipp 1994, Med Sci Sports Exerc 26:1319; Poole & Jones 2012, Compr Physiol 2:933).  Below it
VCO2 is unchanged.  Heart rate follows the (undelayed) metabolic demand with a faster lag (cardiac output leads
VO2, thesis 5.2.3 [132]), linearly between rest and maximum over the VO2 reserve, plus cardiovascular drift
while walking.

Breath-level effects (breath timing, breath noise, hyperventilation) are not here: see ``breathing.py``.
The step is plain Python arithmetic (the station steps it at its read rate).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

# : thesis eq. 5.2, the arx111 model of subject S_A at a 20 s sample time, in ml/kg/min per W (units inferred
# above)
THESIS_EQ_5_2_B1 = 0.01127
THESIS_EQ_5_2_A1 = -0.8602
THESIS_EQ_5_2_SAMPLE_S = 20.0


def thesis_eq_5_2_static_gain_ml_kg_min_per_w() -> float:
    """Static gain of thesis eq. 5.2, ``b1 / (1 + a1)`` (ml/kg/min per W, units inferred above)."""
    return THESIS_EQ_5_2_B1 / (1.0 + THESIS_EQ_5_2_A1)


def thesis_eq_5_2_time_constant_s() -> float:
    """Continuous time constant of eq. 5.2's pole at 20 s: ``-T / ln(0.8602)`` (about 133 s)."""
    return -THESIS_EQ_5_2_SAMPLE_S / math.log(-THESIS_EQ_5_2_A1)


@dataclass(frozen=True, slots=True)
class KineticsParams:
    """Parameters of one subject's gas-exchange kinetics (units in the names; see the module docstring)."""

    body_mass_kg: float
    vo2_rest_ml_min: float
    #: increase of VO2 when the orthosis walks the subject passively (no active work)
    walking_vo2_ml_min: float
    #: phase I + II steady-state gain per W of actual active work rate (DeltaVO2ss per W, thesis eq. 5.1)
    gain_ml_min_per_w: float
    tau1_s: float
    phase1_fraction_walk: float
    phase1_fraction_work: float
    delay2_s: float
    tau2_s: float
    threshold_work_rate_w: float
    slow_gain_ml_min_per_w: float
    slow_delay_s: float
    tau_slow_s: float
    vo2_peak_ml_min: float
    rer_rest: float = 0.82
    rer_peak: float = 1.15
    #: extra lag of VCO2 behind RER * VO2 (so that VCO2 is slower than VO2, thesis 5.2.3)
    tau_co2_extra_s: float = 30.0
    #: extra VCO2 per ml/min of VO2 above the gas-exchange threshold (bicarbonate buffering of lactate): the
    #: V-slope's S2 - S1 (Beaver et al. 1986 call a break only when it exceeds 0.1); 0 switches it off
    vco2_buffer_slope: float = 0.0
    #: VO2 at the gas-exchange threshold (ml/min); ``None``: the walking steady state at
    #: ``threshold_work_rate_w`` (see :func:`gas_exchange_threshold_vo2_ml_min`)
    gas_exchange_threshold_vo2_ml_min: float | None = None
    hr_rest_bpm: float = 68.0
    hr_max_bpm: float = 192.0
    tau_hr_s: float = 25.0
    #: cardiovascular drift while walking (bpm per minute of walking)
    hr_drift_bpm_per_min: float = 0.1
    drift_sd_ml_min: float = 0.0
    drift_tau_s: float = 300.0

    def __post_init__(self) -> None:
        if not (0 < self.vo2_rest_ml_min < self.vo2_peak_ml_min):
            raise ValueError("need 0 < vo2_rest_ml_min < vo2_peak_ml_min")
        for name in ("tau1_s", "tau2_s", "tau_slow_s", "tau_co2_extra_s", "tau_hr_s", "drift_tau_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        for name in (
            "delay2_s",
            "slow_delay_s",
            "drift_sd_ml_min",
            "gain_ml_min_per_w",
            "walking_vo2_ml_min",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("phase1_fraction_walk", "phase1_fraction_work"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1)")

    @property
    def gain_ml_kg_min_per_w(self) -> float:
        return self.gain_ml_min_per_w / self.body_mass_kg

    def noiseless(self) -> KineticsParams:
        """The same subject without the slow disturbance d(t) (for tests and the ideal comparison)."""
        return replace(self, drift_sd_ml_min=0.0)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def saturate_at_peak(vo2_ml_min: float, vo2_peak_ml_min: float) -> float:
    """VO2 peak as a smooth ceiling: identity up to 90 % of the peak, then an exponential approach to the
    peak.
    """
    knee = 0.9 * vo2_peak_ml_min
    if vo2_ml_min <= knee:
        return vo2_ml_min
    span = vo2_peak_ml_min - knee
    return vo2_peak_ml_min - span * math.exp(-(vo2_ml_min - knee) / span)


def steady_state_vo2_ml_min(p: KineticsParams, work_rate_w: float, walking: bool = True) -> float:
    """Phase III VO2 (ml/min) for a constant input, slow component included (its final value)."""
    d = p.vo2_rest_ml_min + (p.walking_vo2_ml_min if walking else 0.0) + p.gain_ml_min_per_w * work_rate_w
    d += p.slow_gain_ml_min_per_w * max(0.0, work_rate_w - p.threshold_work_rate_w)
    return saturate_at_peak(d, p.vo2_peak_ml_min)


def gas_exchange_threshold_vo2_ml_min(p: KineticsParams) -> float:
    """VO2 at the gas-exchange threshold: the parameter if set, else the phase-III VO2 of walking at the
    slow-component threshold work rate (without the slow component, which starts there)."""
    if p.gas_exchange_threshold_vo2_ml_min is not None:
        return p.gas_exchange_threshold_vo2_ml_min
    return p.vo2_rest_ml_min + p.walking_vo2_ml_min + p.gain_ml_min_per_w * p.threshold_work_rate_w


def vco2_target_ml_min(p: KineticsParams, vo2_ml_min: float, vo2_model_ml_min: float, get_ml_min: float) -> float:
    """The VCO2 the CO2 lag moves toward: RER(VO2) x VO2 plus the buffering excess
    ``vco2_buffer_slope * (VO2_model - VO2_GET)+`` (the metabolic VO2 drives lactate, not the slow
    disturbance d(t))."""
    return rer(p, vo2_ml_min) * vo2_ml_min + p.vco2_buffer_slope * max(0.0, vo2_model_ml_min - get_ml_min)


def rer(p: KineticsParams, vo2_ml_min: float) -> float:
    """Respiratory exchange ratio rising linearly over the VO2 reserve from ``rer_rest`` to ``rer_peak``."""
    frac = (vo2_ml_min - p.vo2_rest_ml_min) / (p.vo2_peak_ml_min - p.vo2_rest_ml_min)
    return p.rer_rest + (p.rer_peak - p.rer_rest) * min(1.0, max(0.0, frac))


class DelayLine:
    """A pure transport delay of a piecewise-constant (zero-order-hold) signal, plain Python.

    ``push(t, value)`` records that the input is ``value`` from ``t`` on; ``at(t)`` is the input at
    ``t - delay``.  Queries must be made at non-decreasing times (the station steps forward only).
    Hand-written because scipy/python-control offer delays only for whole arrays or as Pade approximations,
    not per step.
    """

    __slots__ = ("_hist", "_value", "delay_s")

    def __init__(self, delay_s: float, initial: tuple[float, ...]) -> None:
        self.delay_s = delay_s
        self._hist: deque[tuple[float, tuple[float, ...]]] = deque()
        self._value = initial

    def push(self, t_s: float, value: tuple[float, ...]) -> None:
        if self._hist and self._hist[-1][1] == value:
            return
        if not self._hist and value == self._value:
            return
        self._hist.append((t_s, value))

    def at(self, t_s: float) -> tuple[float, ...]:
        tq = t_s - self.delay_s
        hist = self._hist
        while hist and hist[0][0] <= tq:
            self._value = hist.popleft()[1]
        return self._value


class Vo2Kinetics:
    """The subject's true pulmonary gas exchange, stepped forward in time (plain Python per step).

    ``step(dt_s, work_rate_w, walking)`` advances by ``dt_s`` with the inputs held over the step (ZOH).  The
    first-order lags are integrated exactly for a held input: ``x += (1 - exp(-dt / tau)) * (u - x)``.
    """

    def __init__(self, params: KineticsParams, rng: np.random.Generator | None = None) -> None:
        self.p = params
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._normals: list[float] = []
        self._exp_cache: tuple[float, tuple[float, ...]] = (-1.0, ())
        self.reset(0.0)

    # -- state -------------------------------------------------------------------------------------------
    def reset(self, t_s: float, work_rate_w: float = 0.0, walking: bool = False) -> None:
        """Start in the steady state of the given inputs (at rest by default) at time ``t_s``."""
        p = self.p
        self.t_s = t_s
        d_walk = p.walking_vo2_ml_min if walking else 0.0
        d_work = p.gain_ml_min_per_w * work_rate_w
        self.x1 = p.phase1_fraction_walk * d_walk + p.phase1_fraction_work * d_work
        self.x2 = (1 - p.phase1_fraction_walk) * d_walk + (1 - p.phase1_fraction_work) * d_work
        self.xs = p.slow_gain_ml_min_per_w * max(0.0, work_rate_w - p.threshold_work_rate_w)
        self.drift = 0.0
        self._delay2 = DelayLine(p.delay2_s, (d_walk, d_work))
        self._delay_slow = DelayLine(p.slow_delay_s, (max(0.0, work_rate_w - p.threshold_work_rate_w),))
        self.work_rate_w = work_rate_w
        self.walking = walking
        self.walking_time_s = 0.0
        vo2 = self.vo2_ml_min
        self._get_ml_min = gas_exchange_threshold_vo2_ml_min(p)
        self.vco2_ml_min = vco2_target_ml_min(p, vo2, self.vo2_model_ml_min, self._get_ml_min)
        self.hr_bpm = self._hr_target(d_walk + d_work + self.xs)

    @property
    def vo2_model_ml_min(self) -> float:
        """VO2 of the kinetic model (phases I-III, slow component, peak), without the disturbance d(t)."""
        p = self.p
        return saturate_at_peak(p.vo2_rest_ml_min + self.x1 + self.x2 + self.xs, p.vo2_peak_ml_min)

    @property
    def vo2_ml_min(self) -> float:
        """True pulmonary VO2 (model plus the slow disturbance d(t)), ml/min."""
        return max(0.3 * self.p.vo2_rest_ml_min, self.vo2_model_ml_min + self.drift)

    def _hr_target(self, demand_ml_min: float) -> float:
        p = self.p
        per_ml = (p.hr_max_bpm - p.hr_rest_bpm) / (p.vo2_peak_ml_min - p.vo2_rest_ml_min)
        hr = p.hr_rest_bpm + per_ml * demand_ml_min + p.hr_drift_bpm_per_min * self.walking_time_s / 60.0
        return min(p.hr_max_bpm, hr)

    def _normal(self) -> float:
        if not self._normals:
            self._normals = self._rng.standard_normal(512).tolist()
        return self._normals.pop()

    def _factors(self, dt_s: float) -> tuple[float, ...]:
        if self._exp_cache[0] != dt_s:
            p = self.p
            e = math.exp
            a_drift = e(-dt_s / p.drift_tau_s)
            self._exp_cache = (
                dt_s,
                (
                    1.0 - e(-dt_s / p.tau1_s),
                    1.0 - e(-dt_s / p.tau2_s),
                    1.0 - e(-dt_s / p.tau_slow_s),
                    1.0 - e(-dt_s / p.tau_co2_extra_s),
                    1.0 - e(-dt_s / p.tau_hr_s),
                    a_drift,
                    p.drift_sd_ml_min * math.sqrt(max(0.0, 1.0 - a_drift * a_drift)),
                ),
            )
        return self._exp_cache[1]

    def step(self, dt_s: float, work_rate_w: float, walking: bool) -> None:
        """Advance by ``dt_s`` seconds with ``work_rate_w`` (W, actual active work) and ``walking`` held."""
        if dt_s <= 0.0:
            return
        p = self.p
        k1, k2, ks, kc, kh, a_drift, drift_sd = self._factors(dt_s)
        work_rate_w = max(0.0, work_rate_w)
        d_walk = p.walking_vo2_ml_min if walking else 0.0
        d_work = p.gain_ml_min_per_w * work_rate_w
        above = max(0.0, work_rate_w - p.threshold_work_rate_w)
        t0 = self.t_s
        # inputs apply from t0 on; delayed inputs are read at the middle of the step
        self._delay2.push(t0, (d_walk, d_work))
        self._delay_slow.push(t0, (above,))
        tm = t0 + 0.5 * dt_s
        dw_del, dk_del = self._delay2.at(tm)
        (above_del,) = self._delay_slow.at(tm)
        u1 = p.phase1_fraction_walk * d_walk + p.phase1_fraction_work * d_work
        u2 = (1 - p.phase1_fraction_walk) * dw_del + (1 - p.phase1_fraction_work) * dk_del
        us = p.slow_gain_ml_min_per_w * above_del
        self.x1 += k1 * (u1 - self.x1)
        self.x2 += k2 * (u2 - self.x2)
        self.xs += ks * (us - self.xs)
        if drift_sd > 0.0:
            self.drift = a_drift * self.drift + drift_sd * self._normal()
        vo2 = self.vo2_ml_min
        self.vco2_ml_min += kc * (vco2_target_ml_min(p, vo2, self.vo2_model_ml_min, self._get_ml_min)
                                  - self.vco2_ml_min)
        if walking:
            self.walking_time_s += dt_s
        self.hr_bpm += kh * (self._hr_target(d_walk + d_work + self.xs) - self.hr_bpm)
        self.work_rate_w = work_rate_w
        self.walking = walking
        self.t_s = t0 + dt_s

    def truth(self) -> dict[str, Any]:
        """Ground truth of the kinetics now (never a measured channel)."""
        return {
            "t_s": self.t_s,
            "vo2_ml_min": self.vo2_ml_min,
            "vo2_model_ml_min": self.vo2_model_ml_min,
            "vo2_phase1_ml_min": self.x1,
            "vo2_phase2_ml_min": self.x2,
            "vo2_slow_ml_min": self.xs,
            "vo2_disturbance_ml_min": self.drift,
            "vco2_ml_min": self.vco2_ml_min,
            "gas_exchange_threshold_vo2_ml_min": self._get_ml_min,
            "hr_bpm": self.hr_bpm,
            "work_rate_w": self.work_rate_w,
            "walking": self.walking,
            "slow_component_active": self.work_rate_w > self.p.threshold_work_rate_w or self.xs > 1e-9,
        }

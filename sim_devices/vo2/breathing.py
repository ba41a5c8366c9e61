"""The breathing pattern of a virtual subject as a breath-by-breath analyser sees it (thesis 5.3.3, 5.5).

"Each breath produces a VO2 value and therefore the oxygen uptake data is not produced at regular intervals
but rather at time instants corresponding to the end of each breath" (thesis 5.3.3).  This module turns the
true gas exchange of ``kinetics.Vo2Kinetics`` into breaths:

- breath timing: each breath's duration is drawn from a gamma distribution (coefficient of variation
  ``breath_period_cv``) around a mean that is shorter when walking, shorter still with effort, and much
  shorter during hyperventilation; clipped to ``[breath_period_min_s, breath_period_max_s]``;
- breath value: the true VO2 (VCO2) averaged over the breath, plus breath-by-breath noise that is white and
  Gaussian (Lamarra et al. 1987, J Appl Physiol 62:2003: breath-to-breath fluctuations of alveolar gas
  exchange are essentially uncorrelated), with an SD made of an absolute part and a part proportional to VO2,
  the VCO2 noise correlated with the VO2 noise (both come from the same tidal volume reading); occasional
  artefact breaths (cough, swallow, mask leak) far off the true value;
- hyperventilation episodes: "subjects S_B and S_D ... were subject to greater levels of discomfort during
  ambulation and this was reflected in the VO2 measurement (i.e. due to hyperventilation)" (thesis 5.5).
  Episodes arrive as a Poisson process (mostly while walking), last tens of seconds, raise ventilation and
  breathing frequency, raise the VO2 measured at the mouth (O2 stores of the lungs and blood fill, work of
  breathing) and the VCO2 much more (CO2 stores are washed out), and are followed by a rebound below baseline
  while the stores refill. They are unrelated to the work rate, so they act as a large coloured disturbance
  that spoils ARX fits.

Per-breath random draws use the numpy Generator given at construction; per-step arithmetic is plain Python.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sim_devices.vo2.kinetics import Vo2Kinetics, steady_state_vo2_ml_min


@dataclass(frozen=True, slots=True)
class BreathingParams:
    """Breath timing, breath noise and hyperventilation of one subject (units in the names)."""

    breath_period_rest_s: float = 3.8
    breath_period_walk_s: float = 3.1
    breath_period_min_s: float = 1.4
    breath_period_max_s: float = 9.0
    breath_period_cv: float = 0.2
    vo2_noise_sd_ml_min: float = 40.0
    vo2_noise_cv: float = 0.03
    vco2_noise_corr: float = 0.8
    #: minute ventilation per unit of VCO2 (VE/VCO2 of about 30): l/min per ml/min
    ve_l_min_per_vco2_ml_min: float = 0.030
    ve_noise_cv: float = 0.05
    artefact_probability: float = 0.003
    #: breaths the analyser fails to report (turbine or valve glitch), isolated
    dropout_probability: float = 0.01
    hyperventilation_rate_per_min: float = 0.0
    #: growth of the episode rate with walking time (discomfort in the harness builds up): the rate is
    #: ``rate * (1 + growth * minutes walked)``
    hyperventilation_growth_per_min: float = 0.0
    #: multiplier of the episode rate while the subject is not walking
    hyperventilation_rest_factor: float = 0.15
    hyperventilation_duration_s: tuple[float, float] = (25.0, 70.0)
    hyperventilation_vo2_ml_min: tuple[float, float] = (120.0, 350.0)
    hyperventilation_vco2_ratio: float = 2.2
    hyperventilation_ve_factor: float = 1.9
    hyperventilation_hr_bpm: float = 10.0
    hyperventilation_ramp_s: float = 8.0
    #: rebound after an episode, as a fraction of its excess, decaying with ``rebound_tau_s``
    hyperventilation_rebound: float = 0.35
    rebound_tau_s: float = 45.0

    def noiseless(self) -> BreathingParams:
        """Regular, noise-free breathing without episodes or artefacts (for tests and ideal comparisons)."""
        from dataclasses import replace

        return replace(
            self,
            breath_period_cv=0.0,
            vo2_noise_sd_ml_min=0.0,
            vo2_noise_cv=0.0,
            ve_noise_cv=0.0,
            artefact_probability=0.0,
            dropout_probability=0.0,
            hyperventilation_rate_per_min=0.0,
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class Breath:
    """One breath as the analyser reports it at its end ``t_s`` (plus the truth behind it, for tests)."""

    t_s: float
    duration_s: float
    vo2_ml_min: float
    vco2_ml_min: float
    ve_l_min: float
    #: true pulmonary VO2 averaged over the breath (kinetics only, no breath effects)
    vo2_true_ml_min: float
    hyperventilation_vo2_ml_min: float
    artefact: bool
    dropped: bool


@dataclass(slots=True)
class _Episode:
    t_start_s: float
    duration_s: float
    vo2_excess_ml_min: float


class BreathingPattern:
    """Generates breaths from the kinetics state, step by step."""

    def __init__(self, params: BreathingParams, rng: np.random.Generator) -> None:
        self.p = params
        self.rng = rng
        self._episodes: list[_Episode] = []
        self.episodes_started = 0
        self.reset(0.0, walking=False)

    def reset(self, t_s: float, walking: bool) -> None:
        self._t = t_s
        self._breath_start = t_s
        self._int_vo2 = 0.0
        self._int_vco2 = 0.0
        self._int_t = 0.0
        self._episodes.clear()
        # episodes are an inhomogeneous Poisson process: one starts when the integrated rate reaches an Exp(1)
        # draw
        self._hazard = 0.0
        self._hazard_next = float(self.rng.exponential(1.0))
        # the first breath ends somewhere within one breath period (we are not phase-locked to the subject)
        mean = self.p.breath_period_walk_s if walking else self.p.breath_period_rest_s
        self._breath_end = t_s + float(self.rng.uniform(0.2, 1.0)) * mean
        self._dropped_last = False

    # -- hyperventilation -------------------------------------------------------------------------------
    def episode_rate_per_min(self, walking: bool, walking_time_s: float) -> float:
        """Rate of hyperventilation episodes now (per minute)."""
        p = self.p
        if p.hyperventilation_rate_per_min <= 0.0:
            return 0.0
        if not walking:
            return p.hyperventilation_rate_per_min * p.hyperventilation_rest_factor
        return p.hyperventilation_rate_per_min * (
            1.0 + p.hyperventilation_growth_per_min * walking_time_s / 60.0
        )

    def _envelope(self, ep: _Episode, t_s: float) -> float:
        """Trapezoid 0..1 over the episode (ramps of ``hyperventilation_ramp_s``); after it, a negative
        rebound.
        """
        dt = t_s - ep.t_start_s
        if dt < 0.0:
            return 0.0
        ramp = min(self.p.hyperventilation_ramp_s, 0.5 * ep.duration_s)
        if dt < ramp:
            return dt / ramp
        if dt < ep.duration_s - ramp:
            return 1.0
        if dt < ep.duration_s:
            return (ep.duration_s - dt) / ramp
        return -self.p.hyperventilation_rebound * math.exp(-(dt - ep.duration_s) / self.p.rebound_tau_s)

    def excess(self, t_s: float) -> tuple[float, float, float]:
        """(VO2 excess ml/min, VCO2 excess ml/min, hyperventilation level 0..1) at ``t_s``."""
        vo2 = vco2 = 0.0
        level = 0.0
        for ep in self._episodes:
            e = self._envelope(ep, t_s)
            vo2 += e * ep.vo2_excess_ml_min
            vco2 += e * ep.vo2_excess_ml_min * self.p.hyperventilation_vco2_ratio
            level = max(level, e)
        return vo2, vco2, level

    def _update_episodes(self, t_s: float, dt_s: float, kin: Vo2Kinetics) -> None:
        rate = self.episode_rate_per_min(kin.walking, kin.walking_time_s)
        if rate > 0.0:
            self._hazard += rate * dt_s / 60.0
            while self._hazard >= self._hazard_next:
                self._hazard -= self._hazard_next
                self._hazard_next = float(self.rng.exponential(1.0))
                lo, hi = self.p.hyperventilation_duration_s
                alo, ahi = self.p.hyperventilation_vo2_ml_min
                self._episodes.append(
                    _Episode(t_s, float(self.rng.uniform(lo, hi)), float(self.rng.uniform(alo, ahi)))
                )
                self.episodes_started += 1
        # forget episodes whose rebound has died away
        tau = self.p.rebound_tau_s
        self._episodes = [e for e in self._episodes if t_s - e.t_start_s - e.duration_s < 8.0 * tau]

    @property
    def hyperventilating(self) -> bool:
        return self.excess(self._t)[2] > 0.0

    # -- breaths ----------------------------------------------------------------------------------------
    def _next_period(self, kin: Vo2Kinetics, level: float) -> float:
        p = self.p
        base = p.breath_period_walk_s if kin.walking else p.breath_period_rest_s
        ref = steady_state_vo2_ml_min(kin.p, 0.0, kin.walking)
        mean = base * (ref / max(ref, kin.vo2_ml_min)) ** 0.4  # faster breathing with effort
        mean /= 1.0 + (p.hyperventilation_ve_factor - 1.0) * max(0.0, level) * 0.6
        if p.breath_period_cv > 0.0:
            k = 1.0 / (p.breath_period_cv * p.breath_period_cv)
            mean = float(self.rng.gamma(k, mean / k))
        return min(p.breath_period_max_s, max(p.breath_period_min_s, mean))

    def _finish_breath(self, t_end: float, kin: Vo2Kinetics) -> Breath:
        p = self.p
        dur = self._int_t
        vo2_true = self._int_vo2 / dur if dur > 0 else kin.vo2_ml_min
        vco2_true = self._int_vco2 / dur if dur > 0 else kin.vco2_ml_min
        x_vo2, x_vco2, level = self.excess(t_end)
        sd = p.vo2_noise_sd_ml_min + p.vo2_noise_cv * vo2_true
        n1 = n2 = 0.0
        if sd > 0.0:
            n1, n2 = (float(v) for v in self.rng.standard_normal(2))
        rq = vco2_true / vo2_true if vo2_true > 0 else 1.0
        rho = p.vco2_noise_corr
        vo2 = vo2_true + x_vo2 + sd * n1
        vco2 = vco2_true + x_vco2 + sd * rq * (rho * n1 + math.sqrt(1.0 - rho * rho) * n2)
        ve_factor = 1.0 + (p.hyperventilation_ve_factor - 1.0) * level
        ve = p.ve_l_min_per_vco2_ml_min * vco2_true * ve_factor
        if p.ve_noise_cv > 0.0:
            ve *= 1.0 + p.ve_noise_cv * float(self.rng.standard_normal())
        artefact = False
        if p.artefact_probability > 0.0 and self.rng.random() < p.artefact_probability:
            artefact = True
            f = (
                float(self.rng.uniform(0.3, 0.6))
                if self.rng.random() < 0.5
                else float(self.rng.uniform(1.5, 2.2))
            )
            vo2 *= f
            vco2 *= f
            ve *= f
        dropped = False
        if (
            not self._dropped_last
            and p.dropout_probability > 0.0
            and self.rng.random() < p.dropout_probability
        ):
            dropped = True
        self._dropped_last = dropped
        return Breath(
            t_s=t_end,
            duration_s=dur,
            vo2_ml_min=max(0.0, vo2),
            vco2_ml_min=max(0.0, vco2),
            ve_l_min=max(0.0, ve),
            vo2_true_ml_min=vo2_true,
            hyperventilation_vo2_ml_min=x_vo2,
            artefact=artefact,
            dropped=dropped,
        )

    def advance(self, t_s: float, kin: Vo2Kinetics) -> list[Breath]:
        """Breaths that end in ``(previous t, t_s]``; the kinetics must already be stepped to ``t_s``.

        The kinetics' values at ``t_s`` are taken as constant over the step (the station keeps steps short).
        """
        out: list[Breath] = []
        t = self._t
        if t_s <= t:
            return out
        self._update_episodes(t_s, t_s - t, kin)
        vo2 = kin.vo2_ml_min
        vco2 = kin.vco2_ml_min
        while self._breath_end <= t_s:
            dt = self._breath_end - t
            self._int_vo2 += vo2 * dt
            self._int_vco2 += vco2 * dt
            self._int_t += dt
            out.append(self._finish_breath(self._breath_end, kin))
            t = self._breath_end
            self._breath_start = t
            self._int_vo2 = self._int_vco2 = self._int_t = 0.0
            level = self.excess(t)[2]
            self._breath_end = t + self._next_period(kin, level)
        dt = t_s - t
        self._int_vo2 += vo2 * dt
        self._int_vco2 += vco2 * dt
        self._int_t += dt
        self._t = t_s
        return out

    def breath_phase(self, t_s: float) -> float:
        """Fraction of the breath in progress elapsed at ``t_s`` (0..1), for respiratory sinus arrhythmia."""
        span = self._breath_end - self._breath_start
        return min(1.0, max(0.0, (t_s - self._breath_start) / span)) if span > 0 else 0.0

    def truth(self) -> dict[str, Any]:
        vo2_x, vco2_x, level = self.excess(self._t)
        return {
            "hyperventilating": level > 0.0,
            "hyperventilation_level": level,
            "hyperventilation_vo2_ml_min": vo2_x,
            "hyperventilation_vco2_ml_min": vco2_x,
            "hyperventilation_episodes": self.episodes_started,
        }

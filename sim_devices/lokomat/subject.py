"""The virtual subject walking in the Lokomat: volition, fatigue, spasticity, posture.

Effort.  The subject's volitional joint torques have the shape of the reference joint velocities
(pushing *with* the motion, concentric work), scaled by an effort ``u`` in [0, 1] (1 = the maximal work
rate) and a left/right strength split; a resisting effort ``r`` applies the same shape against the motion
(eccentric work).  The scale is computed once so that ``u = 1`` at the nominal speed gives exactly
``max_work_rate_w`` in the thesis's own measure (eq. 4.32, cycle mean).

Volitional controller (thesis Fig. 4.11: the subject closes the loop through the display).  The subject
sees the displayed target and, if shown, the displayed estimate, ``reaction_delay_s`` late.  With a
target > 0 they integrate the error outside a dead band (``dead_band_fraction`` of the target), with a
gain error, plus motor noise (Ornstein-Uhlenbeck).  Without a displayed estimate they use their own
sense of effort: the true work rate times ``perception_gain`` (so a hidden estimate gives a steady error).
A target far above their capacity makes them push maximally (how ``max_effort`` bouts are asked for).
With target 0 (passive instruction) the effort relaxes (``relax_tau_s``) towards a residual that decays
slowly after exercise ("it may be difficult to consciously return to minimal effort compliance after
such intense exercise", thesis 4.5); if the estimate is shown and reads above ``resist_threshold_w``
they try to bring it down by *resisting* the motion, which only raises it (thesis 4.5).

Fatigue: critical power and W' balance (Monod & Scherrer; Skiba's differential W'bal): above the
critical power ``CP`` the reserve ``W'`` drains at ``P - CP``, below it recovers towards full with time
constant ``w_prime_recovery_tau_s``; the power available is ``CP + (P_max - CP) W'/W'_0``.  So an
incremental test ends below ``P_max`` when the ramp passes what is left.

Spasticity: extensor spasms as a Poisson process (rate per minute, more often for a while after
exercise), each a smooth torque burst at hip and knee of one or both legs.  Posture: in stance the
subject carries most of the load torque themselves (the thesis's passive subjects still "maintain an
acceptable posture"); its share varies cycle to cycle and there is small postural torque noise.  Posture
and its variation are *not* active work: they are in the passive data the model is fitted on.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SubjectParams:
    """A virtual subject's constants (presets fill them from thesis Table 4.1 plus chosen values)."""

    body_mass_kg: float
    height_m: float
    bws_kg: float
    max_work_rate_w: float
    left_strength_fraction: float = 0.5
    knee_to_hip_torque_ratio: float = 0.45
    critical_power_fraction: float = 0.5
    w_prime_s: float = 120.0  # W'_0 in seconds at P_max
    w_prime_recovery_tau_s: float = 300.0
    reaction_delay_s: float = 0.6
    tracking_gain_per_s: float = 0.3
    gain_error: float = 0.0
    dead_band_fraction: float = 0.04
    effort_noise_sd: float = 0.04
    effort_noise_tau_s: float = 2.0
    perception_gain: float = 1.0
    relax_tau_s: float = 6.0
    residual_fraction: float = 0.3
    residual_tau_s: float = 120.0
    resist_gain_per_s: float = 0.05
    resist_threshold_w: float = 0.5
    resist_max: float = 0.35
    spasm_rate_per_min: float = 0.5
    spasm_torque_nm: float = 8.0
    spasm_after_exercise_factor: float = 3.0
    posture_share_sd: float = 0.12
    posture_noise_nm: float = 1.7


class NormalDraws:
    """Standard normal draws from a numpy Generator, fetched in blocks (a scalar draw each step is slow)."""

    __slots__ = ("_rng", "_buf", "_i")

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(2048).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v


class Spasm:
    __slots__ = ("t0_s", "duration_s", "hip_nm", "knee_nm", "legs")

    def __init__(
        self, t0_s: float, duration_s: float, hip_nm: float, knee_nm: float, legs: tuple[bool, bool]
    ) -> None:
        self.t0_s, self.duration_s, self.hip_nm, self.knee_nm, self.legs = t0_s, duration_s, hip_nm, knee_nm, legs

    def envelope(self, t_s: float) -> float:
        x = (t_s - self.t0_s) / self.duration_s
        if x <= 0.0 or x >= 1.0:
            return 0.0
        s = math.sin(math.pi * x)
        return s * s


class VirtualSubject:
    """State and behaviour of the subject; :meth:`step` once per physics step."""

    def __init__(self, params: SubjectParams, rng: np.random.Generator) -> None:
        self.p = params
        self._rng = rng
        self._n = NormalDraws(rng)
        self.effort = 0.0  # volitional drive u (fraction of the maximal work rate)
        self.intended = 0.0  # the subject's integrator state
        self.resist = 0.0  # resisting drive r
        self.residual = 0.0
        self._noise = 0.0
        self.w_prime_j = params.w_prime_s * params.max_work_rate_w
        self.spasm: Spasm | None = None
        self._spasm_boost = 0.0
        self._was_active = False
        self._display: deque[tuple[float, float, float, bool]] = deque([(-1e9, 0.0, 0.0, False)])
        self.seen_target_w = 0.0
        self.seen_estimate_w: float | None = None
        # callable t_s -> u, overrides the controller (tests, benches)
        self.scripted_effort: Callable[[float], float] | None = None

    # ------------------------------------------------------------------------------------ display
    def see(self, t_s: float, target_w: float, estimate_w: float, visible: bool) -> None:
        """Record what the display shows from ``t_s`` on (the subject notices it after the reaction delay)."""
        last = self._display[-1]
        if last[1:] != (target_w, estimate_w, visible):
            self._display.append((t_s, target_w, estimate_w, visible))

    def _update_seen(self, t_s: float) -> None:
        t_seen = t_s - self.p.reaction_delay_s
        d = self._display
        while len(d) > 1 and d[1][0] <= t_seen:
            d.popleft()
        _, tgt, est, vis = d[0]
        self.seen_target_w = tgt
        self.seen_estimate_w = est if vis else None

    # --------------------------------------------------------------------------------- capacity
    @property
    def critical_power_w(self) -> float:
        return self.p.critical_power_fraction * self.p.max_work_rate_w

    @property
    def available_w(self) -> float:
        p = self.p
        w0 = p.w_prime_s * p.max_work_rate_w
        cp = self.critical_power_w
        return cp + (p.max_work_rate_w - cp) * max(0.0, self.w_prime_j) / w0

    def _fatigue(self, power_w: float, dt_s: float) -> None:
        p = self.p
        cp = self.critical_power_w
        w0 = p.w_prime_s * p.max_work_rate_w
        if power_w > cp:
            self.w_prime_j -= (power_w - cp) * dt_s
        else:
            self.w_prime_j += (cp - power_w) / cp * (w0 - self.w_prime_j) * dt_s / p.w_prime_recovery_tau_s
        self.w_prime_j = min(w0, max(0.0, self.w_prime_j))

    # ------------------------------------------------------------------------------------- step
    def step(self, t_s: float, dt_s: float, true_work_rate_w: float, volitional_power_w: float) -> None:
        """Advance volition, fatigue and spasticity by ``dt_s``.

        ``true_work_rate_w`` is the subject's filtered true work rate (their own sense of effort),
        ``volitional_power_w`` their current volitional mechanical output (for fatigue).
        """
        p = self.p
        n = self._n
        self._update_seen(t_s)
        self._fatigue(volitional_power_w, dt_s)
        u_max = min(1.0, self.available_w / p.max_work_rate_w)
        # motor noise: Ornstein-Uhlenbeck with sd effort_noise_sd
        a = math.exp(-dt_s / p.effort_noise_tau_s)
        self._noise = a * self._noise + p.effort_noise_sd * math.sqrt(1.0 - a * a) * n()

        if self.scripted_effort is not None:
            self.intended = float(self.scripted_effort(t_s))
            self.effort = min(u_max, max(0.0, self.intended))
            self.resist = 0.0
        else:
            target = self.seen_target_w
            est = self.seen_estimate_w
            if target > 0.0:
                self._was_active = True
                self.residual = 0.0
                feedback = est if est is not None else p.perception_gain * true_work_rate_w
                err = target - feedback
                band = p.dead_band_fraction * target
                if abs(err) <= band:
                    err = 0.0
                else:
                    err -= math.copysign(band, err)
                rate = p.tracking_gain_per_s * (1.0 + p.gain_error) * err / p.max_work_rate_w
                rate = max(-1.0, min(1.0, rate))
                self.intended = max(0.0, min(u_max, self.intended + rate * dt_s))
                self.resist *= math.exp(-dt_s / 2.0)
                self.effort = max(0.0, min(u_max, self.intended * (1.0 + self._noise)))
            else:
                if self._was_active:  # active -> passive transition
                    self._was_active = False
                    self.residual = p.residual_fraction * self.intended
                    self._spasm_boost = 1.0
                self.residual *= math.exp(-dt_s / p.residual_tau_s)
                self.intended += (self.residual - self.intended) * (1.0 - math.exp(-dt_s / p.relax_tau_s))
                self.effort = max(0.0, min(u_max, self.intended * (1.0 + self._noise)))
                if est is not None and est > p.resist_threshold_w:
                    self.resist = min(p.resist_max, self.resist + p.resist_gain_per_s * est / p.max_work_rate_w * dt_s)
                else:
                    self.resist *= math.exp(-dt_s / 3.0)
        self._spasm_step(t_s, dt_s)

    def _spasm_step(self, t_s: float, dt_s: float) -> None:
        p = self.p
        if self.spasm is not None and t_s >= self.spasm.t0_s + self.spasm.duration_s:
            self.spasm = None
        self._spasm_boost *= math.exp(-dt_s / 120.0)
        rate = p.spasm_rate_per_min / 60.0 * (1.0 + (p.spasm_after_exercise_factor - 1.0) * self._spasm_boost)
        if self.spasm is None and self._rng.random() < rate * dt_s:
            r = self._rng
            amp = p.spasm_torque_nm * (0.5 + r.random())
            side = r.random()
            legs = (side < 0.7, side >= 0.3)  # one leg or both
            self.spasm = Spasm(t_s, 0.5 + 1.5 * r.random(), -amp, -0.6 * amp, legs)

    def spasm_torques(self, t_s: float, leg: int) -> tuple[float, float]:
        """Extensor spasm torques ``(tau_hip, tau_knee)`` in N m on leg 0 (left) or 1 (right)."""
        s = self.spasm
        if s is None or not s.legs[leg]:
            return 0.0, 0.0
        e = s.envelope(t_s)
        return s.hip_nm * e, s.knee_nm * e

    def normal(self) -> float:
        return self._n()

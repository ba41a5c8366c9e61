"""SCKAFO decision-based knee control (SCKAFO paper, Fig. 9, eqs. 1-3, 7-8): lock in stance, track in swing.

For each leg, every 1 ms, from the gait estimator (``sckafo_gait.GaitPhaseDetector``):

* **Stance** (the leg's own parts 1-5, standing included): the knee is locked and the motor gets 0 V (eq. 2,
  ``theta_k`` constant).  **Swing** (own parts 6-8): the lock is released and the motor tracks the part's linear
  reference (eq. 1), ``theta_r = a_i (t - t_i) + theta_lo_i`` with ``a_i = (theta_hi_i - theta_lo_i) /
  (t_hi_i - t_lo_i)``; the part's duration ``t_hi - t_lo`` is its Table 2 share of the median recent stride
  (the detector's ``part_expected_s``), and the reference holds ``theta_hi`` when the part runs longer.
* **Bumpless transfer.**  At the release the controller is enabled from the 0 V it had (``enable(0)``), and the
  reference starts at the measured knee angle and reaches the part's ``theta_hi`` at its expected end (the
  difference to eq. 1 shrinks linearly over the part: the lock has held the knee through pre-swing, so the knee
  is near extension where eq. 1's initial swing starts at the toe-off angle); at each later switch of part the
  reference continues from where it was: the difference between the old and the new reference decays with
  30 ms (so a part that ends early does not step the set point).
* **Safety rules** (each has a test in ``tests/unit/control/test_sckafo_knee.py`` that fails without it):
  1. never locked in swing: the lock is released in a detected swing (unless rule 4);
  2. never unlocked under load: the lock is released only when none of the leg's foot sensors is loaded; a
     leg whose foot is loaded is locked whatever the detected part says (a misdetected swing);
  3. the motor's voltage is limited to ``+-v_max`` and its rate to ``rate_v_per_s`` here, and the supervisor
     limits it again (ActuatorSpec) with the force governor on the motor current (the protocol's PatientLimit:
     0.18 N m/kg of assistance at the knee);
  4. a foot-sensor fault (the detector's ``fault``) or no calibration locks both knees, 0 V.

The controllers act on the knee angle in rad and give the armature voltage in V (the plant of eq. 4 is in
rad/V).  ``make_controller`` builds the three of the comparison: I^alpha(PD) (eq. 7), PI^lambda (eq. 8), both
with Oustaloup's filter (or Grunwald-Letnikov) at 1 kHz, and an integer PID for the same crossover and phase
margin (:func:`design_pid`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal, Mapping

from backend.domain.control.fractional import FractionalIPDController, FractionalPIController
from backend.domain.control.pid import PIDController
from backend.domain.control.sckafo_gait import LEGS, own_part
from backend.domain.runner.components import ControlOutput
from backend.domain.runner.loop_guard import off_loop

ControllerKind = Literal["i_alpha_pd", "pi_lambda", "pid"]
#: per leg: the estimate's knee, loaded and stance channels, the commands, and the terms (built once: the law
#: runs at 1 kHz)
_NAMES = tuple((f"knee_{n}_deg", f"loaded_{n}", f"stance_{n}", f"knee_{n}_v", f"lock_{n}", f"ref_{n}_deg",
                f"v_{n}", f"tracking_{n}", f"own_part_{n}") for n in ("right", "left"))
KIND_CODE = {"i_alpha_pd": 1.0, "pi_lambda": 2.0, "pid": 3.0}
SAMPLE_TIME_S = 0.001
#: the analog band of Oustaloup's filter (Tustin maps it below Nyquist; ``control/fractional.py``): within 1 dB
#: and 2 deg of the ideal controllers from 1 to 1000 rad/s at 1 kHz
OUSTALOUP_BAND = (0.01, 3.0e4)
OUSTALOUP_ORDER = 6


@off_loop
def design_pid(gain: float, time_constant: float, crossover_rad_s: float, phase_margin_deg: float
               ) -> dict[str, float]:
    """An integer PID for ``G/(s (T s + 1))`` with the fractional designs' crossover and phase margin.

    Series form ``C = k (T s + 1)(1 + w_i / s)``: the PD zero cancels the plant's pole, leaving ``L = G k (1 +
    w_i/s) / s`` (phase -90 deg - atan(w_i/w_c)); ``w_i = w_c tan(90 deg - phi_m)`` gives the phase margin and
    ``k = w_c cos(90 deg - phi_m) / G`` the crossover.  Parallel gains: ``kp = k (1 + w_i T)``, ``ki = k w_i``,
    ``kd = k T``."""
    lag = math.radians(90.0 - phase_margin_deg)
    wi = crossover_rad_s * math.tan(lag)
    k = crossover_rad_s * math.cos(lag) / gain
    return {"kp": k * (1.0 + wi * time_constant), "ki": k * wi, "kd": k * time_constant}


def make_controller(kind: ControllerKind, design: Mapping[str, float], v_max: float,
                    method: Literal["oustaloup", "gl"] = "oustaloup"
                    ) -> FractionalIPDController | FractionalPIController | PIDController:
    """One leg's controller at 1 kHz from its design (``kp, kd, alpha`` / ``kp, ki, lam`` / ``kp, ki, kd``)."""
    band = OUSTALOUP_BAND if method == "oustaloup" else None
    if kind == "i_alpha_pd":
        return FractionalIPDController(design["kp"], design["kd"], design["alpha"], SAMPLE_TIME_S, method=method,
                                       band_rad_s=band, order=OUSTALOUP_ORDER, memory=300,
                                       output_low=-v_max, output_high=v_max, analog_band=True)
    if kind == "pi_lambda":
        return FractionalPIController(design["kp"], design["ki"], design["lam"], SAMPLE_TIME_S, method=method,
                                      band_rad_s=band, order=OUSTALOUP_ORDER, memory=300,
                                      output_low=-v_max, output_high=v_max, analog_band=True)
    return PIDController(design["kp"], design["ki"], design["kd"], SAMPLE_TIME_S, output_low=-v_max,
                         output_high=v_max, derivative_filter_n=10.0)


@dataclass(frozen=True)
class ReferenceBounds:
    """``(theta_lo, theta_hi)`` of eq. 1 for the swing parts (own parts 6, 7, 8), deg: initial swing rises from
    the toe-off angle to the peak, mid swing comes down to half way, terminal swing extends the knee (Figs. 4-5:
    normal walking, peak 60 deg at about 73 % of the cycle)."""

    toe_off_deg: float = 35.0
    peak_deg: float = 60.0
    extended_deg: float = 5.0

    def part(self, own: int) -> tuple[float, float]:
        mid = 0.5 * (self.peak_deg + self.extended_deg)
        return {6: (self.toe_off_deg, self.peak_deg), 7: (self.peak_deg, mid),
                8: (mid, self.extended_deg)}.get(own, (self.extended_deg, self.extended_deg))


def reference_deg(bounds: ReferenceBounds, own: int, elapsed_s: float, expected_s: float) -> float:
    """Eq. 1 for the leg's own part ``own``: linear from ``theta_lo`` to ``theta_hi`` over the expected part."""
    lo, hi = bounds.part(own)
    return _linear(lo, hi, elapsed_s, expected_s)


def _linear(lo: float, hi: float, elapsed_s: float, expected_s: float) -> float:
    """Eq. 1 between ``lo`` and ``hi`` over the expected part (:func:`reference_deg`)."""
    if expected_s <= 0.0:
        return lo
    return lo + (hi - lo) * min(1.0, max(0.0, elapsed_s / expected_s))


def _left(g: Mapping[str, float]) -> float:
    """The fraction of the detected part still to run (by its expected duration)."""
    exp_s = g.get("part_expected_s", 0.0)
    return 1.0 - min(1.0, g.get("part_elapsed_s", 0.0) / exp_s) if exp_s > 0 else 0.0


class _LegState:
    def __init__(self, controller: FractionalIPDController | FractionalPIController | PIDController) -> None:
        self.c = controller
        self.tracking = False
        self.own = 0
        self.offset = 0.0       # bumpless: old reference minus new, decaying
        self.offset_t = 0.0
        self.over_part = False  # the release's offset shrinks over the part (else it decays with tau_b)
        self.left0 = 0.0        # the fraction of the part left at the release
        self.v = 0.0
        self.ref = 0.0


class DecisionKneeLaw:
    """The Fig. 9 law for both legs, a pure step object on the gait estimate (``estimate()``)."""

    def __init__(self, estimate: Callable[[], Mapping[str, float]], kind: ControllerKind,
                 design: Mapping[str, float], bounds: ReferenceBounds, v_max: float = 12.0,
                 rate_v_per_s: float = 1000.0, method: Literal["oustaloup", "gl"] = "oustaloup",
                 bumpless_tau_s: float = 0.03) -> None:
        self.estimate, self.kind, self.bounds = estimate, kind, bounds
        self.v_max, self.rate = v_max, rate_v_per_s
        self.tau_b = bumpless_tau_s
        self.legs = [_LegState(make_controller(kind, design, v_max, method)) for _ in LEGS]
        #: eq. 1's bounds of each own part (``bounds.part``), looked up once: the law runs at 1 kHz
        self._parts = {own: bounds.part(own) for own in range(9)}

    def _reference(self, own: int, g: Mapping[str, float]) -> float:
        """``reference_deg(self.bounds, own, ...)`` from the estimate ``g``, with the bounds looked up once."""
        lo, hi = self._parts[own] if own in self._parts else self.bounds.part(own)
        return _linear(lo, hi, g.get("part_elapsed_s", 0.0), g.get("part_expected_s", 0.0))

    def _unlock_allowed(self, g: Mapping[str, float], leg: int, name: str) -> bool:
        if g.get("fault", 0.0) > 0.5 or g.get("calibrated", 0.0) < 0.5:
            return False                                    # rule 4
        if g.get(_NAMES[leg][1], 1.0) > 0.5:
            return False                                    # rule 2
        return g.get(_NAMES[leg][2], 1.0) < 0.5             # rule 1: released in swing

    def step(self, t_s: float) -> ControlOutput:
        g = self.estimate()
        cmd: dict[str, float] = {}
        terms: dict[str, float] = {"kind": KIND_CODE[self.kind], "part": g.get("part", 0.0),
                                   "fault": g.get("fault", 0.0)}
        for i, name in enumerate(LEGS):
            st = self.legs[i]
            knee_n, _, _, v_cmd_n, lock_n, ref_n, v_n, tracking_n, own_n = _NAMES[i]
            knee = g.get(knee_n, 0.0)
            unlock = self._unlock_allowed(g, i, name)
            own = own_part(int(g.get("part", 0.0)), i)
            if unlock and not st.tracking:
                st.tracking, st.own = True, own
                st.c.enable(0.0)
                base = self._reference(own, g)
                st.offset, st.offset_t, st.over_part, st.left0 = knee - base, t_s, True, _left(g)
            elif not unlock and st.tracking:
                st.tracking = False
                st.c.disable(0.0)
            v = 0.0
            if st.tracking:
                base = self._reference(own, g)
                if own != st.own:                      # a switch of part: continue from the old reference
                    st.offset = st.ref - base
                    st.offset_t, st.own, st.over_part = t_s, own, False
                if st.over_part:
                    left = _left(g)
                    ref = base + st.offset * (left / st.left0 if st.left0 > 0 else 0.0)
                else:
                    ref = base + st.offset * math.exp(-(t_s - st.offset_t) / self.tau_b)
                st.ref = ref
                v = st.c.step(math.radians(ref), math.radians(knee))
                v = max(-self.v_max, min(self.v_max, v))                      # rule 3: magnitude
            else:
                st.ref = knee
            dv = self.rate * SAMPLE_TIME_S
            v = max(st.v - dv, min(st.v + dv, v))                             # rule 3: rate
            st.v = v
            cmd[v_cmd_n] = v
            cmd[lock_n] = 0.0 if st.tracking else 1.0
            terms[ref_n] = st.ref
            terms[knee_n] = knee
            terms[v_n] = v
            terms[tracking_n] = 1.0 if st.tracking else 0.0
            terms[own_n] = float(own)
        return ControlOutput(cmd, terms)


#: eq. 1 over the whole cycle (Figs. 4-5: the parts' bounds at the Table 2 boundaries, deg), the reference of the
#: paper's simulations (Figs. 13-14: "the controllers are applied for both stance and swing phases")
CYCLE_PCT = (0.0, 10.0, 23.0, 35.0, 50.0, 60.0, 73.0, 85.0, 100.0)
CYCLE_DEG = (5.0, 15.0, 15.0, 10.0, 5.0, 35.0, 60.0, 35.0, 5.0)


def paper_simulation(kind: ControllerKind, design: Mapping[str, float], gain: float = 3.58,
                     time_constant: float = 0.01, cycle_s: float = 1.9, cycles: int = 3) -> dict[str, float]:
    """The paper's Figs. 13-14 set-up: the reduced plant of eq. 4 (exact ZOH at 1 kHz) under one controller
    tracking eq. 1 over the whole cycle, no lock; the MSE of the knee angle in rad^2 (the paper: PI^lambda
    0.0025, I^alpha(PD) 0.0031, unit not stated) and the RMSE in deg, over the cycles after the first."""
    import numpy as np

    c = make_controller(kind, design, 18.0)
    a = math.exp(-SAMPLE_TIME_S / time_constant)
    th, w = math.radians(CYCLE_DEG[0]), 0.0
    c.enable(0.0)
    n = int(cycles * cycle_s / SAMPLE_TIME_S)
    err = np.empty(n)
    for k in range(n):
        ref = math.radians(float(np.interp(100.0 * ((k * SAMPLE_TIME_S / cycle_s) % 1.0), CYCLE_PCT, CYCLE_DEG)))
        v = c.step(ref, th)
        # eq. 4, omega' = (G v - omega) / T, theta' = omega; exact for v held over the sample
        w_new = a * w + (1 - a) * gain * v
        th += time_constant * (w - w_new) + gain * v * SAMPLE_TIME_S
        w = w_new
        err[k] = ref - th
    tail = err[int(cycle_s / SAMPLE_TIME_S):]
    return {"mse_rad2": float(np.mean(tail ** 2)), "rmse_deg": math.degrees(float(np.sqrt(np.mean(tail ** 2))))}

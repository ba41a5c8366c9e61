"""The NDT rope force loop: H-infinity loop-shaping controller with a reference pre-compensator, per rope.

NDT paper section IV: plant ``G0 = (-21.39 s + 339.4)/(s^2 + 39.09 s + 64.89)`` (motor pulse rate -> rope force),
weight ``W = (4 s + 0.8)/(0.1225 s^2 + 0.7 s + 1)``, controller ``K_inf = (3.746 s^2 + 171.8 s + 1131)/(s^2 + 84.06 s
+ 5588)`` applied as ``W K_inf`` in negative feedback (the sign under which the paper's K gives b = 0.2506 ~ 0.2579,
see ``backend.domain.design.loopshaping``), and the phase-lead ``C_pre = 0.737 (s/6.5 + 1)/(s/40 + 1)`` on the
reference.

A deliberate deviation, measured (tests/unit/control/test_ndt_force_loop.py): this loop has no integral action
(type-0 plant, ``T(0) = 0.459``) and ``C_pre`` is tuned for unit gain at ~1 Hz (``|C_pre T| = 1.002`` at 1 Hz but
0.34 at DC).  The paper's test signal is a zero-mean sinusoid, which this tracks to ~0.01 lb RMS in simulation (the
paper: 0.047 lb).  A training profile of eq. (1) has a large mean (F_min and more), which the paper's reference path
would deliver at a third of its value.  ``reference_path="two_dof"`` (the default) therefore splits the reference into
its slowly varying mean, fed forward with ``1/T(0)``, and its oscillating part, through a phase lead re-tuned
(``precompensator_for``) for unit gain at the profile's own frequency.  ``reference_path="paper"`` keeps the
published ``C_pre`` on the whole reference, for comparison.

Loop rate: 250 Hz by default.  The fastest dynamics in the loop are the controller's poles at ~75 rad/s (12 Hz)
and the plant's at 37 rad/s; at 250 Hz the Nyquist frequency (785 rad/s) is ten times the fastest pole and the
Tustin discretisation (prewarped at the 10.5 rad/s crossover) changes the phase margin by less than 2 degrees.
The load cells give a new value at 60 Hz; between samples the controller sees the last one (zero-order hold).

In a session the two ropes' loops are one runner-owned control law (:class:`RopeForceLaw`, a pure step object:
``backend.domain.runner.components``): the trainer's profile reference with its ramp, capped at the patient's rope
force limit, through each rope's :class:`RopeForceLoop`; the runner steps it at the control rate, writes the two
motor rates and records its terms (reference, measured force, command per rope).  Its design
(:func:`design_force_loop`, 9-32 ms) runs off the loop (``ctx.design``) before the trainer's B starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Literal, Mapping, Protocol

import control

from backend.domain.control.statespace import DiscreteFilter, StateSpaceController
from backend.domain.design.loopshaping import design_loopshaping, precompensator_for, stability_margin_b
from backend.domain.design.transfer_functions import TF, from_control, parse_tf, to_control
from backend.domain.devices.base import ChannelSpec, Side
from backend.domain.runner.components import ControlOutput

G0 = {"num": [-21.39, 339.4], "den": [1.0, 39.09, 64.89]}
W = {"num": [4.0, 0.8], "den": [0.1225, 0.7, 1.0]}
K_INF = {"num": [3.746, 171.8, 1131.0], "den": [1.0, 84.06, 5588.0]}
C_PRE = {"num": [0.737 / 6.5, 0.737], "den": [1.0 / 40.0, 1.0]}
CROSSOVER_RAD_S = 10.5  # of W G0 K_inf (control.margin), where Tustin is prewarped


@dataclass(frozen=True)
class ForceLoopDesign:
    """Continuous design shared by both ropes; :meth:`runtime` makes the per-rope step object."""

    final_controller: TF  # W K, negative feedback, plant input = motor rate (kHz)
    precompensator: TF
    dc_feedforward: float  # 1 / T(0) for the mean of the reference (two_dof)
    b_margin: float  # b(W G0, K)
    controller_kind: str
    reference_path: str
    profile_frequency_hz: float

    def to_dict(self) -> dict[str, Any]:
        return {"controller": self.controller_kind, "reference_path": self.reference_path,
                "final_controller": self.final_controller.to_dict(), "precompensator": self.precompensator.to_dict(),
                "dc_feedforward": self.dc_feedforward, "b_margin": self.b_margin,
                "profile_frequency_hz": self.profile_frequency_hz}

    def runtime(self, rate_hz: float, u_limit: float) -> "RopeForceLoop":
        return RopeForceLoop(self, rate_hz, u_limit)


def design_force_loop(
    controller: Literal["paper", "synthesized"] = "paper",
    reference_path: Literal["paper", "two_dof"] = "two_dof",
    profile_frequency_hz: float = 1.0,
    plant: dict[str, list[float]] | None = None,
) -> ForceLoopDesign:
    """The loop for nominal plant ``plant`` (default G0): the paper's ``W K_inf`` or our NCF synthesis for ``W G0``
    at 1.1 gamma_min; the reference path as in the module docstring."""
    g = plant or G0
    if controller == "paper":
        k = parse_tf(K_INF)
        final = from_control(to_control(W) * to_control(k))
    else:
        d = design_loopshaping(g, W, 1.1)
        k, final = d.controller, d.final_controller
    shaped = from_control(to_control(W) * to_control(g))
    b = stability_margin_b(shaped, k, "negative")
    loop = to_control(g) * to_control(final)
    t0 = float(control.dcgain(control.feedback(loop, 1)))
    if reference_path == "paper":
        pre = parse_tf(C_PRE)
        dc_ff = 1.0
    else:
        # the published lead's pole/zero ratio (40/6.5), re-tuned for unit gain at the profile frequency
        pre = precompensator_for(g, final, 2.0 * math.pi * profile_frequency_hz, pole_zero_ratio=40.0 / 6.5)
        dc_ff = 1.0 / t0
    return ForceLoopDesign(final, pre, dc_ff, b, controller, reference_path, profile_frequency_hz)


class RopeForceLoop:
    """One rope: ``u = (W K)(r_f - y)`` with ``r_f = C_pre(r_ac) + r_dc / T(0)`` (two_dof) or ``C_pre(r)`` (paper).

    ``step(reference_lb, mean_lb, measured_lb)``: the reference, the slowly varying part of it (the profile's mean
    times its ramp; ignored for the paper's path) and the latest tared load-cell reading.  Output limited to
    +-``u_limit`` (kHz), with the state-space controller's anti-windup.
    """

    def __init__(self, design: ForceLoopDesign, rate_hz: float, u_limit: float) -> None:
        dt = 1.0 / rate_hz
        self.design = design
        self.two_dof = design.reference_path == "two_dof"
        self.pre = DiscreteFilter.from_continuous(design.precompensator.to_dict(), dt, CROSSOVER_RAD_S)
        self.ctrl = StateSpaceController.from_continuous(design.final_controller.to_dict(), dt,
                                                         prewarp_rad_s=CROSSOVER_RAD_S,
                                                         output_low=-u_limit, output_high=u_limit)
        self.r_f = 0.0

    def reset(self) -> None:
        self.pre.reset()
        self.ctrl.reset()
        self.r_f = 0.0

    def step(self, reference_lb: float, mean_lb: float, measured_lb: float) -> float:
        if self.two_dof:
            self.r_f = self.pre.step(reference_lb - mean_lb) + self.design.dc_feedforward * mean_lb
        else:
            self.r_f = self.pre.step(reference_lb)
        return self.ctrl.step(self.r_f, measured_lb)


class ForceReference(Protocol):
    """A rope's force profile (``backend.domain.analysis.force_profile``: ``SinusoidProfile``,
    ``PhaseLockedProfile``): the reference at ``t_s`` and the bounds whose midpoint is its mean."""

    f_min_lb: float
    f_max_lb: float

    def __call__(self, t_s: float) -> float: ...


#: the terms :class:`RopeForceLaw` records per rope (stream ``ctrl_<slot>``): the reference, the tared force the
#: loop saw (held between the 60 Hz load-cell samples) and the motor command before the supervisor's limits
ROPE_LAW_TERMS: tuple[ChannelSpec, ...] = tuple(
    spec for s in ("left", "right") for spec in (
        ChannelSpec(f"{s}_ref_lb", "lb", -100.0, 100.0, side=s, role="reference", part="rope"),
        ChannelSpec(f"{s}_measured_lb", "lb", -100.0, 100.0, side=s, role="measured", part="rope"),
        ChannelSpec(f"{s}_command_khz", "kHz", -100.0, 100.0, side=s, role="command", part="rope"),
    )
)


class RopeForceLaw:
    """Both ropes' force control in the trainer's B: per rope ``r = min(k(t) F(t), limit)`` with the ramp
    ``k(t)`` (0 -> 1 over ``ramp_s`` after ``window[0]``, 1 -> 0 over ``ramp_s`` before ``window[1]``), its mean
    ``min(k(t) (F_min + F_max) / 2, limit)`` for the two-dof path, and ``u = RopeForceLoop.step(r, mean, y)``
    with ``y`` the rope's newest tared force from ``measured`` (a mapping the protocol updates from each
    load-cell sample before the runner steps this law).  ``actuator(side)`` names each rope's motor."""

    def __init__(self, loops: Mapping[str, RopeForceLoop], profiles: Mapping[str, ForceReference],
                 window: tuple[float, float], ramp_s: float, limit_lb: float, measured: Mapping[str, float],
                 actuator: Callable[[Side], str] = lambda side: f"{side}_motor_rate_khz") -> None:
        self.loops = dict(loops)
        self.profiles = profiles
        self.window = window
        self.ramp_s = ramp_s
        self.limit_lb = limit_lb
        self.measured = measured
        self.sides: tuple[Side, ...] = ("left", "right")
        self._actuators = {s: actuator(s) for s in self.sides}
        #: per side, what :meth:`step` reads and writes (looked up once: it runs at every control tick)
        self._plan = tuple((s, self._actuators[s], f"{s}_ref_lb", f"{s}_measured_lb", f"{s}_command_khz")
                           for s in self.sides)

    def ramp(self, t_s: float) -> float:
        """``max(0, min(1, (t - a) / ramp_s, (b - t) / ramp_s))`` (written out: the same value, no calls)."""
        a, b = self.window
        ramp_s = self.ramp_s
        if ramp_s <= 0:
            return 1.0 if a <= t_s < b else 0.0
        k = 1.0
        up = (t_s - a) / ramp_s
        if up < k:
            k = up
        down = (b - t_s) / ramp_s
        if down < k:
            k = down
        return k if k > 0.0 else 0.0

    def reference(self, side: str, t_s: float) -> tuple[float, float]:
        """``(reference, mean)`` of a rope at ``t_s`` (lb)."""
        return self._reference(side, t_s, self.ramp(t_s))

    def _reference(self, side: str, t_s: float, k: float) -> tuple[float, float]:
        """:meth:`reference` with the ramp ``k`` at ``t_s`` given (``min(x, limit)`` written out: the same value)."""
        prof = self.profiles[side]
        limit = self.limit_lb
        ref = k * prof(t_s)
        if limit < ref:
            ref = limit
        mean = k * (0.5 * (prof.f_min_lb + prof.f_max_lb))
        if limit < mean:
            mean = limit
        return ref, mean

    def step(self, t_s: float) -> ControlOutput:
        commands: dict[str, float] = {}
        terms: dict[str, float] = {}
        k = self.ramp(t_s)  # the same for both ropes
        measured, loops = self.measured, self.loops
        for s, actuator, ref_key, measured_key, command_key in self._plan:
            ref, mean = self._reference(s, t_s, k)
            y = measured[s]
            u = loops[s].step(ref, mean, y)
            commands[actuator] = u
            terms[ref_key] = ref
            terms[measured_key] = y
            terms[command_key] = u
        return ControlOutput(commands, terms)

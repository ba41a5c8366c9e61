"""The trainer's plan for a B phase (NDT paper sections III-IV): which force profile, at which stride, and the
rope force loop designed for it.  Pure functions; :func:`plan_trainer` is the design step the run hands to
``ctx.design`` (off the loop) before a trainer B, :func:`references` turns its profiles into the step objects
the control law follows.

The default profile is re-timed at every detected opposite heel strike (``profile="phase_locked"``): the paper's
fixed-frequency sinusoid (``profile="sinusoid"``) drifts out of phase with a walker whose stride varies from
cycle to cycle, and on the simulated patients (which do not entrain to the pulls) it leaves B's asymmetry at A's
level over seeds 1-3, while the phase-locked profile lowers it as Table II reports
(tests/integration/test_aba_gait_protocol.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Mapping, Sequence

import numpy as np

from backend.domain.analysis.force_profile import ForceProfile, PhaseLockedProfile, SinusoidProfile
from backend.domain.control.ndt_force_loop import ForceLoopDesign, ForceReference, RopeForceLoop, design_force_loop
from backend.domain.protocols.aba_gait_params import OPPOSITE, SIDES, AbaGaitParams

#: sources of the trainer's profile, as the results name them
FROM_THERAPIST = "this visit's therapist"
FROM_DATABASE = "the patient's expert database"
FROM_DEFAULTS = "defaults at the measured stride"


@dataclass(frozen=True)
class TrainerPlan:
    """What a trainer B starts with: the profile's source, the profile per side, the force loop's design and
    each rope's discrete loop."""

    source: str
    profiles: dict[str, ForceProfile]
    design: ForceLoopDesign
    loops: dict[str, RopeForceLoop]


def recent_stride_s(heel_strikes: Mapping[str, Sequence[float]]) -> float | None:
    """Median of the last ten stride periods of both legs (None before 6 strides in 0.5-4 s)."""
    strides: list[float] = []
    for s in SIDES:
        hs = list(heel_strikes[s][-11:])
        strides += [b - a for a, b in zip(hs, hs[1:]) if 0.5 < b - a < 4.0]
    if len(strides) < 6:
        return None
    return float(np.median(strides))


def default_profiles(p: AbaGaitParams, limit_lb: float, stride_s: float) -> dict[str, ForceProfile]:
    """The trainer's profile when none is learnt or stored: the parameters' defaults at the measured stride."""
    return {s: ForceProfile(side=s, f_max_lb=min(p.default_f_max_lb, limit_lb),
                            f_min_lb=min(p.default_f_min_lb, limit_lb), frequency_hz=1.0 / stride_s,
                            pull_delay_s=p.default_pull_delay_pct / 100.0 * stride_s,
                            pull_phase_pct=p.default_pull_delay_pct, n_cycles=0) for s in SIDES}


def build_force_loops(reference_path: Literal["paper", "two_dof"], frequency_hz: float, rate_hz: float,
                      u_limit: Mapping[str, float]) -> tuple[ForceLoopDesign, dict[str, RopeForceLoop]]:
    """The rope force loop's design at the profile frequency (the paper's ``W K_inf``, NDT section IV) and each
    rope's discrete loop (9-32 ms: off the loop)."""
    design = design_force_loop("paper", reference_path, frequency_hz)
    return design, {s: design.runtime(rate_hz, u_limit[s]) for s in SIDES}


def plan_trainer(p: AbaGaitParams, limit_lb: float, rate_hz: float, u_limit: Mapping[str, float],
                 learned: Mapping[str, ForceProfile] | None, stored: Mapping[str, ForceProfile] | None,
                 calibrated_stride_s: float | None, heel_strikes: Mapping[str, Sequence[float]]) -> TrainerPlan:
    """The trainer's profile (this visit's therapist's, else the patient's stored one, else the defaults at the
    live detector's stride), re-timed at the stride measured now, and the force loop designed for it.

    The FFT's resolution over a B phase (1/360 s = 0.003 Hz, ~0.5 % of the stride frequency) lets a
    fixed-frequency sinusoid drift by a whole cycle over B; the stride measured now is the better frequency
    for the paper's fixed sinusoid (the phase-locked profile re-times itself anyway)."""
    if learned is not None:
        source, prof = FROM_THERAPIST, dict(learned)
    elif stored is not None:
        source, prof = FROM_DATABASE, dict(stored)
    else:
        source, prof = FROM_DEFAULTS, default_profiles(
            p, limit_lb, calibrated_stride_s if calibrated_stride_s is not None else 1.5)
    stride = recent_stride_s(heel_strikes)
    if stride is not None:
        prof = {s: prof[s].model_copy(update={"frequency_hz": 1.0 / stride}) for s in SIDES}
    freq = 0.5 * (prof["left"].frequency_hz + prof["right"].frequency_hz)
    design, loops = build_force_loops(p.reference_path, freq, rate_hz, u_limit)
    return TrainerPlan(source, prof, design, loops)


def references(mode: Literal["sinusoid", "phase_locked"], profiles: Mapping[str, ForceProfile],
               limit_lb: float, heel_strikes: Mapping[str, Sequence[float]]) -> dict[str, ForceReference]:
    """Each rope's reference step object, timed from the newest opposite heel strike: phase-locked (re-timed
    by :meth:`PhaseLockedProfile.heel_strike` at every later one), or the paper's sinusoid with its maximum
    ``pull_delay_s`` after that strike."""
    out: dict[str, ForceReference] = {}
    for s in SIDES:
        hs = heel_strikes[OPPOSITE[s]]
        if mode == "phase_locked":
            pl = PhaseLockedProfile.from_profile(profiles[s], max_force_lb=limit_lb)
            if hs:
                pl.heel_strike(hs[-1])
            out[s] = pl
        else:
            sp = SinusoidProfile.from_profile(profiles[s], max_force_lb=limit_lb)
            if hs:
                t_peak = hs[-1] + profiles[s].pull_delay_s
                sp.phase_rad = math.pi / 2.0 - 2.0 * math.pi * sp.frequency_hz * t_peak
            out[s] = sp
    return out

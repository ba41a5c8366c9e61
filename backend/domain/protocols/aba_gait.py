"""``aba_gait``: A-B-A gait trials with the automatic NDT rope trainer (NDT paper sections II-V).

Phases: ``tare`` (ropes slack: the load cells' zero), ``A1`` (walking, no pulls), ``B`` (guided by the therapist's
hands or by the trainer's motors), ``A2`` (walking, no pulls).  A visit can run both guides with a rest between
(``visit="therapist_then_trainer"`` as in the paper, or the reverse): phases ``A1_th, B_th, A2_th, rest, A1_tr, B_tr,
A2_tr``, and the results compare the two as Table II does.

In the loop (250 Hz by default, see ``backend.domain.control.ndt_force_loop`` for the choice):
- every motion-capture frame feeds the live gait-event detector (``live_gait``): per-cycle Asym_SP and Asym_SL
  (NDT eqs. 12-13) for the live view and the patient display, and the opposite heel strikes for a phase-locked
  profile;
- in a trainer B phase each rope follows its force profile (eq. 1 kept inside [F_min, F_max], see
  ``force_profile``) through the H-infinity loop.  The default profile is re-timed at every detected opposite heel
  strike: the paper's fixed-frequency sinusoid (``profile="sinusoid"``) drifts out of phase with a walker whose
  stride varies from cycle to cycle, and on the simulated patients (which do not entrain to the pulls) it leaves
  B's asymmetry at A's level over seeds 1-3, while the phase-locked profile lowers it as Table II reports
  (measured: tests/integration/test_aba_gait_protocol.py).  The rope force is ramped in over ``ramp_s`` at the
  start of B and out at its end, capped at the patient's rope force limit; outside B the motors are idle;
- in a therapist B phase the motors are idle and the therapist's pulls are measured; at its end the expert profile
  (section III: dominant frequency, mean maxima/minima, timing after the opposite heel strike) is extracted and used
  by a following trainer B, and stored on the patient.

Off the loop (``ctx.offload``; ``backend/domain/runner/loop_guard.py`` makes a design or fit in a hook fail the
tests): the gait detector's calibration, the force loop's design (started once B may start and awaited by the
phase before it, ``phase_may_end``), the therapist's profile (awaited by a following trainer B) and the block
analyses (collected by the results).  Under SimClock they run at once, so a simulated session is as before.

Safety: a trainer B cannot start before the live gait detector is calibrated and has seen
``MIN_STRIDES_FOR_B`` strides (the phase-locked profile and the stride frequency need them; started earlier,
the profile switched on mid-B as a step that drove the ropes to 23.5-29 lb against a 20 lb limit): a person's
"next phase" into it is refused with the reason (``advance_refusal``, the API's 409; shown live as
``advance_blocked``), and A's end is held until then (at most ``B_HOLD_MAX_S``, then a fault).  The rope force
limit is declared to the runner's force governor (``patient_limits``: per rope, on its load cell, minus the
tare), which shrinks the motor command in a band below the limit and caps its contribution, so the limit is
not overrun; the actuators are rate- and range-limited by the supervisor; a rope force more than
``over_limit_margin_lb`` above the limit for 0.25 s still faults the session (ropes released: the second
line); a load cell at its 50 lb full scale raises the overload flag, which the supervisor treats as out of
range (fault, ropes released); the e-stop and the load-cell watchdog release the ropes.

Results: per phase mean/SD/n of both indices from the offline Zeni detection of the whole block (the live detector
is for display), Table II layout with improvement marks, the Fig. 8 per-cycle series, force tracking RMSE per side
over the trainer's B after its ramp-in and before its ramp-out, the force profile used and learnt.
"""

from __future__ import annotations

import math
from array import array
from bisect import bisect_left
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, Literal, Mapping, Sequence

import numpy as np
from pydantic import Field

from backend.domain.analysis.asymmetry import cycles_from_events, phase_summaries, split_by_phase, table_ii
from backend.domain.analysis.force_profile import (
    ForceProfile,
    PhaseLockedProfile,
    SinusoidProfile,
    build_expert_profiles,
)
from backend.domain.analysis.gait_events import detect_gait_events
from backend.domain.analysis.live_gait import LiveAxes, LiveGaitEvents
from backend.domain.control.ndt_force_loop import ForceLoopDesign, RopeForceLoop, design_force_loop
from backend.domain.devices.base import ChannelSpec, PatientLimit, Sample, Side, StationInfo, StreamSpec
from backend.domain.protocols.base import (
    SAFETY,
    Phase,
    ProtocolDefinition,
    ProtocolParams,
    ProtocolRun,
    RunContext,
)

SIDES: tuple[Side, ...] = ("left", "right")
OPPOSITE = {"left": "right", "right": "left"}
GUIDE_SUFFIX = {"therapist": "th", "trainer": "tr"}
#: markers the analysis needs (heels, toes, pelvis); the rest of the Helen Hayes set is not buffered
ANALYSIS_MARKERS = ("LHEE", "RHEE", "LTOE", "RTOE", "SACR", "LPSI", "RPSI", "LASI", "RASI")
CALIBRATION_S = 10.0  # walking needed before the live detector's axes are found
#: strides the live detector must have seen before a trainer B may start (``_recent_stride_s`` needs as many)
MIN_STRIDES_FOR_B = 6
#: the longest A is held on past its end waiting for that calibration; then the session faults
B_HOLD_MAX_S = 120.0
#: the longest A is held on for the force loop's design (off the loop, ``ctx.offload``); then the session
#: faults
DESIGN_MAX_S = 10.0
#: the longest the results wait for an offloaded block analysis or profile learning (after the loop)
RESULTS_WAIT_S = 120.0
DEFAULT_FORCE_LIMIT_LB = 15.0
#: what a trainer B starts with: profile source, profile per side, force-loop design, discrete loop per rope
TrainerPlan = tuple[str, dict[str, ForceProfile], ForceLoopDesign, dict[str, RopeForceLoop]]


class AbaGaitParams(ProtocolParams):
    guide: Literal["therapist", "trainer"] = Field("trainer", description="who guides in B (single A-B-A)")
    visit: Literal["single", "therapist_then_trainer", "trainer_then_therapist"] = Field(
        "single", description="one A-B-A, or both guides with a rest between (the paper: therapist first)")
    tare_s: float = Field(3.0, ge=1.0, le=30.0, description="tare phase, ropes slack (s)")
    a1_s: float = Field(180.0, ge=20.0, le=1800.0, description="A (before treatment) duration (s)")
    b_s: float = Field(360.0, ge=20.0, le=3600.0, description="B (treatment) duration (s)")
    a2_s: float = Field(180.0, ge=20.0, le=1800.0, description="A' (after treatment) duration (s)")
    rest_s: float = Field(1800.0, ge=0.0, le=7200.0,
                          description="rest of the patient between the two A-B-A (s); the paper: about 30 min")
    rest_phase_s: float = Field(60.0, ge=5.0, le=7200.0,
                                description="length of the rest phase in the session (s); advance it by hand")
    force_limit_lb: float | None = Field(None, json_schema_extra=SAFETY, gt=0.5, le=40.0,
                                         description="rope force limit (lb); default: the patient's, else 15 lb")
    over_limit_margin_lb: float = Field(3.0, json_schema_extra=SAFETY, ge=0.5, le=10.0,
                                        description="fault above limit + margin (lb)")
    ramp_s: float = Field(5.0, json_schema_extra=SAFETY, ge=0.0, le=60.0,
                          description="ramp-in and ramp-out of the trainer's force (s)")
    profile: Literal["sinusoid", "phase_locked"] = Field(
        "phase_locked", description="re-timed at each detected opposite heel strike (default), or the paper's "
        "fixed-frequency sinusoid (drifts out of phase unless the patient entrains to it)")
    reference_path: Literal["paper", "two_dof"] = Field(
        "two_dof", description="paper: C_pre on the whole reference; two_dof: mean fed forward (see docs)")
    loop_rate_hz: float = Field(250.0, ge=200.0, le=1000.0, description="force loop rate (Hz)")
    default_f_max_lb: float = Field(6.0, json_schema_extra=SAFETY, gt=0.5, le=40.0,
                                    description="trainer profile when none is learnt (lb)")
    default_f_min_lb: float = Field(1.0, json_schema_extra=SAFETY, ge=0.5, le=20.0,
                                    description="trainer profile when none is learnt (lb)")
    default_pull_delay_pct: float = Field(5.0, ge=-30.0, le=60.0,
                                          description="force maximum after the opposite heel strike (% of cycle)")


def block_phases(params: AbaGaitParams, guide: str, suffix: str) -> list[Phase]:
    sfx = f"_{suffix}" if suffix else ""
    who = "therapist" if guide == "therapist" else "NDT trainer"
    return [
        Phase(f"A1{sfx}", f"A: walking before treatment ({who} block)", params.a1_s, "phase"),
        Phase(f"B{sfx}", f"B: walking guided by the {who}", params.b_s, "phase"),
        Phase(f"A2{sfx}", f"A': walking after treatment ({who} block)", params.a2_s, "phase"),
    ]


class _Buffer:
    """Append-only columns of floats (plain ``array('d')``: no numpy per sample)."""

    def __init__(self, names: Sequence[str]) -> None:
        self.t = array("d")
        self.cols = {n: array("d") for n in names}

    def add(self, t: float, values: Mapping[str, float]) -> None:
        self.t.append(t)
        for n, col in self.cols.items():
            col.append(values.get(n, math.nan))

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Copies of the samples with ``t0 <= t < t1``.  Safe from a worker thread while the loop appends: no
        buffer is exported (an exported ``array`` cannot grow), each column is copied by one slice."""
        i0, i1 = bisect_left(self.t, t0), bisect_left(self.t, t1)
        return _copy(self.t, i0, i1), {n: _copy(c, i0, i1) for n, c in self.cols.items()}


class AbaGaitRun(ProtocolRun):
    def __init__(self, params: AbaGaitParams, station: StationInfo, patient: Mapping[str, Any],
                 phases: list[Phase]) -> None:
        self.p = params
        self.control_rate_hz = params.loop_rate_hz
        self.paretic: str = patient["paretic_side"]
        self.patient_code = str(patient.get("code") or "patient")
        self.limit_lb = params.force_limit_lb or patient.get("rope_force_limit_lb") or DEFAULT_FORCE_LIMIT_LB
        self.phases = phases
        mocap = station.stream("mocap")
        present = {c.name[: -len("_x_mm")] for c in mocap.channels if c.name.endswith("_x_mm")}
        self.markers = [m for m in ANALYSIS_MARKERS if m in present]
        # the force loop saturates where the force governor caps the motor command (limit / the drive's
        # largest gain): its anti-windup then knows the command it really gets (measured: with the +-10 kHz
        # actuator range as its limit, the loop wound up against the governor's cap and held the rope at the
        # band for 50 s)
        self.u_limit: dict[str, float] = {s: self._motor_cap(station, s) for s in SIDES}
        self.mocap = _Buffer([f"{m}_{a}_mm" for m in self.markers for a in "xyz"])
        self.forces = _Buffer(["left", "right", "left_ref", "right_ref"])
        self.tare = {s: [0.0, 0] for s in SIDES}
        self.offset = {s: 0.0 for s in SIDES}
        self.force = {s: 0.0 for s in SIDES}  # latest tared reading (held between 60 Hz samples)
        self.over_since: dict[str, float | None] = {s: None for s in SIDES}
        self.phase: Phase | None = None
        self.phase_t0 = 0.0
        self.boundaries: dict[str, tuple[float, float]] = {}
        self.live: LiveGaitEvents | None = None
        self._gait_fit: Future[tuple[Any, LiveAxes]] | None = None
        self.live_cycles: list[dict[str, Any]] = []
        self.walk_t0: float | None = None
        self.loops: dict[str, RopeForceLoop] | None = None
        self.profiles: dict[str, Any] = {}
        self.profile_source: str | None = None
        self.profile_used: dict[str, Any] | None = None
        self.learned: dict[str, ForceProfile] | None = None
        stored = (patient.get("models") or {}).get("ndt_force_profile")
        self.stored_profile: dict[str, ForceProfile] | None = None
        if isinstance(stored, dict) and all(s in stored for s in SIDES):
            try:
                self.stored_profile = {s: ForceProfile.model_validate(stored[s]) for s in SIDES}
            except ValueError:
                self.stored_profile = None
        self.sq_err = {s: [0.0, 0] for s in SIDES}
        self.block_results: dict[str, dict[str, Any]] = {}
        self.block_cycles: list[dict[str, Any]] = []
        self.loop_design: dict[str, Any] | None = None
        self.b_window: tuple[float, float] | None = None
        self.analysis_errors: list[str] = []
        self.next_phase: Phase | None = phases[0] if phases else None
        self.hold_since: float | None = None
        self.blocked_shown: str | None = None
        # work off the loop (``ctx.offload``, see phase_may_end): the trainer's profile and force-loop design,
        # the therapist's profile being learnt, the block analyses not collected yet
        self._loop_job: Future[TrainerPlan] | None = None
        self._wait_since: float | None = None
        self._learn_job: Future[dict[str, ForceProfile]] | None = None
        self._block_jobs: list[tuple[str, Future[tuple[dict[str, Any], list[dict[str, Any]]]]]] = []

    # -- streams ---------------------------------------------------------------------------------------
    def derived_streams(self) -> Sequence[StreamSpec]:
        force = tuple(
            ChannelSpec(f"{s}_{k}", "lb", -100.0, 100.0, side=s, role=role, part="rope")
            for s in SIDES for k, role in (("ref_lb", "reference"), ("force_tared_lb", "tared_force"))
        )
        cycles = tuple(ChannelSpec(n, u, -1e6, 1e6, role="estimate") for n, u in (
            ("asym_sp_pct", "%"), ("asym_sl_pct", "%"), ("swing_paretic_s", "s"), ("swing_non_paretic_s", "s"),
            ("step_paretic_m", "m"), ("step_non_paretic_m", "m")))
        return (StreamSpec("force_ref", 60.0, force), StreamSpec("gait_cycles", 1.0, cycles))

    # -- phases ----------------------------------------------------------------------------------------
    def _guide_of(self, phase: Phase) -> str:
        if phase.name.endswith("_th"):
            return "therapist"
        if phase.name.endswith("_tr"):
            return "trainer"
        return self.p.guide

    @staticmethod
    def _part(phase: Phase) -> str:
        return phase.name.split("_")[0]

    # -- safety: patient limits and phase-B gating --------------------------------------------------------
    def _motor_cap(self, station: StationInfo, side: str) -> float:
        spec = station.actuator(f"{side}_motor_rate_khz")
        if spec.gain_per_unit:
            return min(spec.high, float(self.limit_lb) / spec.gain_per_unit)
        return spec.high

    def patient_limits(self) -> list[PatientLimit]:
        """The rope force limit for the runner's force governor, per rope on its own load cell (minus its
        tare)."""
        return [PatientLimit(f"{s}_motor_rate_khz", float(self.limit_lb), offset=self.offset[s],
                             channels=(f"load_cells.{s}_force_lb",)) for s in SIDES]

    def _is_trainer_b(self, phase: Phase | None) -> bool:
        return phase is not None and self._part(phase) == "B" and self._guide_of(phase) == "trainer"

    def b_not_ready(self) -> str | None:
        """Why a trainer B cannot start yet (the live gait detector's calibration), or None when it can."""
        if self.live is None:
            walked = 0.0
            if self.walk_t0 is not None and len(self.mocap.t):
                walked = self.mocap.t[-1] - self.walk_t0
            if self._gait_fit is not None:
                return "phase B needs the gait detector's calibration: calibrating"
            return (f"phase B needs the gait detector's calibration: {min(walked, CALIBRATION_S):.0f} of "
                    f"{CALIBRATION_S:.0f} s of walking recorded")
        n = self._strides_seen()
        if n < MIN_STRIDES_FOR_B:
            return f"phase B needs the gait detector's calibration: {n} of {MIN_STRIDES_FOR_B} strides seen"
        return None

    def _strides_seen(self) -> int:
        if self.live is None:
            return 0
        n = 0
        for s in SIDES:
            hs = self.live.hs[s][-(MIN_STRIDES_FOR_B + 1):]
            n += sum(1 for a, b in zip(hs, hs[1:]) if 0.5 < b - a < 4.0)
        return n

    def advance_refusal(self, phase: Phase, next_phase: Phase | None, ctx: RunContext) -> str | None:
        """The runner asks before a person's "next phase": the tare cannot be skipped (the load cells' zero,
        which the force governor's readings are taken from, is measured in it); a trainer B is refused until
        it can start."""
        if self._part(phase) == "tare":
            return "the tare phase cannot be skipped: the load cells' zero is measured in it (ropes slack)"
        return self.b_not_ready() if self._is_trainer_b(next_phase) else None

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        """A phase before a trainer B is held on until B can start: the gait detector's calibration (bounded
        by ``B_HOLD_MAX_S``, then a fault), then the force loop's design, which starts here off the loop
        (``ctx.offload``: 9-32 ms of H-infinity loop shaping, 2-8 periods at 250 Hz) and is awaited (bounded
        by ``DESIGN_MAX_S``).  Under SimClock the design is done at once and B starts at the same tick as
        before."""
        self._collect_learnt(ctx)
        if not self._is_trainer_b(self.next_phase):
            return True
        why = self.b_not_ready()
        if why is None:
            if self.hold_since is not None:
                held = ctx.t_s - self.hold_since
                ctx.event("setting", f"{phase.name} held {held:.1f} s for B's calibration",
                          {"held_s": round(held, 3)})
                self.hold_since = None
            return self._force_loop_ready(phase, ctx)
        if self.hold_since is None:
            self.hold_since = ctx.t_s
            ctx.alarm("medium", "phase_held", f"{phase.name} continues: {why}")
        elif ctx.t_s - self.hold_since > B_HOLD_MAX_S:
            ctx.fault(f"{why} ({B_HOLD_MAX_S:.0f} s after {phase.name} was due to end)")
        return False

    def _force_loop_ready(self, phase: Phase, ctx: RunContext) -> bool:
        """Start the trainer's force-loop design off the loop (once B may start); whether it is done."""
        if self._wait_since is None:
            self._wait_since = ctx.t_s
        if self._loop_job is None and self._learn_job is None:  # the therapist's profile, if any, is in
            self._loop_job = ctx.offload(self._prepare_trainer)
        job = self._loop_job
        if job is not None and job.done():
            exc = job.exception()
            if exc is not None:
                ctx.fault(f"the force loop could not be designed: {exc}")
                return False
            self._wait_since = None
            return True
        if ctx.t_s - self._wait_since > DESIGN_MAX_S:
            what = "the therapist's profile" if job is None else "the force loop's design"
            ctx.fault(f"{what} not ready {DESIGN_MAX_S:.0f} s after {phase.name} was due to end")
        return False

    def _show_blocked(self, ctx: RunContext) -> None:
        """Live field ``advance_blocked``: why the Next-phase button cannot advance now (None: it can)."""
        why = self.advance_refusal(self.phase, self.next_phase, ctx) if self.phase is not None else None
        if why != self.blocked_shown:
            self.blocked_shown = why
            ctx.set_live("advance_blocked", why)

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self.phase = phase
        self.phase_t0 = ctx.t_s
        i = self.phases.index(phase) if phase in self.phases else -1
        self.next_phase = self.phases[i + 1] if 0 <= i < len(self.phases) - 1 else None
        self.hold_since = None
        self._show_blocked(ctx)
        part = self._part(phase)
        if phase.name == "A1" or phase.name.startswith("A1_"):
            if self.walk_t0 is None:
                self.walk_t0 = ctx.t_s
        if part == "tare":
            return
        if part == "rest":
            rest = getattr(ctx.station, "rest", None)
            if callable(rest):
                rest(self.p.rest_s)  # the simulated patient recovers as after the paper's 30 min
            ctx.event("setting", f"rest: patient resting {self.p.rest_s:.0f} s", {"rest_s": self.p.rest_s})
            return
        if part == "B":
            end = ctx.t_s + (phase.duration_s or 0.0)
            if self._guide_of(phase) == "therapist":
                therapist = getattr(ctx.station, "therapist", None)
                if therapist is not None:
                    therapist.engage(ctx.t_s)
                ctx.event("setting", "therapist guiding", {})
            else:
                self._start_trainer(ctx, end)

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        self.boundaries[phase.name] = (self.phase_t0, ctx.t_s)
        part = self._part(phase)
        if part == "tare":
            for s in SIDES:
                total, n = self.tare[s]
                self.offset[s] = total / n if n else 0.0
            ctx.event("setting", "load cells tared", {f"{s}_offset_lb": round(self.offset[s], 4) for s in SIDES})
        elif part == "B":
            if self._guide_of(phase) == "therapist":
                therapist = getattr(ctx.station, "therapist", None)
                if therapist is not None:
                    therapist.release()
                self._learn_profile(phase, ctx)
            else:
                self.loops = None
        elif part == "A2":
            self._analyse_block(self._guide_of(phase), phase.name[2:], ctx)

    # -- trainer ---------------------------------------------------------------------------------------
    def _prepare_trainer(self) -> TrainerPlan:
        """The trainer's profile (source and per side), its force-loop design and each rope's discrete loop:
        offloaded when B may start (phase_may_end).  In the worker it reads what the loop no longer changes
        (the learnt or stored profile, the detector's axes) and the newest heel strikes (a list slice)."""
        source, prof = self._plan_trainer()
        freq = 0.5 * (prof["left"].frequency_hz + prof["right"].frequency_hz)
        design, loops = _build_force_loops(self.p.reference_path, freq, self.control_rate_hz, dict(self.u_limit))
        return source, prof, design, loops

    def _plan_trainer(self) -> tuple[str, dict[str, ForceProfile]]:
        """The trainer's profile: its source and one per side, at the stride measured now."""
        source, prof = self._profile_for_trainer()
        stride = self._recent_stride_s()
        if stride is not None:
            # The FFT's resolution over a B phase (1/360 s = 0.003 Hz, ~0.5 % of the stride frequency) lets a
            # fixed-frequency sinusoid drift by a whole cycle over B; the stride measured now is the better
            # frequency for the paper's fixed sinusoid (the phase-locked profile re-times itself anyway).
            prof = {s: prof[s].model_copy(update={"frequency_hz": 1.0 / stride}) for s in SIDES}
        return source, prof

    def _start_trainer(self, ctx: RunContext, b_end: float) -> None:
        """Switch the ropes' force loops on, with the design made off the loop as A ended (phase_may_end)."""
        job, self._loop_job = self._loop_job, None
        if job is None or not job.done() or job.exception() is not None:
            ctx.fault("trainer B started without its force loop's design")  # phase_may_end prevents it
            return
        source, prof, design, loops = job.result()
        self.loop_design = design.to_dict()
        self.loops = loops
        self.profiles = {}
        for s in SIDES:
            if self.p.profile == "phase_locked":
                pl = PhaseLockedProfile.from_profile(prof[s], max_force_lb=self.limit_lb)
                if self.live is not None and self.live.hs[OPPOSITE[s]]:
                    pl.heel_strike(self.live.hs[OPPOSITE[s]][-1])
                self.profiles[s] = pl
            else:
                sp = SinusoidProfile.from_profile(prof[s], max_force_lb=self.limit_lb)
                # align the maximum pull_delay after the latest opposite heel strike (the paper's timing)
                hs = self.live.hs[OPPOSITE[s]] if self.live is not None else []
                if hs:
                    t_peak = hs[-1] + prof[s].pull_delay_s
                    sp.phase_rad = math.pi / 2.0 - 2.0 * math.pi * sp.frequency_hz * t_peak
                self.profiles[s] = sp
        self.profile_source = source
        self.profile_used = {s: prof[s].model_dump() for s in SIDES}
        self.b_window = (ctx.t_s, b_end)
        ctx.event("setting", f"trainer guiding: {self.p.profile} profile from {source}",
                  {"profile": self.profile_used, "force_limit_lb": self.limit_lb, "loop": self.loop_design})

    def _recent_stride_s(self) -> float | None:
        """Median of the last ten stride periods of both legs from the live detector (None before ~6 strides)."""
        if self.live is None:
            return None
        strides = []
        for s in SIDES:
            hs = self.live.hs[s][-11:]
            strides += [b - a for a, b in zip(hs, hs[1:]) if 0.5 < b - a < 4.0]
        if len(strides) < 6:
            return None
        return float(np.median(strides))

    def _profile_for_trainer(self) -> tuple[str, dict[str, ForceProfile]]:
        if self.learned is not None:
            return "this visit's therapist", self.learned
        if self.stored_profile is not None:
            return "the patient's expert database", self.stored_profile
        stride = self.live.axes.stride_period_s if self.live is not None else 1.5
        out: dict[str, ForceProfile] = {}
        for s in SIDES:
            out[s] = ForceProfile(side=s, f_max_lb=min(self.p.default_f_max_lb, self.limit_lb),
                                  f_min_lb=min(self.p.default_f_min_lb, self.limit_lb), frequency_hz=1.0 / stride,
                                  pull_delay_s=self.p.default_pull_delay_pct / 100.0 * stride,
                                  pull_phase_pct=self.p.default_pull_delay_pct, n_cycles=0)
        return "defaults at the measured stride", out

    def _ramp(self, t: float) -> float:
        if self.b_window is None:
            return 0.0
        a, b = self.b_window
        if self.p.ramp_s <= 0:
            return 1.0 if a <= t < b else 0.0
        return max(0.0, min(1.0, (t - a) / self.p.ramp_s, (b - t) / self.p.ramp_s))

    def _reference(self, side: str, t: float) -> tuple[float, float]:
        prof = self.profiles[side]
        k = self._ramp(t)
        mean = 0.5 * (prof.f_min_lb + prof.f_max_lb)
        return min(k * prof(t), self.limit_lb), min(k * mean, self.limit_lb)

    # -- the loop ----------------------------------------------------------------------------------------
    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        phase = self.phase
        part = self._part(phase) if phase is not None else "tare"
        trainer_on = self.loops is not None
        for smp in samples:
            if smp.stream == "load_cells":
                self._on_load_cells(smp, part, trainer_on, ctx)
            elif smp.stream == "mocap":
                self._on_mocap(smp, ctx)
        if not trainer_on:
            return {"left_motor_rate_khz": 0.0, "right_motor_rate_khz": 0.0}
        out = {}
        for s in SIDES:
            ref, mean = self._reference(s, t_s)
            out[f"{s}_motor_rate_khz"] = self.loops[s].step(ref, mean, self.force[s])  # type: ignore[index]
        return out

    def _on_load_cells(self, smp: Sample, part: str, trainer_on: bool, ctx: RunContext) -> None:
        v = smp.values
        row: dict[str, float] = {}
        for s in SIDES:
            raw = v.get(f"{s}_force_lb", math.nan)
            if math.isnan(raw):
                continue
            if part == "tare":
                self.tare[s][0] += raw
                self.tare[s][1] += 1
                continue
            f = raw - self.offset[s]
            self.force[s] = f
            row[f"{s}_force_tared_lb"] = f
            if f > self.limit_lb + self.p.over_limit_margin_lb:
                since = self.over_since[s]
                if since is None:
                    self.over_since[s] = smp.t_s
                elif smp.t_s - since >= 0.25:
                    ctx.fault(f"{s} rope force {f:.1f} lb above the limit {self.limit_lb:.1f} lb "
                              f"+ {self.p.over_limit_margin_lb:.1f} lb for 0.25 s")
            else:
                self.over_since[s] = None
        if part == "tare" or not row:
            return
        refs: dict[str, float] = {}
        if trainer_on:
            for s in SIDES:
                refs[s] = self._reference(s, smp.t_s)[0]
                row[f"{s}_ref_lb"] = refs[s]
            a, b = self.b_window  # type: ignore[misc]
            if a + self.p.ramp_s <= smp.t_s <= b - self.p.ramp_s:
                for s in SIDES:
                    if f"{s}_force_tared_lb" in row:
                        e = row[f"{s}_force_tared_lb"] - refs[s]
                        self.sq_err[s][0] += e * e
                        self.sq_err[s][1] += 1
        else:
            therapist = getattr(ctx.station, "therapist", None)
            if therapist is not None and getattr(therapist, "engaged", False):
                left, right = therapist.pull_lb(smp.t_s)  # what the therapist means to pull (sim only)
                row["left_ref_lb"], row["right_ref_lb"] = left, right
        ctx.record("force_ref", smp.t_s, row)
        self.forces.add(smp.t_s, {"left": row.get("left_force_tared_lb", math.nan),
                                  "right": row.get("right_force_tared_lb", math.nan),
                                  "left_ref": row.get("left_ref_lb", math.nan),
                                  "right_ref": row.get("right_ref_lb", math.nan)})

    def _on_mocap(self, smp: Sample, ctx: RunContext) -> None:
        self.mocap.add(smp.t_s, smp.values)
        if self.walk_t0 is None:
            return
        if self.blocked_shown is not None:
            self._show_blocked(ctx)
        if self.live is None:
            if self._gait_fit is None and smp.t_s - self.walk_t0 >= CALIBRATION_S:
                self._calibrate_live(smp.t_s, ctx)
            if self._gait_fit is not None and self._gait_fit.done():
                self._live_calibrated(smp.t_s, ctx)
            return
        events = self.live.feed(smp.t_s, smp.values)
        if not events:
            return
        for kind, side, t in events:
            if kind == "hs" and self.loops is not None and self.p.profile == "phase_locked":
                prof = self.profiles.get(OPPOSITE[side])
                if isinstance(prof, PhaseLockedProfile):
                    prof.heel_strike(t)
        cycle = self.live.latest_cycle()
        if cycle is not None:
            self._on_live_cycle(cycle, ctx)

    def _calibrate_live(self, t_s: float, ctx: RunContext) -> None:
        """Find the walking axes from the first ``CALIBRATION_S`` of walking (offline detector, Zeni et al.), off
        the loop (``ctx.offload``: 14 ms, 3-4 periods of the 250 Hz force loop); the live detector starts when done."""
        t, cols = self.mocap.window(self.walk_t0 or 0.0, t_s + 1e-9)
        markers = {m: np.stack([cols[f"{m}_{a}_mm"] for a in "xyz"], axis=1) for m in self.markers}
        self._gait_fit = ctx.offload(_fit_live_axes, t, markers, tuple(self.markers))

    def _live_calibrated(self, t_s: float, ctx: RunContext) -> None:
        fut, self._gait_fit = self._gait_fit, None
        assert fut is not None
        try:
            ev, axes = fut.result()
        except ValueError as exc:
            self.walk_t0 = t_s  # try again on the next window
            ctx.alarm("medium", "gait_calibration", f"gait detection not calibrated yet: {exc}")
            return
        self.live = LiveGaitEvents(axes, self.paretic)  # type: ignore[arg-type]
        ctx.event("setting", "gait detection calibrated",
                  {"stride_period_s": round(ev.stride_period_s, 3), "mode": ev.axes.mode,
                   "pelvis": ev.axes.pelvis_reference})

    def _on_live_cycle(self, cycle: Any, ctx: RunContext) -> None:
        phase = self.phase.name if self.phase else None
        entry = {"t_end_s": cycle.t_end_s, "phase": phase, "asym_sp_pct": cycle.asym_sp_pct,
                 "asym_sl_pct": cycle.asym_sl_pct}
        self.live_cycles.append(entry)
        ctx.record("gait_cycles", cycle.t_end_s, {
            "asym_sp_pct": cycle.asym_sp_pct, "asym_sl_pct": cycle.asym_sl_pct,
            "swing_paretic_s": cycle.swing_paretic_s, "swing_non_paretic_s": cycle.swing_non_paretic_s,
            "step_paretic_m": cycle.step_length_paretic_m, "step_non_paretic_m": cycle.step_length_non_paretic_m})
        recent = [c["asym_sp_pct"] for c in self.live_cycles[-5:] if math.isfinite(c["asym_sp_pct"])]
        ctx.set_live("cycles", len(self.live_cycles))
        ctx.set_live("last_cycle", {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                                    for k, v in entry.items()})
        ctx.set_live("display", {
            "asymmetry_pct": sum(recent) / len(recent) if recent else None,
            "asymmetry_band_pct": [-10.0, 10.0],
            "message": "Even steps" if recent and abs(sum(recent) / len(recent)) <= 10 else "Take longer steps "
            f"with your {self.paretic} leg",
        })

    # -- analysis ------------------------------------------------------------------------------------------
    # Both run off the loop (``ctx.offload``: gait-event detection over a whole phase or block, 0.1-1 s); done
    # at once under SimClock, so a simulated session's events and results are as when they ran in the hook.
    def _learn_profile(self, phase: Phase, ctx: RunContext) -> None:
        """Learn the therapist's profile from B (section III) off the loop; a following trainer B waits for it
        (``_force_loop_ready``)."""
        a, b = self.boundaries[phase.name]
        self._learn_job = ctx.offload(_learn_expert_profiles, self.mocap, self.forces, tuple(self.markers),
                                      a, b)
        self._collect_learnt(ctx)

    def _collect_learnt(self, ctx: RunContext, wait_s: float = 0.0, quiet: bool = False) -> None:
        job = self._learn_job
        if job is None or (not job.done() and wait_s <= 0.0):
            return
        self._learn_job = None
        try:
            self.learned = job.result(timeout=wait_s or None)
        except FutureTimeout:
            self.analysis_errors.append(f"profile extraction: not finished within {wait_s:.0f} s")
            return
        except ValueError as exc:
            self.analysis_errors.append(f"profile extraction: {exc}")
            if not quiet:
                ctx.alarm("medium", "profile", f"no force profile could be learnt: {exc}")
            return
        if not quiet:
            ctx.event("setting", "expert force profile learnt from the therapist",
                      {s: self.learned[s].model_dump() for s in SIDES})

    def _analyse_block(self, guide: str, suffix: str, ctx: RunContext) -> None:
        """Offline gait events of a whole A-B-A block off the loop; the results collect it."""
        names = {part: f"{part}{suffix}" for part in ("A1", "B", "A2")}
        if not all(n in self.boundaries for n in names.values()):
            return
        t0, t1 = self.boundaries[names["A1"]][0], self.boundaries[names["A2"]][1]
        bounds = {part: self.boundaries[n] for part, n in names.items()}
        job = ctx.offload(_block_analysis, self.mocap, tuple(self.markers), self.paretic, guide, t0, t1,
                          bounds)
        self._block_jobs.append((guide, job))
        if job.done():
            self._collect_blocks(0.0)

    def _collect_blocks(self, wait_s: float) -> None:
        """Take the finished block analyses in their order (waiting up to ``wait_s`` each for the results)."""
        while self._block_jobs:
            guide, job = self._block_jobs[0]
            if not job.done() and wait_s <= 0.0:
                return
            self._block_jobs.pop(0)
            try:
                summary, rows = job.result(timeout=wait_s or None)
            except FutureTimeout:
                self.analysis_errors.append(f"{guide} block: not analysed within {wait_s:.0f} s")
                continue
            except ValueError as exc:
                self.analysis_errors.append(f"{guide} block: {exc}")
                continue
            self.block_results[guide] = summary
            self.block_cycles.extend(rows)

    def on_stop(self, ctx: RunContext, state: str) -> None:
        self.loops = None
        therapist = getattr(ctx.station, "therapist", None)
        if therapist is not None:
            therapist.release()

    def results(self, ctx: RunContext) -> dict[str, Any]:
        # after the loop: wait for what is still being computed off it (RealClock only)
        self._collect_learnt(ctx, RESULTS_WAIT_S, quiet=True)
        self._collect_blocks(RESULTS_WAIT_S)
        main_guide = "trainer" if self.p.visit != "single" else self.p.guide
        phases = self.block_results.get(main_guide, {}).get("phases", {})
        rmse = {s: (math.sqrt(self.sq_err[s][0] / self.sq_err[s][1]) if self.sq_err[s][1] else None) for s in SIDES}
        out: dict[str, Any] = {
            "paretic_side": self.paretic,
            "guide": main_guide,
            "visit": self.p.visit,
            "phases": phases,
            "force_tracking_rmse_lb": rmse,
            "force_tracking_samples": {s: self.sq_err[s][1] for s in SIDES},
            "by_guide": self.block_results,
            "table_ii": table_ii({self.patient_code: {g: r["phases"] for g, r in self.block_results.items()}})
            if self.block_results else None,
            "cycles": self.block_cycles,
            "live_cycles": len(self.live_cycles),
            "force_limit_lb": self.limit_lb,
            "profile": {"mode": self.p.profile, "source": self.profile_source, "used": self.profile_used},
            "force_loop": self.loop_design,
            "method": "gait events: Zeni et al. 2008 coordinate method on heel/toe vs pelvis markers; indices "
                      "NDT eqs. 12-13; RMSE over trainer B after ramp-in and before ramp-out",
            "analysis_errors": self.analysis_errors,
        }
        if self.learned is not None:
            out["learned_profile"] = {s: self.learned[s].model_dump() for s in SIDES}
            out["patient_updates"] = {"models": {"ndt_force_profile": out["learned_profile"]}}
        truth = getattr(ctx.station, "truth", None)
        if callable(truth):
            try:
                t = truth()
                out["simulator_truth"] = {"note": "from the simulator, never measured",
                                          "plants": t.get("plants"), "clipped_samples": t.get("clipped_samples")}
            except Exception:  # noqa: BLE001 - truth is a bonus for simulated sessions
                pass
        return out


def _fit_live_axes(t: np.ndarray, markers: Mapping[str, np.ndarray], names: Sequence[str]) -> tuple[Any, LiveAxes]:
    """The offline gait-event detection of a calibration window and the live detector's axes from it (a pure
    function: it runs in the session's worker thread under RealClock)."""
    ev = detect_gait_events(t, dict(markers))
    return ev, LiveAxes.from_events(ev, list(names))


def _copy(col: array, i0: int, i1: int) -> np.ndarray:
    """``col[i0:i1]`` as a numpy array of its own (one slice of the ``array``: no buffer stays exported)."""
    return np.frombuffer(col[i0:i1], dtype=float) if i1 > i0 else np.empty(0)


def _events(mocap: _Buffer, markers: Sequence[str], t0: float, t1: float) -> Any:
    t, cols = mocap.window(t0, t1)
    xyz = {m: np.stack([cols[f"{m}_{a}_mm"] for a in "xyz"], axis=1) for m in markers}
    return detect_gait_events(t, xyz)


def _learn_expert_profiles(mocap: _Buffer, forces: _Buffer, markers: Sequence[str], t0: float,
                           t1: float) -> dict[str, ForceProfile]:
    """The therapist's expert profile per side from one B phase (runs in the session's worker thread)."""
    ev = _events(mocap, markers, t0, t1)
    t, cols = forces.window(t0, t1)
    return build_expert_profiles(t, cols["left"], cols["right"], ev.left_hs, ev.right_hs)


def _block_analysis(mocap: _Buffer, markers: Sequence[str], paretic: str, guide: str, t0: float, t1: float,
                    bounds: Mapping[str, tuple[float, float]]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Per-phase summaries and per-cycle rows of one A-B-A block (runs in the session's worker thread)."""
    ev = _events(mocap, markers, t0, t1)
    cycles, rejected = cycles_from_events(ev, paretic)  # type: ignore[arg-type]
    by_phase = split_by_phase(cycles, dict(bounds))
    summary = {"phases": phase_summaries(by_phase), "rejected_cycles": rejected,
               "stride_period_s": ev.stride_period_s}
    rows = [{"guide": guide, "phase": part, "t_end_s": c.t_end_s, "asym_sp_pct": _f(c.asym_sp_pct),
             "asym_sl_pct": _f(c.asym_sl_pct)} for part, cs in by_phase.items() for c in cs]
    return summary, rows


def _build_force_loops(reference_path: Literal["paper", "two_dof"], frequency_hz: float, rate_hz: float,
                       u_limit: Mapping[str, float]) -> tuple[ForceLoopDesign, dict[str, RopeForceLoop]]:
    """The rope force loop's design at the profile frequency and each rope's discrete loop (runs in the
    session's worker thread: 9-32 ms)."""
    design = design_force_loop("paper", reference_path, frequency_hz)
    return design, {s: design.runtime(rate_hz, u_limit[s]) for s in SIDES}


def _f(x: float) -> float | None:
    return x if math.isfinite(x) else None


class AbaGait(ProtocolDefinition):
    id = "aba_gait"
    title = "A-B-A gait trial with the NDT rope trainer"
    description = ("Walking before (A), during (B, guided by the therapist or the trainer) and after (A') "
                   "treatment; per-cycle swing-time and step-length asymmetry (NDT paper).")
    stations = ("ndt",)
    Params = AbaGaitParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        assert isinstance(params, AbaGaitParams)
        tare = [Phase("tare", "Tare: ropes slack, patient standing", params.tare_s, "phase", manual_advance=False)]
        if params.visit == "single":
            return tare + block_phases(params, params.guide, "")
        order = ("therapist", "trainer") if params.visit == "therapist_then_trainer" else ("trainer", "therapist")
        rest = [Phase("rest", "Rest between the two A-B-A", params.rest_phase_s, "relax")]
        return (tare + block_phases(params, order[0], GUIDE_SUFFIX[order[0]]) + rest
                + block_phases(params, order[1], GUIDE_SUFFIX[order[1]]))

    def check_patient(self, params: ProtocolParams, patient: Mapping[str, Any]) -> None:
        if patient.get("paretic_side") not in ("left", "right"):
            raise ValueError("the patient record needs a paretic side (left or right) for the asymmetry indices")

    def create_run(self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        assert isinstance(params, AbaGaitParams)
        self.check_patient(params, patient)
        return AbaGaitRun(params, station, patient, self.phases(params))



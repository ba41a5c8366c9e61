"""One run of ``aba_gait`` (see ``aba_gait.py`` for the protocol): the loop's own work and the wiring of the
runner-owned components.  Results are not made here: ``aba_gait_results.compute`` reads the record.

In the loop (250 Hz by default): each load-cell sample is tared (the tare phase measures the zero) and checked
against the over-limit fault; each motion-capture frame feeds the live gait-event detector (``aba_gait_live``:
per-cycle Asym_SP and Asym_SL for the live view and the patient display; the opposite heel strikes re-time a
phase-locked profile).
The ropes are the controller slot ``ropes`` (:data:`ROPES`): in a trainer B the run engages a
:class:`~backend.domain.control.ndt_force_loop.RopeForceLaw`, which the runner steps at the control rate; outside
it the runner holds both motors at their safe value (idle).

Off the loop: the live detector's calibration (``ctx.offload``), the therapist's profile learnt at the end of a
therapist B (``ctx.design("expert_profile")``, awaited by a following trainer B) and the trainer's plan and force
loop design (``ctx.design("force_loop", needed_by=<the trainer's B>)``, started once B may start).

Simulator hooks (``ctx.sim``): on a simulated station the virtual therapist takes the ropes in a therapist B
(``engage``/``release``; its intended pull is recorded as the reference of ``force_ref``) and the simulated
patient rests between two blocks (``rest``).  On a real station (``ctx.sim is None``) the therapist is a person
and the patient rests for real: nothing is called, the events say what happened.
"""

from __future__ import annotations

import math
from concurrent.futures import Future
from typing import Any, Mapping, Sequence

from backend.domain.analysis.force_profile import ForceProfile, PhaseLockedProfile
from backend.domain.control.ndt_force_loop import ROPE_LAW_TERMS, ForceReference, RopeForceLaw
from backend.domain.devices.base import ChannelSpec, PatientLimit, Sample, Side, StationInfo, StreamSpec
from backend.domain.protocols.aba_gait_analysis import SampleBuffer, analysis_markers, learn_from_buffers
from backend.domain.protocols.aba_gait_live import LiveGait
from backend.domain.protocols.aba_gait_params import (
    B_HOLD_MAX_S,
    OPPOSITE,
    PROFILE_WAIT_MAX_S,
    SIDES,
    AbaGaitParams,
    force_limit_lb,
)
from backend.domain.protocols.aba_gait_trainer import TrainerPlan, plan_trainer, references
from backend.domain.protocols.base import Phase, ProtocolRun, RunContext
from backend.domain.runner.components import Components, ControllerSlot

#: the ropes' force control, owned by the runner (both motors claimed; terms recorded in ``ctrl_ropes``)
ROPES = ControllerSlot("ropes", ("left_motor_rate_khz", "right_motor_rate_khz"), terms=ROPE_LAW_TERMS,
                       description="NDT rope force loops (H-infinity loop shaping, NDT section IV) in a trainer B")

#: per rope: (side, its load-cell channel, its tared and reference channels of ``force_ref``)
_LOAD_KEYS: tuple[tuple[Side, str, str, str], ...] = tuple(
    (s, f"{s}_force_lb", f"{s}_force_tared_lb", f"{s}_ref_lb") for s in SIDES)


class AbaGaitRun(ProtocolRun[AbaGaitParams]):
    #: the force loop's design runs in the session's design process under RealClock (ctx.design isolate)
    design_process = True

    def __init__(self, params: AbaGaitParams, station: StationInfo, patient: Mapping[str, Any],
                 phases: list[Phase]) -> None:
        self.p = params
        self.control_rate_hz = params.loop_rate_hz
        self.paretic: Side = patient["paretic_side"]
        self.limit_lb = force_limit_lb(params, patient)
        self.phases = phases
        self.markers = analysis_markers([c.name for c in station.stream("mocap").channels])
        # the force loop saturates where the force governor caps the motor command (limit / the drive's
        # largest gain): its anti-windup then knows the command it really gets (measured: with the +-10 kHz
        # actuator range as its limit, the loop wound up against the governor's cap and held the rope at the
        # band for 50 s)
        self.u_limit: dict[str, float] = {s: self._motor_cap(station, s) for s in SIDES}
        # the run's own copies, for what it computes while it runs (the results read the record)
        self.mocap = SampleBuffer([f"{m}_{a}_mm" for m in self.markers for a in "xyz"])
        self.forces = SampleBuffer(["left", "right"])
        self.tare = {s: [0.0, 0] for s in SIDES}
        self.offset = {s: 0.0 for s in SIDES}
        #: the newest tared reading per rope (held between 60 Hz samples): the control law's input
        self.force: dict[str, float] = {s: 0.0 for s in SIDES}
        self.over_since: dict[str, float | None] = {s: None for s in SIDES}
        self.phase: Phase | None = None
        self.next_phase: Phase | None = phases[0] if phases else None
        self.phase_t0 = 0.0
        #: the live gait detection (from the first A's start)
        self.gait = LiveGait(self.markers, self.paretic, self.mocap)
        self.law: RopeForceLaw | None = None
        self.profiles: dict[str, ForceReference] = {}
        self.learned: dict[str, ForceProfile] | None = None
        stored = (patient.get("models") or {}).get("ndt_force_profile")
        self.stored_profile: dict[str, ForceProfile] | None = None
        if isinstance(stored, dict) and all(s in stored for s in SIDES):
            try:
                self.stored_profile = {s: ForceProfile.model_validate(stored[s]) for s in SIDES}
            except ValueError:
                self.stored_profile = None
        self.hold_since: float | None = None
        self.blocked_shown: str | None = None
        self._profile_wait_since: float | None = None
        self._loop_job: Future[TrainerPlan] | None = None
        self._learn_job: Future[dict[str, ForceProfile]] | None = None

    # -- what the runner owns and records ------------------------------------------------------------------
    def components(self) -> Components:
        return Components(controllers=(ROPES,))

    def derived_streams(self) -> Sequence[StreamSpec]:
        force = tuple(
            ChannelSpec(f"{s}_{k}", "lb", -100.0, 100.0, side=s, role=role, part="rope")
            for s in SIDES for k, role in (("ref_lb", "reference"), ("force_tared_lb", "tared_force"))
        )
        cycles = tuple(ChannelSpec(n, u, -1e6, 1e6, role="estimate") for n, u in (
            ("asym_sp_pct", "%"), ("asym_sl_pct", "%"), ("swing_paretic_s", "s"), ("swing_non_paretic_s", "s"),
            ("step_paretic_m", "m"), ("step_non_paretic_m", "m")))
        return (StreamSpec("force_ref", 60.0, force), StreamSpec("gait_cycles", 1.0, cycles))

    # -- safety: patient limits and phase-B gating ---------------------------------------------------------
    def _motor_cap(self, station: StationInfo, side: str) -> float:
        spec = station.actuator(f"{side}_motor_rate_khz")
        if spec.gain_per_unit:
            return min(spec.high, self.limit_lb / spec.gain_per_unit)
        return spec.high

    def patient_limits(self) -> list[PatientLimit]:
        """The rope force limit for the runner's force governor, per rope on its own load cell (minus its
        tare)."""
        return [PatientLimit(f"{s}_motor_rate_khz", self.limit_lb, offset=self.offset[s],
                             channels=(f"load_cells.{s}_force_lb",)) for s in SIDES]

    @staticmethod
    def _is_trainer_b(phase: Phase | None) -> bool:
        return phase is not None and phase.role == "B" and phase.guide == "trainer"

    def b_not_ready(self) -> str | None:
        """Why a trainer B cannot start yet (the live gait detector's calibration), or None when it can."""
        return self.gait.not_ready()

    def advance_refusal(self, phase: Phase, next_phase: Phase | None, ctx: RunContext) -> str | None:
        """The runner asks before a person's "next phase": the tare cannot be skipped (the load cells' zero,
        which the force governor's readings are taken from, is measured in it); a trainer B is refused until
        it can start."""
        if phase.kind == "tare":
            return "the tare phase cannot be skipped: the load cells' zero is measured in it (ropes slack)"
        return self.b_not_ready() if self._is_trainer_b(next_phase) else None

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        """A phase before a trainer B is held on until B can start: the gait detector's calibration (bounded
        by ``B_HOLD_MAX_S``, then a fault), then the therapist's profile if one is being learnt (bounded by
        ``PROFILE_WAIT_MAX_S``), then the trainer's plan and force loop design, started here as a design step
        off the loop (``ctx.design``: 9-32 ms of H-infinity loop shaping, 2-8 periods at 250 Hz) that the
        runner holds this phase for (and faults the session if it fails).  Under SimClock it is done at once
        and B starts at this tick."""
        self._collect_learnt(ctx)
        nxt = self.next_phase
        if nxt is None or not self._is_trainer_b(nxt):
            return True
        why = self.b_not_ready()
        if why is not None:
            if self.hold_since is None:
                self.hold_since = ctx.t_s
                ctx.alarm("medium", "phase_held", f"{phase.name} continues: {why}")
            elif ctx.t_s - self.hold_since > B_HOLD_MAX_S:
                ctx.fault(f"{why} ({B_HOLD_MAX_S:.0f} s after {phase.name} was due to end)")
            return False
        if self.hold_since is not None:
            held = ctx.t_s - self.hold_since
            ctx.event("setting", f"{phase.name} held {held:.1f} s for B's calibration", {"held_s": round(held, 3)})
            self.hold_since = None
        if self._learn_job is not None:  # the therapist's profile is still being learnt (RealClock)
            if self._profile_wait_since is None:
                self._profile_wait_since = ctx.t_s
            elif ctx.t_s - self._profile_wait_since > PROFILE_WAIT_MAX_S:
                ctx.fault(f"the therapist's profile not ready {PROFILE_WAIT_MAX_S:.0f} s after {phase.name} "
                          "was due to end")
            return False
        if self._loop_job is None:
            hs = self.gait.heel_strikes(11)
            stride = self.gait.stride_period_s
            # in the session's design process under RealClock: slycot's solvers hold the GIL (design_process)
            self._loop_job = ctx.design("force_loop", plan_trainer, self.p, self.limit_lb, self.control_rate_hz,
                                        dict(self.u_limit), self.learned, self.stored_profile, stride, hs,
                                        needed_by=nxt.name, isolate=True)
        return self._loop_job.done() and self._loop_job.exception() is None

    def _show_blocked(self, ctx: RunContext) -> None:
        """Live field ``advance_blocked``: why the Next-phase button cannot advance now (None: it can)."""
        why = self.advance_refusal(self.phase, self.next_phase, ctx) if self.phase is not None else None
        if why != self.blocked_shown:
            self.blocked_shown = why
            ctx.set_live("advance_blocked", why)

    # -- phases ----------------------------------------------------------------------------------------------
    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self.phase = phase
        self.phase_t0 = ctx.t_s
        i = self.phases.index(phase) if phase in self.phases else -1
        self.next_phase = self.phases[i + 1] if 0 <= i < len(self.phases) - 1 else None
        self.hold_since = None
        self._show_blocked(ctx)
        if phase.role == "A1":
            self.gait.start_walking(ctx.t_s)
        if phase.kind == "rest":
            if ctx.sim is not None and ctx.sim.rest is not None:
                ctx.sim.rest(self.p.rest_s)  # the simulated patient recovers as after the paper's 30 min
            ctx.event("setting", f"rest: patient resting {self.p.rest_s:.0f} s",
                      {"rest_s": self.p.rest_s, "simulated": ctx.sim is not None and ctx.sim.rest is not None})
        elif phase.role == "B" and phase.guide == "therapist":
            therapist = ctx.sim.therapist if ctx.sim is not None else None
            if therapist is not None:
                therapist.engage(ctx.t_s)  # the virtual therapist takes the ropes; a real one does by hand
            ctx.event("setting", "therapist guiding", {"virtual_therapist": therapist is not None})
        elif phase.role == "B":
            self._start_trainer(phase, ctx)

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        if phase.kind == "tare":
            for s in SIDES:
                total, n = self.tare[s]
                self.offset[s] = total / n if n else 0.0
            ctx.event("setting", "load cells tared", {f"{s}_offset_lb": round(self.offset[s], 4) for s in SIDES})
        elif phase.role == "B" and phase.guide == "therapist":
            if ctx.sim is not None and ctx.sim.therapist is not None:
                ctx.sim.therapist.release()
            self._learn_profile(phase, ctx)
        elif phase.role == "B":
            ctx.disengage(ROPES.name)
            self.law = None

    def on_stop(self, ctx: RunContext, state: str) -> None:
        self.law = None  # the runner has set the motors safe
        if ctx.sim is not None and ctx.sim.therapist is not None:
            ctx.sim.therapist.release()

    # -- trainer ---------------------------------------------------------------------------------------------
    def _start_trainer(self, phase: Phase, ctx: RunContext) -> None:
        """Engage the ropes' control law, with the plan designed off the loop as A ended (phase_may_end).  The
        profile and loop it uses are recorded with the event (the results read them from there)."""
        job, self._loop_job = self._loop_job, None
        if job is None or not job.done() or job.exception() is not None:
            ctx.fault("trainer B started without its force loop's design")  # phase_may_end prevents it
            return
        plan = job.result()
        window = (ctx.t_s, ctx.t_s + (phase.duration_s or 0.0))
        self.profiles = references(self.p.profile, plan.profiles, self.limit_lb, self.gait.heel_strikes(1))
        self.law = RopeForceLaw(plan.loops, self.profiles, window, self.p.ramp_s, self.limit_lb, self.force)
        ctx.engage(ROPES.name, self.law)
        used = {s: plan.profiles[s].model_dump() for s in SIDES}
        ctx.event("setting", f"trainer guiding: {self.p.profile} profile from {plan.source}",
                  {"profile": used, "source": plan.source, "mode": self.p.profile,
                   "force_limit_lb": self.limit_lb, "loop": plan.design.to_dict(), "window_s": list(window),
                   "ramp_s": self.p.ramp_s})

    # -- the loop --------------------------------------------------------------------------------------------
    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        """Tare, over-limit check, records and live gait detection; the ropes' commands are the runner's
        (slot ``ropes``: the engaged law in a trainer B, the safe value otherwise)."""
        phase = self.phase
        tare = phase is None or phase.kind == "tare"
        for smp in samples:
            if smp.stream == "load_cells":
                self._on_load_cells(smp, tare, ctx)
            elif smp.stream == "mocap":
                self._on_mocap(smp, ctx)
        return {}

    def _on_load_cells(self, smp: Sample, tare: bool, ctx: RunContext) -> None:
        v = smp.values
        row: dict[str, float] = {}
        over = self.limit_lb + self.p.over_limit_margin_lb
        for s, raw_key, tared_key, _ in _LOAD_KEYS:
            raw = v.get(raw_key, math.nan)
            if math.isnan(raw):
                continue
            if tare:
                self.tare[s][0] += raw
                self.tare[s][1] += 1
                continue
            f = raw - self.offset[s]
            self.force[s] = f
            row[tared_key] = f
            if f > over:
                since = self.over_since[s]
                if since is None:
                    self.over_since[s] = smp.t_s
                elif smp.t_s - since >= 0.25:
                    ctx.fault(f"{s} rope force {f:.1f} lb above the limit {self.limit_lb:.1f} lb "
                              f"+ {self.p.over_limit_margin_lb:.1f} lb for 0.25 s")
            else:
                self.over_since[s] = None
        if tare or not row:
            return
        if self.law is not None:
            for s, _, _, ref_key in _LOAD_KEYS:
                row[ref_key] = self.law.reference(s, smp.t_s)[0]
        else:
            therapist = ctx.sim.therapist if ctx.sim is not None else None
            if therapist is not None and therapist.engaged:
                # what the virtual therapist means to pull (simulator only: a real therapist's is not known)
                row["left_ref_lb"], row["right_ref_lb"] = therapist.pull_lb(smp.t_s)
        ctx.record("force_ref", smp.t_s, row)
        self.forces.add_row(smp.t_s, (row.get("left_force_tared_lb", math.nan),
                                      row.get("right_force_tared_lb", math.nan)))

    def _on_mocap(self, smp: Sample, ctx: RunContext) -> None:
        self.mocap.add(smp.t_s, smp.values)
        gait = self.gait
        if gait.walk_t0 is None:  # not walking yet
            return
        if self.blocked_shown is not None:
            self._show_blocked(ctx)
        phase = self.phase
        events = gait.feed(smp, phase.name if phase else None, ctx)
        if events and self.law is not None and self.p.profile == "phase_locked":
            for kind, side, t in events:
                if kind == "hs":
                    prof = self.profiles.get(OPPOSITE[side])
                    if isinstance(prof, PhaseLockedProfile):
                        prof.heel_strike(t)

    # -- the therapist's profile (off the loop) --------------------------------------------------------------
    def _learn_profile(self, phase: Phase, ctx: RunContext) -> None:
        """Learn the therapist's profile from this B (NDT section III) off the loop; a following trainer B
        waits for it (``phase_may_end``).  The results learn it again from the record."""
        self._learn_job = ctx.design("expert_profile", learn_from_buffers, self.mocap, self.forces,
                                     tuple(self.markers), self.phase_t0, ctx.t_s)
        self._collect_learnt(ctx)

    def _collect_learnt(self, ctx: RunContext) -> None:
        job = self._learn_job
        if job is None or not job.done():
            return
        self._learn_job = None
        try:
            self.learned = job.result()
        except ValueError as exc:
            ctx.alarm("medium", "profile", f"no force profile could be learnt: {exc}")
            return
        ctx.event("setting", "expert force profile learnt from the therapist",
                  {s: self.learned[s].model_dump() for s in SIDES})

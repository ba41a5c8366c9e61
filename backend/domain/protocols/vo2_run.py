"""What both VO2 runs share: the walking loop and the VO2 averaging they hold, the phases rest and passive.

Thesis Fig. 5.3: the plant is the subject following a reference work rate by biofeedback (the inner loop,
``work_rate_walk.WalkingLoop``, which the work-rate tests hold too) and their oxygen uptake responding to the work
done, measured breath by breath and averaged over 20 s periods (``vo2_loop.Vo2Averaging``).  :class:`Vo2RunBase`
wires those two objects to the runner's hooks; the identification and control runs add their target (a PRBS, or the
RST controller's output through its runner-owned slot) with four small methods.  It derives from ``ProtocolRun``
only: the work-rate tests' run is not a base class of the VO2 runs any more (issue 12).

The 20 s VO2 averaging is a runner-owned estimator slot (``vo2_loop.vo2_estimator_slot``: it goes on while the
session is paused), the heart-rate and VO2 ceilings runner-owned suspenders (``vo2_suspenders.py``): the runner
pauses the session (the station safe: the orthosis stops) and resumes it by itself once the heart rate, or the VO2
average, is back at or below its resume level.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from backend.domain.devices.base import Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import Phase, ProtocolRun, RunContext
from backend.domain.protocols.vo2_loop import Vo2Averaging, vo2_estimator_slot, vo2_record_specs
from backend.domain.protocols.vo2_params import BREATH_STREAM, Vo2Params
from backend.domain.protocols.vo2_suspenders import hr_suspender, vo2_suspender
from backend.domain.protocols.work_rate_feedback import (
    check_work_rate_station,
    sample_rate_hz,
    work_rate_record_spec,
)
from backend.domain.protocols.util import rounded
from backend.domain.protocols.work_rate_walk import WalkingLoop
from backend.domain.runner.components import Components, ControllerSlot, Suspender


def vo2_phases(p: Vo2Params) -> list[Phase]:
    return [
        Phase("rest", "Rest: stand in the Lokomat (baseline VO2)", p.rest_s, "phase", kind="rest"),
        Phase("passive", "Passive walking (calibration)", p.passive_s, "phase", kind="passive",
              role="calibration", guide="none"),
    ]


def check_vo2_station(station: StationInfo) -> None:
    check_work_rate_station(station)
    if BREATH_STREAM not in {s.name for s in station.streams}:
        raise ValueError(f"station {station.name} has no {BREATH_STREAM!r} stream (gas analyser)")


class Vo2RunBase(ProtocolRun):
    """See the module docstring.  ``target_phases``: where the run sets the target; ``after_passive``: the phase
    that needs the passive calibration."""

    def __init__(self, params: Vo2Params, info: StationInfo, patient: Mapping[str, Any], max_work_rate_w: float,
                 *, target_phases: tuple[str, ...], after_passive: str) -> None:
        self.params = params
        self.info = info
        self.control_rate_hz = params.control_rate_hz
        self.max_work_rate_w = max_work_rate_w
        self.target_phases = target_phases
        self.walk = WalkingLoop(params, info, after_passive)
        self.vo2 = Vo2Averaging(params, patient)
        self.phase: Phase | None = None
        self.phase_index = -1
        #: True when a controller slot writes the target (the run then writes the other display actuators)
        self.controlled = bool(self.controllers())

    # -- what the runner owns and records ------------------------------------------------------------------
    def derived_streams(self) -> Sequence[StreamSpec]:
        """The estimates, the 20 s windows and the simulator's truth per window (declared on every station: the
        runner asks before the run sees ``ctx.sim``; rows only on a simulated one)."""
        return (work_rate_record_spec(sample_rate_hz(self.info)), *vo2_record_specs(self.vo2.T))

    def controllers(self) -> tuple[ControllerSlot, ...]:
        return ()

    def components(self) -> Components:
        """The RST slot (control), the 20 s VO2 averaging, the heart-rate and (with a VO2 peak) VO2 ceilings."""
        suspenders: list[Suspender] = [hr_suspender(self.params)]
        ceiling, resume = self.vo2.vo2_ceiling_ml_min, self.vo2.vo2_resume_ml_min
        if ceiling is not None and resume is not None:
            suspenders.append(vo2_suspender(self.params, ceiling, resume))
        return Components(controllers=self.controllers(), estimators=(vo2_estimator_slot(self.vo2.estimator),),
                          suspenders=tuple(suspenders))

    # -- hooks of the two runs ------------------------------------------------------------------------------
    def target_phase_started(self, phase: Phase, ctx: RunContext) -> None: ...

    def update_target(self, t_s: float) -> None: ...

    def on_window(self, row: dict[str, Any], ctx: RunContext) -> None: ...

    def live_extra(self) -> dict[str, Any]:
        return {}

    # -- the runner's hooks ---------------------------------------------------------------------------------
    def on_start(self, ctx: RunContext) -> None:
        p = self.params
        if self.vo2.vo2_ceiling_ml_min is None:
            ctx.event("warning", "no VO2 peak on the patient record: the VO2 ceiling of the suspender is off (the "
                      "heart-rate ceiling stays on)", {"hr_ceiling_bpm": p.hr_ceiling_bpm})
        ctx.event("setting", "suspender armed", {
            "hr_ceiling_bpm": p.hr_ceiling_bpm, "hr_ceiling_hold_s": p.hr_ceiling_hold_s,
            "hr_resume_bpm": p.hr_resume_level_bpm, "hr_resume_after_s": p.hr_resume_after_s,
            "hr_auto_resume": p.hr_auto_resume, "vo2_ceiling_ml_min": rounded(self.vo2.vo2_ceiling_ml_min, 1),
            "vo2_resume_ml_min": rounded(self.vo2.vo2_resume_ml_min, 1), "vo2_resume_after_s": p.vo2_resume_after_s,
            "vo2_auto_resume": p.vo2_auto_resume})
        self.walk.start(ctx)
        self._publish(ctx)

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self.phase = phase
        self.phase_index += 1
        self.walk.phase_started(phase.kind, ctx)
        if phase.name in self.target_phases:
            self.target_phase_started(phase, ctx)
        self._publish(ctx)

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        return self.walk.phase_may_end(phase.kind, ctx)

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        self.walk.phase_ended(phase.kind, ctx)

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        phase = self.phase
        if phase is None:
            return self.walk.commands(with_target=not self.controlled)
        in_target = phase.name in self.target_phases
        if in_target:
            self.update_target(t_s)
        new = self.walk.update(samples, ctx)
        if new:
            if in_target:
                self.vo2.add_estimates(new, self.walk.truth_w)
            self._publish(ctx)
        for row in self.vo2.windows():
            row["phase"] = phase.name
            self.on_window(row, ctx)
            self.vo2.record(row, self.phase_index, ctx)
        self.vo2.publish(ctx, self.walk.target_w, self.walk.feedback.displayed_w, self.live_extra())
        return self.walk.commands(with_target=not self.controlled)

    def _publish(self, ctx: RunContext) -> None:
        self.walk.publish(ctx, max(10.0, 0.65 * self.max_work_rate_w), self.max_work_rate_w)

"""The run shared by the Lokomat work-rate protocols: rest -> passive (calibration) -> active phase(s) -> passive.

The inner loop (calibration, the estimator of thesis eqs. 4.9-4.41, the display, and what it records for
``compute(record)``) is the :class:`~backend.domain.protocols.work_rate_walk.WalkingLoop` the run holds, the
same one the VO2 runs hold; it records the ``sim_truth_work_rate`` stream here (on a simulated station only).
The estimator stays in the run rather than in a runner ``EstimatorSlot``: it emits one estimate per orthosis
sample at the sample's own time (a slot gives one output per tick at the tick's time), it starts only once the
passive model of this session is fitted, and the target it is recorded with is the run's.

Subclasses (``ExerciseTestRun``, ``MaxEffortRun``) say what the target is (``update_target``, ``phase_started``:
they set ``self.walk.target_w``, ``visible``, ``message``) and what to do with each estimate live
(``on_estimate``: the IET's end rule, the display's scale); the results are their definitions'
``compute(record)``, never the run's memory.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from backend.domain.devices.base import Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import Phase, ProtocolRun, RunContext
from backend.domain.protocols.work_rate_calibration import CALIBRATION_DESIGN
from backend.domain.protocols.work_rate_feedback import (
    FeedbackSample,
    PassiveCollector,
    WorkRateFeedback,
    display_commands,
    sample_rate_hz,
    sim_truth_record_spec,
    work_rate_record_spec,
)
from backend.domain.protocols.work_rate_params import WorkRateParams
from backend.domain.protocols.work_rate_walk import CALIBRATION_EVENT, WalkingLoop

__all__ = ["CALIBRATION_DESIGN", "CALIBRATION_EVENT", "WorkRateRun", "phase_kind"]


def phase_kind(phase: Phase) -> str:
    """What the run does in a phase, from its planned ``kind`` and ``role``: ``rest``; ``passive`` (the primary
    passive phase: it calibrates), ``final`` (the secondary one), ``recovery`` (after a bout); ``active`` (follow
    the target), ``bout`` (a maximal effort)."""
    if phase.kind == "passive":
        return {"secondary": "final", "recovery": "recovery"}.get(phase.role or "", "passive")
    if phase.kind == "active":
        return "bout" if phase.role == "bout" else "active"
    return phase.kind


class WorkRateRun(ProtocolRun):
    """Shared machinery of the work-rate protocols (see the module docstring)."""

    protocol_id = "work_rate"
    #: the phase that needs the passive model (the phase after the calibration): the runner holds the
    #: calibration phase until the fit is done, and faults the session when it fails or takes too long
    calibration_needed_by: str = "active"

    def __init__(
        self,
        params: WorkRateParams,
        info: StationInfo,
        patient: Mapping[str, Any],
        max_work_rate_w: float | None,
        max_source: str,
    ) -> None:
        self.params = params
        self.info = info
        self.patient = dict(patient)
        self.control_rate_hz = params.control_rate_hz
        self.max_work_rate_w = max_work_rate_w
        self.max_source = max_source
        self.walk = WalkingLoop(params, info, self.calibration_needed_by, record_truth=True)
        self.rate_hz = sample_rate_hz(info)
        self.phase: Phase | None = None
        self.phase_t0 = 0.0
        #: the target the patient display shows when it is not the run's (None: the run's)
        self.view_target: float | None = None

    @property
    def feedback(self) -> WorkRateFeedback:
        return self.walk.feedback

    @property
    def collector(self) -> PassiveCollector:
        return self.walk.collector

    # ---------------------------------------------------------------------------------------- setup
    def derived_streams(self) -> Sequence[StreamSpec]:
        """The estimates, and the simulator-truth stream (declared always: the runner asks before the run
        knows its station; rows are recorded only on a simulated station)."""
        return (work_rate_record_spec(self.rate_hz), sim_truth_record_spec(self.rate_hz))

    def on_start(self, ctx: RunContext) -> None:
        self.walk.start(ctx)
        self._publish(ctx)

    def scale_max_w(self) -> float:
        return max(10.0, 1.2 * (self.max_work_rate_w or 40.0))

    def phase_kind(self, phase: Phase) -> str:
        return phase_kind(phase)

    # ---------------------------------------------------------------------------------------- phases
    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self.phase = phase
        self.phase_t0 = ctx.t_s
        self.walk.phase_started(self.phase_kind(phase), ctx)
        self.phase_started(phase, ctx)
        self._publish(ctx)

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        """The primary passive phase ends once its passive model is fitted (``WalkingLoop.phase_may_end``)."""
        return self.walk.phase_may_end(self.phase_kind(phase), ctx)

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        kind = self.phase_kind(phase)
        self.walk.phase_ended(kind, ctx)
        if kind == "passive" and self.walk.feedback.calibration is None and not self.walk.feedback.direct:
            return  # the calibration failed: the session is faulted
        self.phase_ended(phase, ctx)

    # hooks for subclasses
    def has_target(self, kind: str) -> bool:
        """Phases in which ``update_target`` sets the target (the others walk passively or rest)."""
        return kind in ("active", "bout")

    def phase_started(self, phase: Phase, ctx: RunContext) -> None: ...

    def phase_ended(self, phase: Phase, ctx: RunContext) -> None: ...

    def update_target(self, t_s: float, elapsed_s: float, ctx: RunContext) -> None:
        """Set ``walk.target_w``, ``walk.visible`` and ``walk.message`` for the current active phase."""

    def on_estimate(self, fs: FeedbackSample, elapsed_s: float, ctx: RunContext) -> None: ...

    # ---------------------------------------------------------------------------------------- loop
    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        phase = self.phase
        if phase is None:
            return display_commands(0.0, 0.0, None, False)
        elapsed = t_s - self.phase_t0
        if self.has_target(self.phase_kind(phase)):
            self.update_target(t_s, elapsed, ctx)
        if self.walk.update(samples, ctx, lambda fs: self.on_estimate(fs, elapsed, ctx)):
            self._publish(ctx)
        return self.walk.commands()

    def _publish(self, ctx: RunContext) -> None:
        self.walk.publish(ctx, self.scale_max_w(), self.max_work_rate_w, self.view_target)

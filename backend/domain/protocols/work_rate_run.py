"""The run shared by the Lokomat work-rate protocols: rest -> passive (calibration) -> active phase(s) -> passive.

The estimator (thesis eqs. 4.9-4.41, :class:`~backend.domain.protocols.work_rate_feedback.WorkRateFeedback`)
stays in the run rather than in a runner ``EstimatorSlot``: it emits one estimate per orthosis sample at the
sample's own time (a slot gives one output per tick at the tick's time), it starts only once the passive model
of this session is fitted, and the target it is recorded with is the run's.  What ``compute(record)`` needs is
recorded as it happens:

* the ``work_rate_estimate`` stream: every estimate with the target and the tick that computed it;
* the ``sim_truth_work_rate`` stream (only on a simulated station, ``ctx.sim``): the simulated subject's true
  active work rate at each estimate row, never a measurement; on a real station it stays empty;
* a ``setting`` event when the passive model is fitted, carrying the whole calibration
  (``PassiveCalibration.to_dict``) and the span of orthosis samples it was fitted on (for Table 4.2's
  cross-validation on the validation half); a ``calibration`` event when it failed.

Subclasses (``ExerciseTestRun``, ``MaxEffortRun``) say what the target is (``update_target``, ``phase_started``)
and what to do with each estimate live (``on_estimate``: the IET's end rule, the display's scale); the results are
their definitions' ``compute(record)``, never the run's memory.
"""

from __future__ import annotations

import math
from concurrent.futures import Future
from typing import Any, Callable, Mapping, Sequence

from backend.domain.analysis.passive_force_model import PassiveCalibration
from backend.domain.devices.base import Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import Phase, ProtocolRun, RunContext
from backend.domain.protocols.work_rate_calibration import CALIBRATION_DESIGN
from backend.domain.protocols.work_rate_feedback import (
    SIM_TRUTH_CHANNEL,
    SIM_TRUTH_STREAM,
    WORK_RATE_RECORD,
    FeedbackSample,
    PassiveCollector,
    WorkRateFeedback,
    display_commands,
    display_frame,
    sample_rate_hz,
    sim_truth_record_spec,
    true_active_work_rate_w,
    work_rate_record_spec,
)
from backend.domain.protocols.work_rate_params import WorkRateParams
from backend.domain.protocols.util import rounded

#: message of the event that carries the calibration (``compute`` finds it by its data key ``calibration``)
CALIBRATION_EVENT = "setting"

REST_MESSAGE = "Stand still and relax."
PASSIVE_MESSAGE = "Let the machine walk you. Keep a good upright posture, do not push."
RELAX_MESSAGE = "Relax. Let the machine walk you."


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
        self.feedback = WorkRateFeedback(info, params.feedback_estimate)
        self.collector = PassiveCollector(params.settle_s)
        self.rate_hz = sample_rate_hz(info)
        self.phase: Phase | None = None
        self.phase_t0 = 0.0
        self.target_w = 0.0
        self.visible = False
        self.walking = False
        self.message = REST_MESSAGE
        self.view_target: float | None = None
        self.calibration_error: str | None = None
        self._calibration: Future[PassiveCalibration] | None = None
        self._calibration_asked_t_s = 0.0
        #: the simulated subject's truth now (``ctx.sim.truth_now``); None on a real station
        self._truth_now: Callable[[], Mapping[str, Any]] | None = None
        self._truth_w: float | None = None

    # ---------------------------------------------------------------------------------------- setup
    def derived_streams(self) -> Sequence[StreamSpec]:
        """The estimates, and the simulator-truth stream (declared always: the runner asks before the run
        knows its station; rows are recorded only on a simulated station)."""
        return (work_rate_record_spec(self.rate_hz), sim_truth_record_spec(self.rate_hz))

    def on_start(self, ctx: RunContext) -> None:
        sim = ctx.sim
        # a real station (sim None), or a simulated one without the subject's instantaneous truth: no truth
        self._truth_now = sim.truth_now if sim is not None else None
        self._publish(ctx)

    def scale_max_w(self) -> float:
        return max(10.0, 1.2 * (self.max_work_rate_w or 40.0))

    def phase_kind(self, phase: Phase) -> str:
        return phase_kind(phase)

    # ---------------------------------------------------------------------------------------- phases
    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self.phase = phase
        self.phase_t0 = ctx.t_s
        kind = self.phase_kind(phase)
        self.walking = kind != "rest"
        self.target_w = 0.0
        self.visible = False
        if kind == "rest":
            self.message = REST_MESSAGE
        elif kind == "passive":
            self.message = PASSIVE_MESSAGE
            if not self.feedback.direct:
                self.collector.start(ctx.t_s)
        elif kind in ("final", "recovery"):
            self.message = RELAX_MESSAGE
        self.phase_started(phase, ctx)
        self._publish(ctx)

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        """The primary passive phase ends once its passive model is fitted.  The fit (0.7-2.6 s of computation
        at 100 Hz) starts when the phase is due to end, off the loop (``ctx.design``): the runner holds the phase
        until it is done and faults the session when it fails (its ``design`` event carries the error) or takes
        longer than ``runner.DESIGN_TIMEOUT_S``.  The subject walks on passively meanwhile; the samples of that
        extra time are not part of the fit."""
        if self.phase_kind(phase) != "passive" or self.feedback.direct:
            return True
        if self._calibration is None:
            self.collector.stop()
            self._calibration = ctx.design(
                CALIBRATION_DESIGN, self.collector.calibrate, needed_by=self.calibration_needed_by
            )
            self._calibration_asked_t_s = ctx.t_s
        return self._calibration.done()

    def _calibration_failed(self, ctx: RunContext, why: str) -> None:
        self.calibration_error = why
        ctx.event("calibration", f"passive calibration failed: {why}", {"error": why})
        ctx.alarm("high", "calibration", f"passive calibration failed: {why}")
        ctx.fault(f"passive calibration failed: {why}")

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        if self.phase_kind(phase) == "passive" and not self.feedback.direct:
            fut = self._calibration
            if fut is None or not fut.done() or fut.cancelled():
                if self.calibration_error is None:
                    self._calibration_failed(ctx, "the passive phase ended before its model was fitted")
                return
            try:
                cal = fut.result()
            except ValueError as exc:
                self._calibration_failed(ctx, str(exc))
                return
            self.feedback.set_calibration(cal, self.collector.samples[-3:])
            s = cal.summary()
            samples = self.collector.samples
            ctx.event(
                CALIBRATION_EVENT,
                f"passive model: {s['type']} order {s['order']}, fit {s['fit_pct']:.1f} %, "
                f"offset {cal.offset_w:.2f} W",
                {
                    "passive_model": s,
                    "offset_w": round(cal.offset_w, 3),
                    "n_train": cal.n_train,
                    "n_valid": cal.n_valid,
                    "fit_wait_s": round(ctx.t_s - self._calibration_asked_t_s, 3),
                    # what compute(record) reads: the model the estimator uses and the samples it was fitted on
                    "calibration": cal.to_dict(),
                    "samples": {"t_first_s": samples[0].t_s, "t_last_s": samples[-1].t_s, "n": len(samples)},
                },
            )
        self.phase_ended(phase, ctx)

    # hooks for subclasses
    def has_target(self, kind: str) -> bool:
        """Phases in which ``update_target`` sets the target (the others walk passively or rest)."""
        return kind in ("active", "bout")

    def phase_started(self, phase: Phase, ctx: RunContext) -> None: ...

    def phase_ended(self, phase: Phase, ctx: RunContext) -> None: ...

    def update_target(self, t_s: float, elapsed_s: float, ctx: RunContext) -> None:
        """Set ``target_w``, ``visible`` and ``message`` for the current active phase."""

    def on_estimate(self, fs: FeedbackSample, elapsed_s: float, ctx: RunContext) -> None: ...

    # ---------------------------------------------------------------------------------------- loop
    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        phase = self.phase
        if phase is None:
            return display_commands(0.0, 0.0, None, False)
        kind = self.phase_kind(phase)
        elapsed = t_s - self.phase_t0
        if kind == "passive":
            self.collector.add(samples)
        if self.has_target(kind):
            self.update_target(t_s, elapsed, ctx)
        new = self.feedback.update(samples)
        if new:
            probe = self._truth_now
            if probe is not None:
                self._truth_w = true_active_work_rate_w(probe())
            for fs in new:
                ctx.record(
                    WORK_RATE_RECORD,
                    fs.t_s,
                    {
                        "target_w": self.target_w,
                        "estimate_w": fs.estimate_w,
                        "corrected_w": fs.corrected_w,
                        "displayed_w": fs.displayed_w,
                        "raw_w": fs.raw_w,
                        "tick_t_s": t_s,
                    },
                )
                if probe is not None:
                    truth = self._truth_w if self._truth_w is not None else math.nan
                    ctx.record(SIM_TRUTH_STREAM, fs.t_s, {SIM_TRUTH_CHANNEL: truth})
                self.on_estimate(fs, elapsed, ctx)
            self._publish(ctx)
        est = self.feedback.displayed_w
        speed = self.params.gait_speed_m_s if self.walking else 0.0
        return display_commands(speed, self.target_w, est, self.visible)

    def _publish(self, ctx: RunContext) -> None:
        fb = self.feedback
        last = fb.last
        shown = last.displayed_w if (last is not None and self.visible) else None
        view_target = self.view_target if self.view_target is not None else (self.target_w or None)
        ctx.set_live("display", display_frame(view_target, shown, self.scale_max_w(), self.message))
        cal = fb.calibration
        bias = fb.bias_range_w(self.target_w) if self.target_w > 0 else None
        ctx.set_live(
            "work_rate",
            {
                "target_w": rounded(self.target_w, 2),
                "estimate_w": rounded(last.estimate_w if last else None, 2),
                "corrected_w": rounded(last.corrected_w if last else None, 2),
                "displayed_w": rounded(last.displayed_w if last else None, 2),
                "feedback_estimate": self.params.feedback_estimate,
                "estimate_visible_to_patient": bool(self.visible and last is not None),
                "max_work_rate_w": self.max_work_rate_w,
                "passive_model": cal.summary() if cal else None,
                "offset_w": rounded(cal.offset_w, 3) if cal else None,
                "thesis_estimate_bias_range_w": [round(b, 2) for b in bias] if bias else None,
            },
        )

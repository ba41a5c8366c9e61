"""The walking loop every Lokomat protocol holds: calibration, estimate, display (thesis Fig. 4.11, Fig. 5.3).

Chapter 4's inner loop (section 4.3.10): the subject sees a target work rate and the estimate of their own active
work rate and adjusts their effort.  The work-rate tests (``work_rate_run.WorkRateRun``) and the VO2 runs
(``vo2_run.Vo2RunBase``, whose plant contains this loop, Fig. 5.3) each hold one :class:`WalkingLoop`
(composition: neither run derives from the other).  It owns

* the passive calibration of the primary passive phase (thesis 4.3.5-4.3.8): the orthosis samples from
  ``settle_s`` after its start (``PassiveCollector``), fitted through ``ctx.design`` off the loop when the phase
  is due to end; the runner holds the phase until the fit is done;
* the work-rate estimator and which estimate the display shows (``WorkRateFeedback``, eqs. 4.9-4.41);
* what ``compute(record)`` reads back, recorded as it happens (one layout for every protocol):

  - the ``work_rate_estimate`` stream: every estimate with the target and the tick that computed it;
  - with ``record_truth`` and only on a simulated station (``ctx.sim``), the ``sim_truth_work_rate`` stream:
    the simulated subject's true active work rate at each estimate row, never a measurement;
  - a ``setting`` event when the passive model is fitted (:data:`CALIBRATION_EVENT`), carrying the whole
    calibration (``PassiveCalibration.to_dict``, key ``calibration``) and the span of orthosis samples it was
    fitted on (``samples``: first and last time, number; Table 4.2's cross-validation on the validation half),
    read back by ``work_rate_calibration.recorded_calibration``; a ``calibration`` event with ``error`` when it
    failed (the session is faulted);
* the display actuators' commands and the live frames ``display`` and ``work_rate``.

The run says what the target is (``target_w``, ``visible``, ``message``: plain attributes it sets).
"""

from __future__ import annotations

import math
from concurrent.futures import Future
from typing import Any, Callable, Mapping, Sequence

from backend.domain.analysis.passive_force_model import PassiveCalibration
from backend.domain.devices.base import Sample, StationInfo
from backend.domain.protocols.base import RunContext
from backend.domain.protocols.util import rounded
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
    true_active_work_rate_w,
)
from backend.domain.protocols.work_rate_params import LokomatWalkParams

#: kind of the event that carries the fitted calibration (``compute`` finds it by its data key ``calibration``)
CALIBRATION_EVENT = "setting"
#: kind of the event that says why the calibration failed (data key ``error``)
CALIBRATION_ERROR_EVENT = "calibration"

REST_MESSAGE = "Stand still and relax."
PASSIVE_MESSAGE = "Let the machine walk you. Keep a good upright posture, do not push."
RELAX_MESSAGE = "Relax. Let the machine walk you."

#: called for each new estimate, after its row is recorded (the run's end rules, the display's scale)
OnEstimate = Callable[[FeedbackSample], None]


class WalkingLoop:
    """See the module docstring.  ``needed_by``: the phase after the calibration (the runner holds the passive
    phase until the fit is done); ``record_truth``: record the ``sim_truth_work_rate`` stream on a simulator.

    Phase kinds it knows: ``rest`` (standing), ``passive`` (the primary passive phase: it calibrates),
    ``final``/``recovery`` (passive walking, relaxed); any other kind walks with the run's target."""

    def __init__(
        self, params: LokomatWalkParams, info: StationInfo, needed_by: str, record_truth: bool = False
    ) -> None:
        self.params = params
        self.feedback = WorkRateFeedback(info, params.feedback_estimate)
        self.collector = PassiveCollector(params.settle_s)
        self.needed_by = needed_by
        self.record_truth = record_truth
        self.kind = "rest"
        self.target_w = 0.0
        self.visible = False
        self.walking = False
        self.message = REST_MESSAGE
        #: the simulated subject's true active work rate at the newest estimate (NaN: the simulator lacks it;
        #: None: a real station, or before the first estimate)
        self.truth_w: float | None = None
        self.calibration_error: str | None = None
        self._truth_now: Callable[[], Mapping[str, Any]] | None = None
        self._fit: Future[PassiveCalibration] | None = None
        self._fit_asked_t_s = 0.0

    def start(self, ctx: RunContext) -> None:
        """A real station (``ctx.sim`` None), or a simulator without the subject's instantaneous truth: no truth."""
        sim = ctx.sim
        self._truth_now = sim.truth_now if sim is not None else None

    # -- phases ------------------------------------------------------------------------------------------
    def phase_started(self, kind: str, ctx: RunContext) -> None:
        self.kind = kind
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

    def phase_may_end(self, kind: str, ctx: RunContext) -> bool:
        """The primary passive phase ends once its passive model is fitted.  The fit (0.7-2.6 s of computation
        at 100 Hz) starts when the phase is due to end, off the loop (``ctx.design``): the runner holds the phase
        until it is done and faults the session when it fails (its ``design`` event carries the error) or takes
        longer than ``runner.DESIGN_TIMEOUT_S``.  The subject walks on passively meanwhile; the samples of that
        extra time are not part of the fit."""
        if kind != "passive" or self.feedback.direct:
            return True
        if self._fit is None:
            self.collector.stop()
            self._fit = ctx.design(CALIBRATION_DESIGN, self.collector.calibrate, needed_by=self.needed_by)
            self._fit_asked_t_s = ctx.t_s
        return self._fit.done()

    def phase_ended(self, kind: str, ctx: RunContext) -> None:
        """At the end of the primary passive phase: use the fitted model and record it (or fault)."""
        if kind != "passive" or self.feedback.direct:
            return
        fut = self._fit
        if fut is None or not fut.done() or fut.cancelled():
            if self.calibration_error is None:
                self._failed(ctx, "the passive phase ended before its model was fitted")
            return
        try:
            cal = fut.result()
        except ValueError as exc:
            self._failed(ctx, str(exc))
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
                "fit_wait_s": round(ctx.t_s - self._fit_asked_t_s, 3),
                # what compute(record) reads: the model the estimator uses and the samples it was fitted on
                "calibration": cal.to_dict(),
                "samples": {"t_first_s": samples[0].t_s, "t_last_s": samples[-1].t_s, "n": len(samples)},
            },
        )

    def _failed(self, ctx: RunContext, why: str) -> None:
        self.calibration_error = why
        ctx.event(CALIBRATION_ERROR_EVENT, f"passive calibration failed: {why}", {"error": why})
        ctx.alarm("high", "calibration", f"passive calibration failed: {why}")
        ctx.fault(f"passive calibration failed: {why}")

    # -- loop ----------------------------------------------------------------------------------------------
    def update(
        self, samples: Sequence[Sample], ctx: RunContext, on_estimate: OnEstimate | None = None
    ) -> list[FeedbackSample]:
        """Collect passive samples, run the estimator, record each estimate (and the simulator's truth) and
        hand it to ``on_estimate``; the new estimates."""
        if self.kind == "passive":
            self.collector.add(samples)
        new = self.feedback.update(samples)
        if not new:
            return new
        probe = self._truth_now
        if probe is not None:
            self.truth_w = true_active_work_rate_w(probe())
        tick = ctx.t_s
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
                    "active_w": fs.active_w,
                    "active_sd_w": fs.active_sd_w,
                    "tick_t_s": tick,
                },
            )
            if probe is not None and self.record_truth:
                truth = self.truth_w if self.truth_w is not None else math.nan
                ctx.record(SIM_TRUTH_STREAM, fs.t_s, {SIM_TRUTH_CHANNEL: truth})
            if on_estimate is not None:
                on_estimate(fs)
        return new

    def commands(self, with_target: bool = True) -> dict[str, float]:
        """The display actuators (written every control period); without ``target_work_rate_w`` when a
        controller slot owns it."""
        speed = self.params.gait_speed_m_s if self.walking else 0.0
        cmds = display_commands(speed, self.target_w, self.feedback.displayed_w, self.visible)
        if not with_target:
            del cmds["target_work_rate_w"]
        return cmds

    def publish(
        self,
        ctx: RunContext,
        scale_max_w: float,
        max_work_rate_w: float | None,
        view_target: float | None = None,
    ) -> None:
        """The live frames: the patient display (``view_target``: the target it shows, default the run's) and
        the clinician's ``work_rate``."""
        fb = self.feedback
        last = fb.last
        shown = last.displayed_w if (last is not None and self.visible) else None
        target = view_target if view_target is not None else (self.target_w or None)
        ctx.set_live("display", display_frame(target, shown, scale_max_w, self.message,
                                              estimate_sd_w=fb.displayed_sd_w if shown is not None else None))
        cal = fb.calibration
        bias = fb.bias_range_w(self.target_w) if self.target_w > 0 else None
        ctx.set_live(
            "work_rate",
            {
                "target_w": rounded(self.target_w, 2),
                "estimate_w": rounded(last.estimate_w if last else None, 2),
                "corrected_w": rounded(last.corrected_w if last else None, 2),
                "displayed_w": rounded(last.displayed_w if last else None, 2),
                "active_w": rounded(last.active_w if last else None, 2),
                "active_sd_w": rounded(last.active_sd_w if last else None, 2),
                "feedback_estimate": self.params.feedback_estimate,
                "estimate_visible_to_patient": bool(self.visible and last is not None),
                "max_work_rate_w": max_work_rate_w,
                "passive_model": cal.summary() if cal else None,
                "offset_w": rounded(cal.offset_w, 3) if cal else None,
                "thesis_estimate_bias_range_w": [round(b, 2) for b in bias] if bias else None,
            },
        )

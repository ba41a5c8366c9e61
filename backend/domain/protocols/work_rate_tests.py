"""Lokomat work-rate protocols of thesis chapter 4: ``max_effort``, ``set`` (step exercise test), ``iet``
(incremental exercise test).

Thesis 4.3.11: "the experimental sessions consisted of 4 distinct phases ... a rest phase where the subject
simply
stood in the Lokomat, a primary passive walking phase, an active walking phase, and a secondary passive
walking
phase".  The primary passive phase calibrates the passive force model (4.3.5-4.3.8; first half fits, second
validates, model type and order chosen by validation fit as 4.5 recommends); in the active phase the subject
follows a target by biofeedback (Fig. 4.11) -- a step from 0 to 40 % of the maximal work rate (SET), or a ramp
that reaches the maximum in about 10 minutes (IET).  "The characteristics of the SETs and IETs were determined
using data from maximal effort tests conducted during initial familiarisation sessions where the subjects
performed brief periods of maximal volitional force production": ``max_effort``.  The estimate is shown in the
active phase only: 4.5 recommends hiding it in the final passive phase, where subjects seeing an elevated
reading
pushed against the motion (the patient display shows "relax"; ``show_estimate_in_final_passive`` reproduces
the
thesis's original set-up).

Choices the thesis leaves open (stated, all parameters):

* durations: rest 2 min, passive 4 min, active 10 min (SET), final passive 4 min; the thesis gives none;
* ``settle_s`` (15 s) at the start of the primary passive phase is not used for calibration (the treadmill
  accelerates, 0.1 m/s^2);
* which estimate the display shows: ``feedback_estimate`` (see :mod:`.work_rate_feedback`; default the
  rectification-corrected one, the thesis's one on request; both always reported);
* tracking statistics (results ``tracking``: RMSE, fraction within +-10 % of the target) over the active phase
  after ``tracking_settle_s`` (30 s: the subject's step response), on the *displayed* estimate, the quantity
  the
  subject controls; the same for the other estimate and, on a simulator, for the true active work rate;
* IET end: the clinician advances the phase, or the subject "can no longer follow": the displayed estimate
  stays
  below ``(1 - end_shortfall_fraction)`` of the target for ``end_after_s`` once the target is above
  ``end_min_target_fraction`` of the maximum; ``max_active_s`` bounds the phase;
* maximal effort: each bout's work rate is the mean displayed estimate over the bout after ``bout_settle_s``
  (the 1.8 s rise of the 1.2 rad/s filter plus the subject's reaction), the maximum is the best bout.

Results per API_CONTRACT.md (``max_work_rate_w``, ``passive_model {type, order, fit_pct}``, ``tracking
{rmse_w,
within_10pct_fraction}``) plus the offset in the secondary passive phase, the Table 4.2 cross-validation
against
the passive models of earlier sessions stored on the patient (:mod:`.passive_model_history`), a recalibration
recommendation, the expected bias of the thesis's estimate (eqs. 4.33-4.41) and, for a simulated station, the
estimates against the simulator's ground truth (``simulator_truth``, never a measurement).
``patient_updates``
stores this session's passive model (and, for ``max_effort``, the maximal work rate).
"""

from __future__ import annotations

import math
from collections import deque
from concurrent.futures import Future
from typing import Any, Callable, Literal, Mapping, Sequence

from pydantic import Field, model_validator

from backend.domain.devices.base import Sample, StationInfo, StreamSpec
from backend.domain.analysis.passive_force_model import PassiveCalibration
from backend.domain.protocols.base import (
    SAFETY,
    Phase,
    ProtocolDefinition,
    ProtocolParams,
    ProtocolRun,
    RunContext,
)
from backend.domain.protocols.passive_model_history import (
    PATIENT_MODEL_KEY,
    cross_validation,
    entry_label,
    patient_record_update,
    stored_entries,
)
from backend.domain.protocols.refusal import refuse
from backend.domain.protocols.work_rate_feedback import (
    MAXIMAL_EFFORT_TARGET_W,
    WORK_RATE_RECORD,
    FeedbackSample,
    PassiveCollector,
    RunningMean,
    TrackingStats,
    WorkRateFeedback,
    check_work_rate_station,
    display_commands,
    display_frame,
    json_safe,
    rounded,
    sample_rate_hz,
    truth_probe,
    work_rate_record_spec,
)

LOKOMAT_STATIONS = ("lokomat", "lokomat_vo2")
#: the passive phase is held on at most this long for its model fit (measured 0.7-2.6 s) before the session faults
CALIBRATION_TIMEOUT_S = 60.0
#: patient["models"] key of the maximal-effort test's details
MAX_EFFORT_MODEL_KEY = "work_rate_max"

REST_MESSAGE = "Stand still and relax."
PASSIVE_MESSAGE = "Let the machine walk you. Keep a good upright posture, do not push."
RELAX_MESSAGE = "Relax. Let the machine walk you."


class WorkRateParams(ProtocolParams):
    rest_s: float = Field(120.0, ge=5.0, le=1800.0, description="rest phase, standing in the Lokomat (s)")
    passive_s: float = Field(
        240.0, ge=30.0, le=1800.0, description="primary passive walking phase: passive model calibration (s)"
    )
    settle_s: float = Field(
        15.0, ge=0.0, le=120.0, description="start of the passive phase left out of the calibration (s)"
    )
    gait_speed_m_s: float = Field(0.5, ge=0.1, le=0.9, description="treadmill and reference-gait speed (m/s)")
    feedback_estimate: Literal["corrected", "thesis"] = Field(
        "corrected",
        description="estimate shown to the subject: 'corrected' (rectification-corrected, default) or "
        "'thesis' (eq. 4.41 exactly)",
    )
    max_work_rate_w: float | None = Field(
        None, json_schema_extra=SAFETY,
        ge=1.0,
        le=500.0,
        description="maximal work rate (W); default: the patient record's (max_effort)",
    )
    control_rate_hz: float = Field(10.0, ge=5.0, le=100.0, description="loop rate (Hz)")

    @model_validator(mode="after")
    def _settle_inside_passive(self) -> "WorkRateParams":
        if self.settle_s > 0.5 * self.passive_s:
            raise ValueError(
                "settle_s must be at most half of passive_s (the rest calibrates the passive model)"
            )
        return self


class SetParams(WorkRateParams):
    active_s: float = Field(600.0, ge=30.0, le=3600.0, description="active phase, the step (s)")
    step_fraction: float = Field(
        0.4, ge=0.01, le=1.0, description="target as a fraction of the maximum (thesis: 0.4)"
    )
    final_passive_s: float = Field(240.0, ge=10.0, le=1800.0, description="secondary passive phase (s)")
    show_estimate_in_final_passive: bool = Field(
        False,
        description="show the estimate in the final passive phase (the thesis's original set-up; 4.5 "
        "recommends not to)",
    )
    tracking_settle_s: float = Field(
        30.0,
        ge=0.0,
        le=600.0,
        description="start of the active phase left out of the tracking statistics (s)",
    )


class IetParams(WorkRateParams):
    ramp_to_max_s: float = Field(
        600.0,
        ge=60.0,
        le=3600.0,
        description="time for the ramp to reach the maximal work rate (thesis: ~10 min)",
    )
    ramp_start_fraction: float = Field(
        0.0, ge=0.0, lt=1.0, description="target at the start of the ramp, fraction of the maximum"
    )
    max_active_s: float = Field(900.0, ge=30.0, le=5400.0, description="longest active phase (s)")
    end_shortfall_fraction: float = Field(
        0.2, gt=0.0, lt=1.0, description="'cannot follow': estimate below (1 - this) x target"
    )
    end_after_s: float = Field(20.0, ge=2.0, le=300.0, description="... for this long (s) ends the ramp")
    end_min_target_fraction: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="the end rule applies once the target is above this fraction of the maximum",
    )
    final_passive_s: float = Field(240.0, ge=10.0, le=1800.0, description="secondary passive phase (s)")
    show_estimate_in_final_passive: bool = Field(False, description="as for set")
    tracking_settle_s: float = Field(30.0, ge=0.0, le=600.0, description="as for set")


class MaxEffortParams(WorkRateParams):
    rest_s: float = Field(60.0, ge=5.0, le=1800.0, description="rest phase (s)")
    passive_s: float = Field(180.0, ge=30.0, le=1800.0, description="passive calibration phase (s)")
    bouts: int = Field(3, ge=1, le=10, description="bouts of maximal voluntary effort")
    bout_s: float = Field(12.0, ge=4.0, le=60.0, description="length of a bout (s)")
    bout_settle_s: float = Field(
        4.0, ge=0.0, le=30.0, description="start of a bout left out of its mean (filter rise, reaction) (s)"
    )
    recovery_s: float = Field(60.0, ge=10.0, le=600.0, description="passive walking after each bout (s)")

    @model_validator(mode="after")
    def _settle_inside_bout(self) -> "MaxEffortParams":
        if self.bout_settle_s >= self.bout_s - 1.0:
            raise ValueError("bout_settle_s must leave at least 1 s of the bout")
        return self


def resolve_max_work_rate(
    protocol_id: str, params: WorkRateParams, patient: Mapping[str, Any], required: bool = True
) -> tuple[float | None, str]:
    """The maximal work rate the targets are fractions of: the parameter, else the patient record."""
    if params.max_work_rate_w is not None:
        return float(params.max_work_rate_w), "parameter"
    v = patient.get("max_work_rate_w")
    if v is not None and float(v) > 0.0:
        return float(v), "patient record"
    if required:
        refuse(
            protocol_id,
            "max_work_rate_w",
            "the patient has no maximal work rate on record: run max_effort first "
            "(thesis 4.3.11) or set max_work_rate_w",
        )
    return None, "unknown"


# ================================================================================================ the run


class WorkRateRun(ProtocolRun):
    """Shared machinery of the three protocols: phases rest -> passive (calibration) -> active phase(s) ->
    passive/recovery; subclasses say what the target is and what to compute from the estimates."""

    protocol_id = "work_rate"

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
        self._probe: Callable[[], Mapping[str, Any]] | None = None
        self._truth_w: float | None = None
        self._last_passive: list[Sample] = []
        self.secondary = {
            "estimate": RunningMean(),
            "corrected": RunningMean(),
            "displayed": RunningMean(),
            "truth": RunningMean(),
        }
        self.t_end_s: float | None = None

    # ---------------------------------------------------------------------------------------- setup
    def derived_streams(self) -> Sequence[StreamSpec]:
        return (work_rate_record_spec(self.rate_hz),)

    def on_start(self, ctx: RunContext) -> None:
        self._probe = truth_probe(ctx.station)
        self._publish(ctx)

    def scale_max_w(self) -> float:
        return max(10.0, 1.2 * (self.max_work_rate_w or 40.0))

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
        at 100 Hz) runs off the loop (``ctx.offload``); the subject walks on passively meanwhile, and the samples
        of that extra time are not part of the fit."""
        if self.phase_kind(phase) != "passive" or self.feedback.direct:
            return True
        if self._calibration is None:
            self.collector.stop()
            self._calibration = ctx.offload(self.collector.calibrate)
            self._calibration_asked_t_s = ctx.t_s
        if self._calibration.done():
            return True
        if ctx.t_s - self._calibration_asked_t_s > CALIBRATION_TIMEOUT_S:
            self._calibration.cancel()
            self._calibration_failed(ctx, f"the fit took longer than {CALIBRATION_TIMEOUT_S:.0f} s")
            return True
        return False

    def _calibration_failed(self, ctx: RunContext, why: str) -> None:
        self.calibration_error = why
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
            ctx.event(
                "setting",
                f"passive model: {s['type']} order {s['order']}, fit {s['fit_pct']:.1f} %, "
                f"offset {cal.offset_w:.2f} W",
                {
                    "passive_model": s,
                    "offset_w": round(cal.offset_w, 3),
                    "n_train": cal.n_train,
                    "n_valid": cal.n_valid,
                    "fit_wait_s": round(ctx.t_s - self._calibration_asked_t_s, 3),
                },
            )
        self.phase_ended(phase, ctx)

    def phase_kind(self, phase: Phase) -> str:
        """``rest``, ``passive`` (primary, calibration), ``active``, ``bout``, ``recovery`` or ``final``."""
        return phase.name.split("_")[0] if phase.name.startswith(("bout_", "recovery_")) else phase.name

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
            probe = self._probe
            if probe is not None:
                self._truth_w = float(probe().get("active_work_rate_w", math.nan))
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
                    },
                )
                if kind == "final":
                    sec = self.secondary
                    sec["estimate"].add(fs.estimate_w)
                    sec["corrected"].add(fs.corrected_w)
                    sec["displayed"].add(fs.displayed_w)
                    sec["truth"].add(self._truth_w)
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

    # ---------------------------------------------------------------------------------------- results
    def on_stop(self, ctx: RunContext, state: str) -> None:
        self.t_end_s = ctx.t_s

    def common_results(self, ctx: RunContext) -> dict[str, Any]:
        cal = self.feedback.calibration
        out: dict[str, Any] = {
            "max_work_rate_w": rounded(self.max_work_rate_w, 2),
            "max_work_rate_source": self.max_source,
            "feedback_estimate": self.params.feedback_estimate if not self.feedback.direct else "station",
            "sample_rate_hz": self.rate_hz,
        }
        if self.calibration_error:
            out["calibration_error"] = self.calibration_error
        if cal is not None:
            out["passive_model"] = cal.summary()
            out["passive_calibration"] = {
                "offset_w": rounded(cal.offset_w),
                "fit_pct": rounded(cal.fit_pct, 2),
                "fit_pct_per_drive": {k: rounded(v, 2) for k, v in cal.model.fit_pct.items()},
                "n_train": cal.n_train,
                "n_valid": cal.n_valid,
                "segment_residual_sd_w": [rounded(x) for x in cal.segment_residual_sd_w],
                "table_4_3": cal.table_rows(),
            }
            entries = stored_entries(self.patient)
            own_label = f"{self.protocol_id} #{ctx.session_id} (this session)"
            try:
                cv = cross_validation(entries, cal, self.collector.validation_data(), own_label)
                out["cross_validation"] = cv
                out["recalibration"] = cv["recommendation"]
            except ValueError as exc:
                out["cross_validation"] = {"error": str(exc)}
            out["stored_models_compared"] = [entry_label(e) for e in entries]
        elif self.feedback.direct:
            out["passive_model"] = {"type": "station", "order": None, "fit_pct": None}
        return out

    def secondary_results(self) -> dict[str, Any]:
        sec = self.secondary
        out = {
            "estimate_visible": bool(getattr(self.params, "show_estimate_in_final_passive", False)),
            "offset_w": rounded(sec["displayed"].mean),
            "thesis_estimate_mean_w": rounded(sec["estimate"].mean),
            "corrected_mean_w": rounded(sec["corrected"].mean),
            "n": sec["displayed"].n,
            "note": "mean estimate in the secondary passive phase; the thesis (4.4.4) found it did not return to "
            "zero (residual effort, spasticity, resisting a visible reading)",
        }
        return out

    def patient_model_update(self, ctx: RunContext) -> dict[str, Any]:
        cal = self.feedback.calibration
        if cal is None:
            return {}
        return {PATIENT_MODEL_KEY: patient_record_update(self.patient, cal, self.protocol_id, ctx.session_id)}


def truth_note() -> str:
    return "ground truth of the simulated subject (station.truth()), not a measurement: for honest comparison only"


def _error_stats() -> dict[str, TrackingStats]:
    return {"thesis": TrackingStats(), "corrected": TrackingStats()}


# ================================================================================================ SET / IET


class ExerciseTestRun(WorkRateRun):
    """SET and IET: rest, passive, active (step or ramp), final passive."""

    def __init__(
        self,
        params: SetParams | IetParams,
        info: StationInfo,
        patient: Mapping[str, Any],
        max_work_rate_w: float,
        max_source: str,
        protocol_id: str,
    ) -> None:
        super().__init__(params, info, patient, max_work_rate_w, max_source)
        self.protocol_id = protocol_id
        self.tp: SetParams | IetParams = params
        self.tracking = TrackingStats()
        self.tracking_by = {"thesis": TrackingStats(), "corrected": TrackingStats()}
        self.tracking_truth = TrackingStats()
        self.vs_truth = _error_stats()  # estimate minus truth, with truth as the "target"
        self.active_truth = RunningMean()
        self.active_window: deque[tuple[float, float]] = deque()
        self.peak_30s_w: float | None = None
        self._window_sum = 0.0
        self.shortfall_since: float | None = None
        self.end_requested: str | None = None
        self.active_end_reason: str | None = None
        self.active_elapsed_s: float | None = None
        self.target_at_end_w: float | None = None

    def scale_max_w(self) -> float:
        if self.protocol_id == "set":
            assert isinstance(self.tp, SetParams)
            return max(10.0, 1.6 * self.tp.step_fraction * (self.max_work_rate_w or 0.0))
        return max(10.0, 1.15 * (self.max_work_rate_w or 0.0))

    def target_for(self, elapsed_s: float) -> float:
        m = self.max_work_rate_w or 0.0
        p = self.tp
        if isinstance(p, SetParams):
            return p.step_fraction * m  # the step: 0 before the active phase, this from its first tick
        frac = p.ramp_start_fraction + (1.0 - p.ramp_start_fraction) * elapsed_s / p.ramp_to_max_s
        return frac * m

    def phase_started(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "active":
            self.visible = True
            self.target_w = self.target_for(0.0)
            self.message = ""
        elif phase.name == "final":
            self.visible = bool(self.tp.show_estimate_in_final_passive)

    def phase_ended(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name != "active":
            return
        self.active_elapsed_s = ctx.phase_elapsed_s
        self.target_at_end_w = self.target_w
        if self.end_requested:
            self.active_end_reason = self.end_requested
        elif phase.duration_s is not None and ctx.phase_elapsed_s >= phase.duration_s - 1e-6:
            self.active_end_reason = "duration reached"
        else:
            self.active_end_reason = "ended by the clinician"

    def update_target(self, t_s: float, elapsed_s: float, ctx: RunContext) -> None:
        self.target_w = self.target_for(elapsed_s)

    def on_estimate(self, fs: FeedbackSample, elapsed_s: float, ctx: RunContext) -> None:
        if self.phase is None or self.phase.name != "active":
            return
        p = self.tp
        truth = self._truth_w
        # IET peak: best 30 s mean of the displayed estimate
        w = self.active_window
        w.append((fs.t_s, fs.displayed_w))
        self._window_sum += fs.displayed_w
        while w and w[0][0] < fs.t_s - 30.0:
            self._window_sum -= w.popleft()[1]
        if elapsed_s >= 30.0 and w:
            m = self._window_sum / len(w)
            if self.peak_30s_w is None or m > self.peak_30s_w:
                self.peak_30s_w = m
        if elapsed_s >= p.tracking_settle_s:
            tgt = self.target_w
            self.tracking.add(tgt, fs.displayed_w)
            self.tracking_by["thesis"].add(tgt, fs.estimate_w)
            self.tracking_by["corrected"].add(tgt, fs.corrected_w)
            if truth is not None and math.isfinite(truth):
                self.tracking_truth.add(tgt, truth)
                self.vs_truth["thesis"].add(truth, fs.estimate_w)
                self.vs_truth["corrected"].add(truth, fs.corrected_w)
                self.active_truth.add(truth)
        if isinstance(p, IetParams) and self.end_requested is None:
            m = self.max_work_rate_w or 0.0
            tgt = self.target_w
            if (
                tgt >= p.end_min_target_fraction * m
                and fs.displayed_w < (1.0 - p.end_shortfall_fraction) * tgt
            ):
                if self.shortfall_since is None:
                    self.shortfall_since = fs.t_s
                elif fs.t_s - self.shortfall_since >= p.end_after_s:
                    self.end_requested = (
                        f"the subject could no longer follow: estimate below "
                        f"{100 * (1 - p.end_shortfall_fraction):.0f} % of the target for "
                        f"{p.end_after_s:g} s"
                    )
                    ctx.event(
                        "phase",
                        "incremental test ended: " + self.end_requested,
                        {"target_w": round(tgt, 2), "estimate_w": round(fs.displayed_w, 2)},
                    )
                    ctx.end_phase(self.end_requested)
            else:
                self.shortfall_since = None

    def results(self, ctx: RunContext) -> dict[str, Any]:
        return json_safe(self._results(ctx))

    def _results(self, ctx: RunContext) -> dict[str, Any]:
        out = self.common_results(ctx)
        tr = self.tracking.to_dict()
        out["tracking"] = {
            **tr,
            "estimate": out["feedback_estimate"],
            "from_s_into_active": self.tp.tracking_settle_s,
        }
        out["tracking_by_estimate"] = {k: v.to_dict() for k, v in self.tracking_by.items()}
        if self.protocol_id == "set":
            assert isinstance(self.tp, SetParams)
            out["target_w"] = rounded((self.max_work_rate_w or 0.0) * self.tp.step_fraction, 2)
            out["step_fraction"] = self.tp.step_fraction
        else:
            assert isinstance(self.tp, IetParams)
            out["ramp"] = {
                "slope_w_per_min": rounded(
                    60.0
                    * (self.max_work_rate_w or 0.0)
                    * (1.0 - self.tp.ramp_start_fraction)
                    / self.tp.ramp_to_max_s,
                    3,
                ),
                "ramp_to_max_s": self.tp.ramp_to_max_s,
            }
            out["peak_work_rate_w"] = rounded(self.peak_30s_w, 2)
            out["active_end"] = {
                "reason": self.active_end_reason,
                "elapsed_s": rounded(self.active_elapsed_s, 1),
                "target_w": rounded(self.target_at_end_w, 2),
            }
        out["secondary_passive"] = self.secondary_results()
        level = (self.tp.step_fraction if isinstance(self.tp, SetParams) else 0.4) * (
            self.max_work_rate_w or 0.0
        )
        bias = self.feedback.bias_range_w(level)
        if bias:
            out["thesis_estimate_bias_range_w"] = {
                "at_w": rounded(level, 2),
                "power_spread_evenly": round(bias[0], 3),
                "power_in_one_segment": round(bias[1], 3),
                "note": "expected noise-rectification bias of the thesis's estimate (eqs. 4.33-4.41)",
            }
        if self._probe is not None:
            sec = self.secondary["truth"].mean
            out["simulator_truth"] = {
                "note": truth_note(),
                "active_mean_true_w": rounded(self.active_truth.mean),
                "tracking_true_vs_target": self.tracking_truth.to_dict(),
                "estimate_minus_truth": {
                    k: {"mean_w": v.to_dict()["mean_error_w"], "rmse_w": v.to_dict()["rmse_w"]}
                    for k, v in self.vs_truth.items()
                },
                "secondary_passive_true_mean_w": rounded(sec),
            }
            try:
                tm = self._probe().get("max_work_rate_w")
                out["simulator_truth"]["true_max_work_rate_w"] = rounded(tm)
            except Exception:  # noqa: BLE001
                pass
        updates = self.patient_model_update(ctx)
        if updates:
            out["patient_updates"] = {"models": updates}
        return out


# ================================================================================================ max effort


class MaxEffortRun(WorkRateRun):
    protocol_id = "max_effort"

    def __init__(
        self,
        params: MaxEffortParams,
        info: StationInfo,
        patient: Mapping[str, Any],
        prior_max_w: float | None,
        max_source: str,
    ) -> None:
        super().__init__(params, info, patient, prior_max_w, max_source)
        self.mp = params
        self.bouts: list[dict[str, Any]] = []
        self._bout: dict[str, Any] | None = None

    def scale_max_w(self) -> float:
        best = max([b["displayed"].mean or 0.0 for b in self.bouts] + [0.0])
        return max(20.0, 1.5 * (self.max_work_rate_w or 0.0), 1.3 * best)

    def phase_started(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name.startswith("bout_"):
            self.visible = True
            self.target_w = MAXIMAL_EFFORT_TARGET_W
            self.message = "Push as hard as you can!"
            self.view_target = None
            self._bout = {
                "name": phase.name,
                "t0": ctx.t_s,
                "displayed": RunningMean(),
                "thesis": RunningMean(),
                "corrected": RunningMean(),
                "truth": RunningMean(),
                "peak": None,
            }
        else:
            self.view_target = None

    def _publish(self, ctx: RunContext) -> None:
        super()._publish(ctx)
        if self.phase is not None and self.phase.name.startswith("bout_"):
            last = self.feedback.last
            ctx.set_live(
                "display",
                display_frame(None, last.displayed_w if last else None, self.scale_max_w(), self.message),
            )

    def update_target(self, t_s: float, elapsed_s: float, ctx: RunContext) -> None:
        self.target_w = MAXIMAL_EFFORT_TARGET_W

    def on_estimate(self, fs: FeedbackSample, elapsed_s: float, ctx: RunContext) -> None:
        b = self._bout
        if b is None or self.phase is None or not self.phase.name.startswith("bout_"):
            return
        if elapsed_s < self.mp.bout_settle_s:
            return
        b["displayed"].add(fs.displayed_w)
        b["thesis"].add(fs.estimate_w)
        b["corrected"].add(fs.corrected_w)
        b["truth"].add(self._truth_w)
        if b["peak"] is None or fs.displayed_w > b["peak"]:
            b["peak"] = fs.displayed_w

    def phase_ended(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name.startswith("bout_") and self._bout is not None:
            self.bouts.append(self._bout)
            self._bout = None
            self.target_w = 0.0

    def measured_max(self) -> tuple[float | None, dict[str, Any] | None]:
        done = [b for b in self.bouts if b["displayed"].mean is not None]
        if not done:
            return None, None
        best = max(done, key=lambda b: b["displayed"].mean)
        return best["displayed"].mean, best

    def results(self, ctx: RunContext) -> dict[str, Any]:
        return json_safe(self._results(ctx))

    def _results(self, ctx: RunContext) -> dict[str, Any]:
        out = self.common_results(ctx)
        measured, best = self.measured_max()
        out["max_work_rate_w"] = rounded(measured, 2)
        out["previous_max_work_rate_w"] = rounded(self.max_work_rate_w, 2)
        out["bouts"] = [
            {
                "phase": b["name"],
                "mean_w": rounded(b["displayed"].mean, 2),
                "peak_w": rounded(b["peak"], 2),
                "thesis_estimate_mean_w": rounded(b["thesis"].mean, 2),
                "corrected_mean_w": rounded(b["corrected"].mean, 2),
                "n": b["displayed"].n,
            }
            for b in self.bouts
        ]
        out["bout_rule"] = (
            f"mean displayed estimate ({out['feedback_estimate']}) over each bout after "
            f"{self.mp.bout_settle_s:g} s; the maximum is the best bout"
        )
        if self._probe is not None:
            try:
                true_max = self._probe().get("max_work_rate_w")
            except Exception:  # noqa: BLE001
                true_max = None
            out["simulator_truth"] = {
                "note": truth_note(),
                "true_max_work_rate_w": rounded(true_max),
                "bouts_true_mean_w": [rounded(b["truth"].mean, 2) for b in self.bouts],
            }
        if measured is not None and best is not None:
            models = self.patient_model_update(ctx)
            models[MAX_EFFORT_MODEL_KEY] = {
                "max_work_rate_w": round(measured, 2),
                "estimate": out["feedback_estimate"],
                "thesis_estimate_max_w": rounded(best["thesis"].mean, 2),
                "corrected_max_w": rounded(best["corrected"].mean, 2),
                "bouts_w": [rounded(b["displayed"].mean, 2) for b in self.bouts],
            }
            out["patient_updates"] = {"max_work_rate_w": round(measured, 2), "models": models}
        return out


# ================================================================================================ definitions


def _common_phases(p: WorkRateParams) -> list[Phase]:
    return [
        Phase("rest", "Rest: stand in the Lokomat", p.rest_s, "phase"),
        Phase("passive", "Passive walking (calibration)", p.passive_s, "phase"),
    ]


class _LokomatProtocol(ProtocolDefinition):
    """Shared by the work-rate protocols: they need the orthosis's forces, angles and feedback actuators."""

    stations = LOKOMAT_STATIONS

    def check_station(self, station: StationInfo) -> None:
        super().check_station(station)
        check_work_rate_station(station)


class _ExerciseTest(_LokomatProtocol):
    """SET and IET: the same run (ExerciseTestRun) with a step or a ramp target."""

    def create_run(
        self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]
    ) -> ProtocolRun:
        assert isinstance(params, (SetParams, IetParams))
        m, src = resolve_max_work_rate(self.id, params, patient)
        assert m is not None
        return ExerciseTestRun(params, station, patient, m, src, self.id)


class SetTest(_ExerciseTest):
    id = "set"
    title = "Step exercise test (SET)"
    description = (
        "Rest, passive walking (passive force model calibration), a step of the target work rate from 0 "
        "to 40 % of the maximum followed by biofeedback, passive walking with the estimate hidden "
        "(thesis 4.3.11, 4.5)."
    )
    Params = SetParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        assert isinstance(params, SetParams)
        final_view = "target" if params.show_estimate_in_final_passive else "relax"
        return _common_phases(params) + [
            Phase("active", "Active walking: follow the target", params.active_s, "target"),
            Phase("final", "Passive walking", params.final_passive_s, final_view),
        ]



class IetTest(_ExerciseTest):
    id = "iet"
    title = "Incremental exercise test (IET)"
    description = (
        "Rest, passive walking (calibration), a target ramp reaching the maximal work rate in about 10 "
        "minutes until the subject can no longer follow (or the clinician ends it), passive walking with "
        "the estimate hidden (thesis 4.3.11)."
    )
    Params = IetParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        assert isinstance(params, IetParams)
        final_view = "target" if params.show_estimate_in_final_passive else "relax"
        return _common_phases(params) + [
            Phase("active", "Active walking: follow the rising target", params.max_active_s, "target"),
            Phase("final", "Passive walking", params.final_passive_s, final_view),
        ]



class MaxEffort(_LokomatProtocol):
    id = "max_effort"
    title = "Maximal effort test (familiarisation)"
    description = (
        "Rest, passive walking (calibration), short bouts of maximal voluntary effort with the estimate "
        "shown, passive recovery after each: the best bout is the patient's maximal work rate, stored on "
        "the patient record (thesis 4.3.11, 5.3.6)."
    )
    Params = MaxEffortParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        assert isinstance(params, MaxEffortParams)
        out = _common_phases(params)
        for i in range(1, params.bouts + 1):
            out.append(Phase(f"bout_{i}", f"Maximal effort {i} of {params.bouts}", params.bout_s, "target"))
            out.append(Phase(f"recovery_{i}", "Relax: passive walking", params.recovery_s, "phase"))
        return out

    def create_run(
        self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]
    ) -> ProtocolRun:
        assert isinstance(params, MaxEffortParams)
        m, src = resolve_max_work_rate(self.id, params, patient, required=False)
        return MaxEffortRun(params, station, patient, m, src)

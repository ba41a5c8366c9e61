"""``set`` and ``iet``: one protocol, one run, with a target strategy chosen by the params (thesis 4.3.11).

Rest, passive walking (the passive model's calibration), the active phase in which the subject follows the
target by biofeedback (Fig. 4.11), and a secondary passive phase with the estimate hidden (4.5).  The target
is a :class:`~.work_rate_params.StepTarget` (SET: 0 -> ``step_fraction`` of the maximum) or a
:class:`~.work_rate_params.RampTarget` (IET: reaches the maximum in ``ramp_to_max_s``, ends when the subject
can no longer follow).  The run does the live part (target, display, end rule); the results are
:meth:`ExerciseTest.compute` of the record.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, ClassVar, Mapping, TypeVar

from backend.domain.devices.base import StationInfo
from backend.domain.protocols.base import Phase, RunContext
from backend.domain.protocols.cardiopulmonary import ventilatory_threshold_block
from backend.domain.protocols.util import RunningMean, TrackingStats, omitted_if_none, rounded
from backend.domain.protocols.work_rate_calibration import recorded_calibration
from backend.domain.protocols.work_rate_common import LokomatProtocol, common_phases
from backend.domain.protocols.work_rate_feedback import FeedbackSample, true_value
from backend.domain.protocols.work_rate_params import (
    ExerciseParams,
    IetParams,
    SetParams,
    resolve_max_work_rate,
)
from backend.domain.protocols.work_rate_results import (
    BiasRange,
    SecondaryPassive,
    Tracking,
    TrackingSummary,
    WorkRateResults,
    _Block,
    active_estimate_block,
    bias_range,
    common_fields,
    estimate_rows,
    passive_model_update,
    truth_note,
)
from backend.domain.protocols.work_rate_run import WorkRateRun
from backend.domain.runner.record import RunRecord

EP = TypeVar("EP", SetParams, IetParams)

#: the IET's peak work rate is the best mean of the displayed estimate over this long (s)
PEAK_WINDOW_S = 30.0
SECONDARY_NOTE = (
    "mean estimate in the secondary passive phase; the thesis (4.4.4) found it did not return to "
    "zero (residual effort, spasticity, resisting a visible reading)"
)


class ExerciseTestRun(WorkRateRun):
    """SET and IET: rest, passive, active (the strategy's target), final passive (see the module docstring)."""

    def __init__(
        self,
        params: ExerciseParams,
        info: StationInfo,
        patient: Mapping[str, Any],
        max_work_rate_w: float,
        max_source: str,
        protocol_id: str,
    ) -> None:
        super().__init__(params, info, patient, max_work_rate_w, max_source)
        self.protocol_id = protocol_id
        self.tp = params
        self.strategy = params.target()
        self.shortfall_since: float | None = None
        self.end_requested: str | None = None

    def scale_max_w(self) -> float:
        return self.strategy.scale_max_w(self.max_work_rate_w or 0.0)

    def phase_started(self, phase: Phase, ctx: RunContext) -> None:
        if phase.kind == "active":
            self.walk.visible = True
            self.walk.target_w = self.strategy.target_w(0.0, self.max_work_rate_w or 0.0)
            self.walk.message = ""
        elif phase.role == "secondary":
            self.walk.visible = bool(self.tp.show_estimate_in_final_passive)

    def update_target(self, t_s: float, elapsed_s: float, ctx: RunContext) -> None:
        self.walk.target_w = self.strategy.target_w(elapsed_s, self.max_work_rate_w or 0.0)

    def on_estimate(self, fs: FeedbackSample, elapsed_s: float, ctx: RunContext) -> None:
        """The strategy's end rule (the ramp's "can no longer follow"; the step has none): the displayed
        estimate short of the target for ``end_after_s`` ends the active phase."""
        if self.phase is None or self.phase.kind != "active" or self.end_requested is not None:
            return
        s = self.strategy
        if not s.cannot_follow(self.walk.target_w, fs.displayed_w, self.max_work_rate_w or 0.0):
            self.shortfall_since = None
        elif self.shortfall_since is None:
            self.shortfall_since = fs.t_s
        elif fs.t_s - self.shortfall_since >= s.end_after_s:
            self.end_requested = s.end_reason()
            ctx.event(
                "phase",
                "incremental test ended: " + self.end_requested,
                {"target_w": round(self.walk.target_w, 2), "estimate_w": round(fs.displayed_w, 2)},
            )
            ctx.end_phase(self.end_requested)


# ================================================================================================ results


class Ramp(_Block):
    slope_w_per_min: float | None
    ramp_to_max_s: float


class ActiveEnd(_Block):
    """How the active phase ended (``None``s: the session ended inside it)."""

    reason: str | None
    elapsed_s: float | None
    target_w: float | None


class ExerciseResults(WorkRateResults):
    tracking: Tracking
    tracking_by_estimate: dict[str, TrackingSummary]
    secondary_passive: SecondaryPassive
    thesis_estimate_bias_range_w: BiasRange | None = omitted_if_none()
    #: the signed active estimate with its CI (docs/work_rate.md); absent for a record made before it existed
    active_estimate: dict[str, Any] | None = omitted_if_none()


class SetResults(ExerciseResults):
    target_w: float | None
    step_fraction: float


class IetResults(ExerciseResults):
    ramp: Ramp
    peak_work_rate_w: float | None
    active_end: ActiveEnd
    #: the V-slope ventilatory threshold of the ramp's breaths (issue 18, :mod:`.cardiopulmonary`); absent on a
    #: station without a gas analyser
    ventilatory_threshold: dict[str, Any] | None = omitted_if_none()


def _active_end(record: RunRecord, params: ExerciseParams, max_w: float) -> dict[str, Any]:
    """Reason, length and last target of the active phase, from the runner's phase-ended event."""
    ended = [
        e
        for e in record.events_of("phase")
        if e.data.get("phase") == "active" and "reason" in e.data and "index" not in e.data
    ]
    ph = record.phase("active")
    if not ended or ph is None or ph.t_end_s is None:
        return {"reason": None, "elapsed_s": None, "target_w": None}
    reason = str(ended[-1].data["reason"])
    period = 1.0 / record.control_rate_hz
    last_tick = (round(ph.t_end_s / period) - 1) * period  # the target the run last set (the tick before)
    return {
        "reason": "ended by the clinician" if reason == "advanced by user" else reason,
        "elapsed_s": rounded(float(ended[-1].data["elapsed_s"]), 1),
        "target_w": rounded(params.target().target_w(last_tick - ph.t_start_s, max_w), 2),
    }


def compute_exercise(record: RunRecord, params: ExerciseParams) -> dict[str, Any]:
    """The fields of the SET/IET results from the record (see :mod:`.work_rate_results`): tracking of the
    displayed estimate (and of the others) after ``tracking_settle_s`` into the active phase, the secondary
    passive phase's means, the IET's peak, the calibration, and the comparison with the simulator's truth."""
    max_w, source = resolve_max_work_rate(record.protocol, params, record.patient)
    m = max_w or 0.0
    rc = recorded_calibration(record)
    strategy = params.target()
    tracking = TrackingStats()
    by = {"thesis": TrackingStats(), "corrected": TrackingStats(), "active": TrackingStats()}
    truth_tracking = TrackingStats()
    vs_truth = {"thesis": TrackingStats(), "corrected": TrackingStats(), "active": TrackingStats()}
    active_truth = RunningMean()
    sec = {k: RunningMean() for k in ("estimate", "corrected", "displayed", "truth", "active")}
    act_mean = RunningMean()
    span = {"active": [math.inf, -math.inf], "secondary": [math.inf, -math.inf]}
    window: deque[tuple[float, float]] = deque()
    window_sum, peak = 0.0, None
    load_t: list[float] = []
    load_w: list[float] = []
    for r in estimate_rows(record):
        if r.kind == "passive" and r.role == "secondary":
            sec["estimate"].add(r.estimate_w)
            sec["corrected"].add(r.corrected_w)
            sec["displayed"].add(r.displayed_w)
            sec["truth"].add(r.truth_w)
            if math.isfinite(r.active_w):
                sec["active"].add(r.active_w)
                span["secondary"] = [min(span["secondary"][0], r.t_s), max(span["secondary"][1], r.t_s)]
        if r.kind != "active":
            continue
        load_t.append(r.t_s)
        load_w.append(r.target_w)
        window.append((r.t_s, r.displayed_w))
        window_sum += r.displayed_w
        while window and window[0][0] < r.t_s - PEAK_WINDOW_S:
            window_sum -= window.popleft()[1]
        if r.elapsed_s >= PEAK_WINDOW_S and window:
            mean = window_sum / len(window)
            if peak is None or mean > peak:
                peak = mean
        if r.elapsed_s >= params.tracking_settle_s:
            tracking.add(r.target_w, r.displayed_w)
            by["thesis"].add(r.target_w, r.estimate_w)
            by["corrected"].add(r.target_w, r.corrected_w)
            has_active = math.isfinite(r.active_w)
            if has_active:
                by["active"].add(r.target_w, r.active_w)
                act_mean.add(r.active_w)
                span["active"] = [min(span["active"][0], r.t_s), max(span["active"][1], r.t_s)]
            truth = r.truth_w
            if truth is not None and math.isfinite(truth):
                truth_tracking.add(r.target_w, truth)
                vs_truth["thesis"].add(truth, r.estimate_w)
                vs_truth["corrected"].add(truth, r.corrected_w)
                if has_active:
                    vs_truth["active"].add(truth, r.active_w)
                active_truth.add(truth)
    out = common_fields(record, params, max_w, source, rc)
    out["tracking"] = {
        **tracking.to_dict(),
        "estimate": out["feedback_estimate"],
        "from_s_into_active": params.tracking_settle_s,
    }
    out["tracking_by_estimate"] = {k: v.to_dict() for k, v in by.items()}
    out.update(strategy.results(m, peak, _active_end(record, params, m)))
    out["secondary_passive"] = SecondaryPassive(
        estimate_visible=params.show_estimate_in_final_passive,
        offset_w=rounded(sec["displayed"].mean),
        thesis_estimate_mean_w=rounded(sec["estimate"].mean),
        corrected_mean_w=rounded(sec["corrected"].mean),
        n=sec["displayed"].n,
        note=SECONDARY_NOTE,
    )
    out["thesis_estimate_bias_range_w"] = bias_range(rc, strategy.bias_level_w(m))
    block = active_estimate_block(rc, act_mean, sec["active"], max(0.0, span["active"][1] - span["active"][0]),
                                  max(0.0, span["secondary"][1] - span["secondary"][0]))
    if block is not None:
        out["active_estimate"] = block
    if by["active"].to_dict().get("n", 0) == 0:
        del by["active"]
        del vs_truth["active"]
    if record.sim_truth is not None:  # a simulated station; on a real one there is no truth to compare with
        out["sim_truth"] = {
            "note": truth_note(),
            "active_mean_true_w": rounded(active_truth.mean),
            "tracking_true_vs_target": truth_tracking.to_dict(),
            "estimate_minus_truth": {
                k: {"mean_w": v.to_dict()["mean_error_w"], "rmse_w": v.to_dict()["rmse_w"]}
                for k, v in vs_truth.items()
            },
            "secondary_passive_true_mean_w": rounded(sec["truth"].mean),
            "true_max_work_rate_w": rounded(true_value(record.sim_truth, "max_work_rate_w")),
        }
    if isinstance(params, IetParams):
        vt = ventilatory_threshold_block(record, "active", (load_t, load_w) if load_t else None)
        if vt is not None:
            out["ventilatory_threshold"] = vt
            truth_vt = true_value(record.sim_truth, "gas_exchange_threshold_vo2_ml_min")
            if "sim_truth" in out and truth_vt is not None:
                out["sim_truth"]["gas_exchange_threshold_vo2_ml_min"] = rounded(float(truth_vt), 1)
    updates = passive_model_update(record, rc)
    if updates:
        out["patient_updates"] = {"models": updates}
    return out


# ================================================================================================ definitions


class ExerciseTest(LokomatProtocol[EP]):
    """SET and IET: the same phases and run; the params choose the target strategy."""

    active_title: ClassVar[str]
    Results: ClassVar[type[ExerciseResults]]

    def phases(self, params: EP) -> list[Phase]:
        final_view = "target" if params.show_estimate_in_final_passive else "relax"
        return common_phases(params) + [
            Phase(
                "active",
                self.active_title,
                params.active_phase_s,
                "target",
                kind="active",
                role=params.target().name,
                guide="biofeedback",
            ),
            Phase(
                "final",
                "Passive walking",
                params.final_passive_s,
                final_view,
                kind="passive",
                role="secondary",
                guide="orthosis",
            ),
        ]

    def create_run(self, params: EP, station: StationInfo, patient: Mapping[str, Any]) -> ExerciseTestRun:
        m, src = resolve_max_work_rate(self.id, params, patient)
        if m is None:  # resolve_max_work_rate refuses (raises) when there is none
            raise ValueError("no maximal work rate")
        return ExerciseTestRun(params, station, patient, m, src, self.id)

    def compute(self, record: RunRecord) -> ExerciseResults:
        params = self.Params.model_validate(record.params)
        return self.Results.model_validate(compute_exercise(record, params))


class SetTest(ExerciseTest[SetParams]):
    id = "set"
    title = "Step exercise test (SET)"
    description = (
        "Rest, passive walking (passive force model calibration), a step of the target work rate from 0 "
        "to 40 % of the maximum followed by biofeedback, passive walking with the estimate hidden "
        "(thesis 4.3.11, 4.5)."
    )
    Params = SetParams
    Results = SetResults
    active_title = "Active walking: follow the target"


class IetTest(ExerciseTest[IetParams]):
    id = "iet"
    title = "Incremental exercise test (IET)"
    description = (
        "Rest, passive walking (calibration), a target ramp reaching the maximal work rate in about 10 "
        "minutes until the subject can no longer follow (or the clinician ends it), passive walking with "
        "the estimate hidden (thesis 4.3.11)."
    )
    Params = IetParams
    Results = IetResults
    active_title = "Active walking: follow the rising target"

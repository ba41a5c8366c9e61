"""``max_effort``: the familiarisation test that measures the patient's maximal work rate (thesis 4.3.11).

"The characteristics of the SETs and IETs were determined using data from maximal effort tests conducted during
initial familiarisation sessions where the subjects performed brief periods of maximal volitional force
production."  Rest, passive walking (calibration), then ``bouts`` bouts of maximal voluntary effort with the
estimate shown (no target line), each followed by passive recovery.  A bout's work rate is the mean displayed
estimate over the bout after ``bout_settle_s`` (the 1.8 s rise of the 1.2 rad/s filter plus the subject's
reaction); the maximum is the best bout, stored on the patient record.  The results are
:meth:`MaxEffort.compute` of the record.
"""

from __future__ import annotations

from typing import Any, Mapping

from backend.domain.devices.base import StationInfo
from backend.domain.protocols.base import Phase, RunContext
from backend.domain.protocols.util import RunningMean, rounded
from backend.domain.protocols.work_rate_calibration import recorded_calibration
from backend.domain.protocols.work_rate_common import LokomatProtocol, common_phases
from backend.domain.protocols.work_rate_feedback import (
    MAXIMAL_EFFORT_TARGET_W,
    FeedbackSample,
    display_frame,
    true_value,
)
from backend.domain.protocols.work_rate_params import MaxEffortParams, resolve_max_work_rate
from backend.domain.protocols.work_rate_results import (
    WorkRateResults,
    _Block,
    common_fields,
    estimate_rows,
    passive_model_update,
    truth_note,
)
from backend.domain.protocols.work_rate_run import WorkRateRun
from backend.domain.runner.record import RunRecord

#: patient["models"] key of the maximal-effort test's details
MAX_EFFORT_MODEL_KEY = "work_rate_max"
BOUT_MESSAGE = "Push as hard as you can!"


class MaxEffortRun(WorkRateRun):
    """The live part: a bout asks for a maximal effort (the top of the target's range) and shows the estimate;
    the bouts' running means only scale the patient display."""

    protocol_id = "max_effort"
    calibration_needed_by = "bout_1"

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
        self._bout_means: list[RunningMean] = []  # the display's scale only

    def scale_max_w(self) -> float:
        best = max([b.mean or 0.0 for b in self._bout_means] + [0.0])
        return max(20.0, 1.5 * (self.max_work_rate_w or 0.0), 1.3 * best)

    def _in_bout(self) -> bool:
        return self.phase is not None and self.phase.role == "bout"

    def phase_started(self, phase: Phase, ctx: RunContext) -> None:
        self.view_target = None
        if phase.role == "bout":
            self.walk.visible = True
            self.walk.target_w = MAXIMAL_EFFORT_TARGET_W
            self.walk.message = BOUT_MESSAGE
            self._bout_means.append(RunningMean())

    def phase_ended(self, phase: Phase, ctx: RunContext) -> None:
        if phase.role == "bout":
            self.walk.target_w = 0.0

    def _publish(self, ctx: RunContext) -> None:
        super()._publish(ctx)
        if self._in_bout():
            last = self.walk.feedback.last
            ctx.set_live(
                "display",
                display_frame(None, last.displayed_w if last else None, self.scale_max_w(), self.walk.message,
                              estimate_sd_w=self.walk.feedback.displayed_sd_w),
            )

    def update_target(self, t_s: float, elapsed_s: float, ctx: RunContext) -> None:
        self.walk.target_w = MAXIMAL_EFFORT_TARGET_W

    def on_estimate(self, fs: FeedbackSample, elapsed_s: float, ctx: RunContext) -> None:
        if self._in_bout() and self._bout_means and elapsed_s >= self.mp.bout_settle_s:
            self._bout_means[-1].add(fs.displayed_w)


class Bout(_Block):
    phase: str
    mean_w: float | None
    peak_w: float | None
    thesis_estimate_mean_w: float | None
    corrected_mean_w: float | None
    n: int


class MaxEffortResults(WorkRateResults):
    previous_max_work_rate_w: float | None
    bouts: list[Bout]
    bout_rule: str


def compute_max_effort(record: RunRecord, params: MaxEffortParams) -> dict[str, Any]:
    """The bouts (those that ended), the maximum (the best bout's mean displayed estimate), the calibration,
    the patient updates and, on a simulated station, the truth."""
    prior, source = resolve_max_work_rate(record.protocol, params, record.patient, required=False)
    rc = recorded_calibration(record)
    ended = {p.name for p in record.phases if p.t_end_s is not None}
    bouts: dict[str, dict[str, Any]] = {}
    for r in estimate_rows(record):
        if r.role != "bout" or r.phase not in ended or r.elapsed_s < params.bout_settle_s:
            continue
        b = bouts.setdefault(
            r.phase, {k: RunningMean() for k in ("displayed", "thesis", "corrected", "truth")}
        )
        b["displayed"].add(r.displayed_w)
        b["thesis"].add(r.estimate_w)
        b["corrected"].add(r.corrected_w)
        b["truth"].add(r.truth_w)
        if b.get("peak") is None or r.displayed_w > b["peak"]:
            b["peak"] = r.displayed_w
    order = [p.name for p in record.phases if p.name in ended and _is_bout(record, p.name)]
    runs = [
        (name, bouts.get(name) or {k: RunningMean() for k in ("displayed", "thesis", "corrected", "truth")})
        for name in order
    ]
    done = [(n, b) for n, b in runs if b["displayed"].mean is not None]
    best = max(done, key=lambda nb: nb[1]["displayed"].mean)[1] if done else None
    measured = best["displayed"].mean if best is not None else None
    out = common_fields(record, params, prior, source, rc)
    out["max_work_rate_w"] = rounded(measured, 2)
    out["previous_max_work_rate_w"] = rounded(prior, 2)
    out["bouts"] = [
        {
            "phase": n,
            "mean_w": rounded(b["displayed"].mean, 2),
            "peak_w": rounded(b.get("peak"), 2),
            "thesis_estimate_mean_w": rounded(b["thesis"].mean, 2),
            "corrected_mean_w": rounded(b["corrected"].mean, 2),
            "n": b["displayed"].n,
        }
        for n, b in runs
    ]
    out["bout_rule"] = (
        f"mean displayed estimate ({out['feedback_estimate']}) over each bout after "
        f"{params.bout_settle_s:g} s; the maximum is the best bout"
    )
    if record.sim_truth is not None:  # a simulated station; on a real one there is no truth to compare with
        out["sim_truth"] = {
            "note": truth_note(),
            "true_max_work_rate_w": rounded(true_value(record.sim_truth, "max_work_rate_w")),
            "bouts_true_mean_w": [rounded(b["truth"].mean, 2) for _, b in runs],
        }
    if measured is not None and best is not None:
        models = passive_model_update(record, rc)
        models[MAX_EFFORT_MODEL_KEY] = {
            "max_work_rate_w": round(measured, 2),
            "estimate": out["feedback_estimate"],
            "thesis_estimate_max_w": rounded(best["thesis"].mean, 2),
            "corrected_max_w": rounded(best["corrected"].mean, 2),
            "bouts_w": [rounded(b["displayed"].mean, 2) for _, b in runs],
        }
        out["patient_updates"] = {"max_work_rate_w": round(measured, 2), "models": models}
    return out


def _is_bout(record: RunRecord, name: str) -> bool:
    return any(p.get("name") == name and p.get("role") == "bout" for p in record.plan)


class MaxEffort(LokomatProtocol[MaxEffortParams]):
    id = "max_effort"
    title = "Maximal effort test (familiarisation)"
    description = (
        "Rest, passive walking (calibration), short bouts of maximal voluntary effort with the estimate "
        "shown, passive recovery after each: the best bout is the patient's maximal work rate, stored on "
        "the patient record (thesis 4.3.11, 5.3.6)."
    )
    Params = MaxEffortParams
    Results = MaxEffortResults

    def phases(self, params: MaxEffortParams) -> list[Phase]:
        out = common_phases(params)
        for i in range(1, params.bouts + 1):
            out.append(
                Phase(
                    f"bout_{i}",
                    f"Maximal effort {i} of {params.bouts}",
                    params.bout_s,
                    "target",
                    kind="active",
                    role="bout",
                    guide="biofeedback",
                )
            )
            out.append(
                Phase(
                    f"recovery_{i}",
                    "Relax: passive walking",
                    params.recovery_s,
                    "phase",
                    kind="passive",
                    role="recovery",
                    guide="orthosis",
                )
            )
        return out

    def create_run(
        self, params: MaxEffortParams, station: StationInfo, patient: Mapping[str, Any]
    ) -> MaxEffortRun:
        m, src = resolve_max_work_rate(self.id, params, patient, required=False)
        return MaxEffortRun(params, station, patient, m, src)

    def compute(self, record: RunRecord) -> MaxEffortResults:
        return MaxEffortResults.model_validate(
            compute_max_effort(record, self.Params.model_validate(record.params))
        )

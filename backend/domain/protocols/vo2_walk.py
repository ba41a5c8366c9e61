"""The walking part of the VO2 runs, composed (issue 12: no ``WorkRateRun`` base class).

Thesis Fig. 5.3: the VO2 plant contains chapter 4's inner loop, the subject following a target work rate by
biofeedback (Fig. 4.11).  :class:`WalkingLoop` is the object a VO2 run holds for it: the work-rate estimator and
the display (``work_rate_feedback.WorkRateFeedback``), the passive calibration of the primary passive phase
(``PassiveCollector``, thesis 4.3.5-4.3.8, fitted through ``ctx.design`` off the loop, holding the phase until the
fit is done), the display commands and the live frames, and the recorded ``work_rate_estimate`` stream.

:func:`walking_results` is the compute side: the calibration block of the results (passive model, Table 4.3,
the Table 4.2 cross-validation against the patient's stored models) from the record: the model the run used is
recorded with its ``calibration`` event (``PassiveCalibration.to_dict``), the validation half is read back from
the recorded orthosis stream.

``TODO(issue 12)``: duplicated from ``work_rate_tests.WorkRateRun`` (merge once the work-rate port has landed):
the calibration steps of ``phase_may_end``/``on_phase_end``, ``step``'s estimate recording, ``_publish``,
``common_results`` and ``patient_model_update``.
"""

from __future__ import annotations

import math
from concurrent.futures import Future
from typing import Any, Mapping, Sequence

import numpy as np

from backend.domain.analysis.passive_force_model import PassiveCalibration, samples_to_arrays, validation_half
from backend.domain.analysis.work_rate import ORTHOSIS_STREAM
from backend.domain.devices.base import Sample, StationInfo
from backend.domain.devices.sim_hooks import SimHooks
from backend.domain.protocols.base import Phase, RunContext
from backend.domain.protocols.passive_model_history import (
    PATIENT_MODEL_KEY,
    cross_validation,
    entry_label,
    patient_record_update,
    stored_entries,
)
from backend.domain.protocols.vo2_params import Vo2Params
from backend.domain.protocols.work_rate_feedback import (
    DIRECT_STREAM,
    WORK_RATE_RECORD,
    FeedbackSample,
    PassiveCollector,
    WorkRateFeedback,
    display_commands,
    display_frame,
    rounded,
)
from backend.domain.runner.record import RunRecord

REST_MESSAGE = "Stand still and relax."
PASSIVE_MESSAGE = "Let the machine walk you. Keep a good upright posture, do not push."
#: the kind of the ``calibration`` event (its data: the passive model the estimator used)
CALIBRATION_EVENT = "calibration"
#: the ``ctx.design`` step of the passive fit
CALIBRATION_DESIGN = "passive_calibration"
TRUTH_NOTE = ("ground truth of the simulated subject (the station's sim hooks), not a measurement: for honest "
              "comparison only")


def true_work_rate_w(sim: SimHooks | None) -> float | None:
    """The simulated subject's true active work rate now (``truth_now()['active_work_rate_w']``, of the first
    part of a composite that has it); ``None`` on a real station or a simulator without it."""
    if sim is None or sim.truth_now is None:
        return None
    now = sim.truth_now()
    if "active_work_rate_w" in now:
        return float(now["active_work_rate_w"])
    for part in now.values():
        if isinstance(part, Mapping) and "active_work_rate_w" in part:
            return float(part["active_work_rate_w"])
    return None


class WalkingLoop:
    """The inner loop a VO2 run holds (see the module docstring).  ``target_w``, ``visible`` and ``message``
    are the run's to set in its target phases; ``calibration_needed_by`` is the phase after the passive one."""

    def __init__(self, params: Vo2Params, info: StationInfo, calibration_needed_by: str) -> None:
        self.params = params
        self.feedback = WorkRateFeedback(info, params.feedback_estimate)
        self.collector = PassiveCollector(params.settle_s)
        self.needed_by = calibration_needed_by
        self.kind = "rest"
        self.target_w = 0.0
        self.visible = False
        self.walking = False
        self.message = REST_MESSAGE
        self.truth_w: float | None = None
        self._fit: Future[PassiveCalibration] | None = None

    # -- phases ------------------------------------------------------------------------------------------
    def phase_started(self, phase: Phase, ctx: RunContext) -> None:
        self.kind = phase.kind
        self.walking = phase.kind != "rest"
        self.target_w = 0.0
        self.visible = False
        if phase.kind == "rest":
            self.message = REST_MESSAGE
        elif phase.kind == "passive":
            self.message = PASSIVE_MESSAGE
            if not self.feedback.direct:
                self.collector.start(ctx.t_s)

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        """The passive phase ends once its model is fitted: the fit starts (off the loop, ``ctx.design``) when
        the phase is due to end; the runner holds the phase until it is done (and faults the session when it
        fails or takes longer than ``runner.DESIGN_TIMEOUT_S``).  The subject walks on passively meanwhile; the
        samples of that extra time are not part of the fit."""
        if phase.kind != "passive" or self.feedback.direct:
            return True
        if self._fit is None:
            self.collector.stop()
            self._fit = ctx.design(CALIBRATION_DESIGN, self.collector.calibrate, needed_by=self.needed_by)
        return self._fit.done()

    def phase_ended(self, phase: Phase, ctx: RunContext) -> None:
        if phase.kind != "passive" or self.feedback.direct:
            return
        fut = self._fit
        try:
            if fut is None or not fut.done():
                raise ValueError("the passive phase ended before its model was fitted")
            cal = fut.result()
        except ValueError as exc:
            ctx.alarm("high", "calibration", f"passive calibration failed: {exc}")
            ctx.event(CALIBRATION_EVENT, f"passive calibration failed: {exc}", {"error": str(exc)})
            ctx.fault(f"passive calibration failed: {exc}")
            return
        self.feedback.set_calibration(cal, self.collector.samples[-3:])
        s = cal.summary()
        used = self.collector.samples
        ctx.event(
            CALIBRATION_EVENT,
            f"passive model: {s['type']} order {s['order']}, fit {s['fit_pct']:.1f} %, offset {cal.offset_w:.2f} W",
            {"calibration": cal.to_dict(), "n_samples": len(used),
             "t_first_s": used[0].t_s if used else None, "t_last_s": used[-1].t_s if used else None},
        )

    # -- loop ----------------------------------------------------------------------------------------------
    def update(self, samples: Sequence[Sample], ctx: RunContext) -> list[FeedbackSample]:
        """Collect passive samples, run the estimator, record its estimates (and the simulator's truth)."""
        if self.kind == "passive":
            self.collector.add(samples)
        new = self.feedback.update(samples)
        if new:
            self.truth_w = true_work_rate_w(ctx.sim)
            for fs in new:
                ctx.record(WORK_RATE_RECORD, fs.t_s, {"target_w": self.target_w, "estimate_w": fs.estimate_w,
                                                      "corrected_w": fs.corrected_w, "displayed_w": fs.displayed_w,
                                                      "raw_w": fs.raw_w, "tick_t_s": ctx.t_s})
        return new

    def commands(self, with_target: bool = True) -> dict[str, float]:
        """The display actuators; without ``target_work_rate_w`` when a controller slot owns it."""
        speed = self.params.gait_speed_m_s if self.walking else 0.0
        cmds = display_commands(speed, self.target_w, self.feedback.displayed_w, self.visible)
        if not with_target:
            del cmds["target_work_rate_w"]
        return cmds

    def publish(self, ctx: RunContext, scale_max_w: float, max_work_rate_w: float) -> None:
        fb = self.feedback
        last = fb.last
        shown = last.displayed_w if (last is not None and self.visible) else None
        ctx.set_live("display", display_frame(self.target_w or None, shown, scale_max_w, self.message))
        cal = fb.calibration
        bias = fb.bias_range_w(self.target_w) if self.target_w > 0 else None
        ctx.set_live("work_rate", {
            "target_w": rounded(self.target_w, 2),
            "estimate_w": rounded(last.estimate_w if last else None, 2),
            "corrected_w": rounded(last.corrected_w if last else None, 2),
            "displayed_w": rounded(last.displayed_w if last else None, 2),
            "feedback_estimate": self.params.feedback_estimate,
            "estimate_visible_to_patient": bool(self.visible and last is not None),
            "max_work_rate_w": max_work_rate_w,
            "passive_model": cal.summary() if cal else None,
            "offset_w": rounded(cal.offset_w, 3) if cal else None,
            "thesis_estimate_bias_range_w": [round(b, 2) for b in bias] if bias else None,
        })


# ---------------------------------------------------------------------------------------------- compute side


def is_direct(record: RunRecord) -> bool:
    """The station delivers the work rate itself (no orthosis forces to calibrate on)."""
    return ORTHOSIS_STREAM not in record.streams and DIRECT_STREAM in record.streams


def _sample_rate_hz(record: RunRecord) -> float:
    for name in (ORTHOSIS_STREAM, DIRECT_STREAM):
        if name in record.streams and record.streams[name].channels:
            return record.streams[name].channels[0].rate_hz
    return 5.0


def recorded_calibration(record: RunRecord) -> tuple[PassiveCalibration | None, dict[str, Any] | None, str | None]:
    """The passive model the run used (from its ``calibration`` event), the event's data, and the error."""
    for e in record.events_of(CALIBRATION_EVENT):
        if "error" in e.data:
            return None, e.data, str(e.data["error"])
        return PassiveCalibration.from_dict(e.data["calibration"]), e.data, None
    for e in record.events_of("design"):
        if e.data.get("name") == CALIBRATION_DESIGN and not e.data.get("ok", True):
            return None, None, str(e.data.get("error"))
    return None, None, None


def _validation_data(record: RunRecord, data: Mapping[str, Any]) -> dict[str, Any]:
    """The validation half of the samples the calibration was fitted on, read back from the orthosis stream."""
    st = record.stream(ORTHOSIS_STREAM)
    n = int(data["n_samples"])
    i0 = int(np.searchsorted(st.t_s, float(data["t_first_s"]), side="left"))
    rows = [Sample(ORTHOSIS_STREAM, t, v) for t, v in zip(st.t_s[i0:i0 + n].tolist(),
                                                         _rows(st.values[i0:i0 + n], st.names))]
    t, values = samples_to_arrays(rows)
    return validation_half(t, values)[1]


def _rows(values: np.ndarray, names: Sequence[str]) -> list[dict[str, float]]:
    return [{c: v for c, v in zip(names, row) if not math.isnan(v)} for row in values.tolist()]


def walking_results(record: RunRecord, protocol_id: str, max_work_rate_w: float,
                    max_source: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The calibration block of the results, and the patient's passive-model update (``{}``: none)."""
    params_fb = record.params.get("feedback_estimate", "corrected")
    direct = is_direct(record)
    out: dict[str, Any] = {
        "max_work_rate_w": rounded(max_work_rate_w, 2),
        "max_work_rate_source": max_source,
        "feedback_estimate": params_fb if not direct else "station",
        "sample_rate_hz": _sample_rate_hz(record),
    }
    cal, data, error = recorded_calibration(record)
    if error:
        out["calibration_error"] = error
    update: dict[str, Any] = {}
    if cal is not None and data is not None:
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
        entries = stored_entries(record.patient)
        own_label = f"{protocol_id} #{record.session_id} (this session)"
        try:
            cv = cross_validation(entries, cal, _validation_data(record, data), own_label)
            out["cross_validation"] = cv
            out["recalibration"] = cv["recommendation"]
        except ValueError as exc:
            out["cross_validation"] = {"error": str(exc)}
        out["stored_models_compared"] = [entry_label(e) for e in entries]
        update = {PATIENT_MODEL_KEY: patient_record_update(record.patient, cal, protocol_id, record.session_id)}
    elif direct:
        out["passive_model"] = {"type": "station", "order": None, "fit_pct": None}
    return out, update

"""Results of the Lokomat work-rate protocols, computed from the record (``compute(record)``).

The record holds what the run saw and did: the ``work_rate_estimate`` stream (every estimate with the target
and the tick that computed it), the ``sim_truth_work_rate`` stream on a simulated station, the calibration
event, the phases that ran (with their planned ``kind``/``role``), the params and the patient record.
:func:`estimate_rows` replays the estimate rows in the order the run made them, each with its phase and the
time into it, so the running statistics (:mod:`.util`) add the same floats in the same order as they would
have live.  Keys and values are those of the results before they were computed from the record
(``docs/protocols_work_rate_vo2.md``, ``API_CONTRACT.md``); the comparison with the simulator's truth is the
``sim_truth`` block (in the JSON under the contract's name ``simulator_truth``), absent on a real station.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterator

from pydantic import BaseModel, ConfigDict

from backend.domain.analysis.work_rate import ORTHOSIS_STREAM, display_bias_range_w
from backend.domain.protocols.base import SIM_TRUTH_KEY, ProtocolResults
from backend.domain.protocols.passive_model_history import PATIENT_MODEL_KEY, patient_record_update
from backend.domain.protocols.util import omitted_if_none, rounded
from backend.domain.protocols.work_rate_calibration import RecordedCalibration, calibration_results
from backend.domain.protocols.work_rate_feedback import (
    DIRECT_STREAM,
    SIM_TRUTH_CHANNEL,
    SIM_TRUTH_STREAM,
    WORK_RATE_RECORD,
)
from backend.domain.protocols.work_rate_params import LokomatWalkParams
from backend.domain.runner.record import PhaseRecord, RunRecord


def truth_note() -> str:
    return (
        "ground truth of the simulated subject (the station's sim hooks), not a measurement: for honest "
        "comparison only"
    )


class _Block(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PassiveModelSummary(_Block):
    """The contract's ``passive_model``: structure, order and mean validation fit (thesis Table 4.3)."""

    type: str
    order: int | None
    fit_pct: float | None


class TrackingSummary(_Block):
    """:class:`~.util.TrackingStats` of one estimate against the target."""

    rmse_w: float | None
    within_10pct_fraction: float | None
    mean_error_w: float | None
    mean_w: float | None
    mean_target_w: float | None
    n: int


class Tracking(TrackingSummary):
    """Tracking of the displayed estimate (the quantity the subject controls) after ``from_s_into_active``."""

    estimate: str
    from_s_into_active: float


class SecondaryPassive(_Block):
    estimate_visible: bool
    offset_w: float | None
    thesis_estimate_mean_w: float | None
    corrected_mean_w: float | None
    n: int
    note: str


class BiasRange(_Block):
    at_w: float | None
    power_spread_evenly: float
    power_in_one_segment: float
    note: str


class WorkRateResults(ProtocolResults):
    """What every work-rate protocol reports: the maximum it used, the estimate shown, the calibration."""

    max_work_rate_w: float | None
    max_work_rate_source: str
    feedback_estimate: str
    sample_rate_hz: float
    calibration_error: str | None = omitted_if_none()
    passive_model: PassiveModelSummary | None = omitted_if_none()
    passive_calibration: dict[str, Any] | None = omitted_if_none()
    cross_validation: dict[str, Any] | None = omitted_if_none()
    recalibration: dict[str, Any] | None = omitted_if_none()
    stored_models_compared: list[str] | None = omitted_if_none()
    patient_updates: dict[str, Any] | None = omitted_if_none()
    #: the comparison with the simulator's truth (simulated station only; absent on a real one)
    sim_truth: dict[str, Any] | None = omitted_if_none(alias=SIM_TRUTH_KEY)


def common_fields(
    record: RunRecord, params: LokomatWalkParams, max_w: float | None, source: str, rc: RecordedCalibration
) -> dict[str, Any]:
    """The fields of :class:`WorkRateResults` but the truth and the patient updates (the VO2 protocols'
    calibration block too: their plant contains this inner loop)."""
    direct = is_direct(record)
    out: dict[str, Any] = {
        "max_work_rate_w": rounded(max_w, 2),
        "max_work_rate_source": source,
        "feedback_estimate": params.feedback_estimate if not direct else "station",
        "sample_rate_hz": sample_rate_of(record),
        "partial": not record.completed,
    }
    if rc.error:
        out["calibration_error"] = rc.error
    own_label = f"{record.protocol} #{record.session_id} (this session)"
    out.update(calibration_results(rc.calibration, direct, record.patient, own_label, rc.validation))
    return out


def passive_model_update(record: RunRecord, rc: RecordedCalibration) -> dict[str, Any]:
    """``patient_updates["models"]``: this session's passive model on the patient record (thesis 4.5)."""
    if rc.calibration is None:
        return {}
    return {
        PATIENT_MODEL_KEY: patient_record_update(
            record.patient, rc.calibration, record.protocol, record.session_id
        )
    }


def bias_range(rc: RecordedCalibration, level_w: float) -> BiasRange | None:
    """Expected noise-rectification bias of the thesis's estimate at ``level_w`` (eqs. 4.33-4.41)."""
    if rc.calibration is None:
        return None
    lo, hi = display_bias_range_w(level_w, rc.calibration.segment_residual_sd_w)
    return BiasRange(
        at_w=rounded(level_w, 2),
        power_spread_evenly=round(lo, 3),
        power_in_one_segment=round(hi, 3),
        note="expected noise-rectification bias of the thesis's estimate (eqs. 4.33-4.41)",
    )


def active_estimate_block(
    rc: RecordedCalibration, active: Any, secondary: Any, active_s: float, secondary_s: float
) -> dict[str, Any] | None:
    """The signed active estimate's means (``RunningMean`` of the active phase after settling and of the secondary
    passive phase) with their 95 % CI from the calibration (docs/work_rate.md eqs. WR.12-WR.13); ``None`` when the
    calibration has no phase model or the record no active column."""
    cal = rc.calibration.active if rc.calibration is not None else None
    if cal is None or active.mean is None or not math.isfinite(active.mean):
        return None
    sec_ok = secondary.mean is not None and math.isfinite(secondary.mean)
    return {
        "active_mean_w": rounded(active.mean, 2),
        "active_ci95_w": rounded(cal.mean_ci_w(active_s), 2),
        "secondary_passive_mean_w": rounded(secondary.mean, 2) if sec_ok else None,
        "secondary_passive_ci95_w": rounded(cal.mean_ci_w(secondary_s), 2) if sec_ok else None,
        "live_sd_w": rounded(cal.sd_w, 2),
        "note": "signed, gait-phase-resolved estimate (docs/work_rate.md eq. WR.7); +-CI: calibration noise and "
        "offset, not the bias bound of the docs' table",
    }


def is_direct(record: RunRecord) -> bool:
    """The station estimated the work rate itself (no orthosis stream): nothing was calibrated."""
    return ORTHOSIS_STREAM not in record.streams and DIRECT_STREAM in record.streams


def sample_rate_of(record: RunRecord) -> float:
    """The rate of the stream the estimates come from (the rate the run was created with)."""
    for name in (ORTHOSIS_STREAM, DIRECT_STREAM):
        s = record.streams.get(name)
        if s is not None and s.channels:
            return float(s.channels[0].rate_hz)
    return 5.0


# ------------------------------------------------------------------------------------------------ replay


@dataclass(frozen=True, slots=True)
class EstimateRow:
    """One recorded estimate, with the phase that ran at its tick (``kind``/``role`` as planned)."""

    t_s: float
    target_w: float
    estimate_w: float
    corrected_w: float
    displayed_w: float
    #: the simulated subject's true active work rate at this row (NaN: none; None: a real station)
    truth_w: float | None
    phase: str
    kind: str
    role: str | None
    #: time into the phase of the tick that computed it (what the run compared its settling times with)
    elapsed_s: float
    #: the signed active estimate (docs/work_rate.md eq. WR.7) and its sd; NaN in a record made before it existed
    active_w: float = math.nan
    active_sd_w: float = math.nan


def estimate_rows(record: RunRecord) -> Iterator[EstimateRow]:
    """The estimate rows in recorded order, each with its phase (see the module docstring)."""
    if not record.has(WORK_RATE_RECORD):
        return
    s = record.stream(WORK_RATE_RECORD)
    names = set(s.names)
    tick = s.column("tick_t_s") if "tick_t_s" in names else s.t_s
    truth = None
    if record.has(SIM_TRUTH_STREAM) and len(record.stream(SIM_TRUTH_STREAM)) == len(s):
        truth = record.stream(SIM_TRUTH_STREAM).column(SIM_TRUTH_CHANNEL).tolist()
    plan = {str(p["name"]): p for p in record.plan}
    phases = record.phases
    cols = [s.column(c).tolist() for c in ("target_w", "estimate_w", "corrected_w", "displayed_w")]
    nan = [math.nan] * len(s)
    act = s.column("active_w").tolist() if "active_w" in names else nan
    act_sd = s.column("active_sd_w").tolist() if "active_sd_w" in names else nan
    t_list, tick_list = s.t_s.tolist(), tick.tolist()
    j = 0
    for i, tk in enumerate(tick_list):
        while j < len(phases) and _ended_before(phases[j], tk):
            j += 1
        if j >= len(phases) or tk < phases[j].t_start_s:
            continue  # not inside a phase that ran (cannot happen for rows the run recorded)
        ph = phases[j]
        p = plan.get(ph.name, {})
        yield EstimateRow(
            t_list[i],
            cols[0][i],
            cols[1][i],
            cols[2][i],
            cols[3][i],
            truth[i] if truth is not None else None,
            ph.name,
            str(p.get("kind", "work")),
            p.get("role"),
            tk - ph.t_start_s,
            act[i],
            act_sd[i],
        )


def _ended_before(ph: PhaseRecord, tick_s: float) -> bool:
    """The phase ended at or before this tick (a phase ends at the start of its end tick)."""
    return ph.t_end_s is not None and ph.t_end_s <= tick_s

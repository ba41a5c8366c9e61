"""The passive calibration of a work-rate session in its results, read from the record.

Thesis 4.3.5-4.3.8: the primary passive phase fits the passive force model (first half fits, second validates;
Table 4.3's structures), which the estimator of eqs. 4.9-4.41 subtracts.  Table 4.2: models of earlier sessions
(stored on the patient record, :mod:`.passive_model_history`) are fitted to this session's validation half; a
model that fits much worse recommends a new calibration before every active test (4.4.2, 4.5).

The run records the calibration it used as the data of its ``setting`` event (``calibration``: the whole
``PassiveCalibration.to_dict()``; ``samples``: the first and last orthosis sample time it was fitted on and
their number), so :func:`recorded_calibration` gives ``compute(record)`` the same model bit for bit (floats go
through JSON exactly) and the same validation samples (the record's ``orthosis`` rows in that span).  A fit
that raised is in the runner's ``design`` event (its error), one that could not be used in a ``calibration``
event.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from backend.domain.analysis.passive_force_model import PassiveCalibration, validation_half
from backend.domain.analysis.work_rate import LEGS, ORTHOSIS_STREAM
from backend.domain.protocols.passive_model_history import cross_validation, entry_label, stored_entries
from backend.domain.protocols.util import rounded
from backend.domain.runner.record import RunRecord

#: the channels the passive model is fitted on (as ``samples_to_arrays`` collects them)
ORTHOSIS_CHANNELS = tuple(
    c for leg in LEGS for c in (leg.hip_angle, leg.knee_angle, leg.hip_force, leg.knee_force)
)

ValidationData = Callable[[], Mapping[str, Any]]
#: the ``ctx.design`` step of the fit (``work_rate_walk.WalkingLoop``)
CALIBRATION_DESIGN = "passive_calibration"


def calibration_results(
    cal: PassiveCalibration | None,
    direct: bool,
    patient: Mapping[str, Any],
    own_label: str,
    validation: ValidationData | None,
) -> dict[str, Any]:
    """``passive_model``, ``passive_calibration`` (Table 4.3), ``cross_validation`` (Table 4.2),
    ``recalibration`` and ``stored_models_compared``; for a station that estimates the work rate itself
    (``direct``) a ``passive_model`` of type ``station``; nothing without a calibration."""
    out: dict[str, Any] = {}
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
        entries = stored_entries(patient)
        try:
            if validation is None:
                raise ValueError("the samples the passive model was fitted on are not in the record")
            cv = cross_validation(entries, cal, validation(), own_label)
            out["cross_validation"] = cv
            out["recalibration"] = cv["recommendation"]
        except ValueError as exc:
            out["cross_validation"] = {"error": str(exc)}
        out["stored_models_compared"] = [entry_label(e) for e in entries]
    elif direct:
        out["passive_model"] = {"type": "station", "order": None, "fit_pct": None}
    return out


@dataclass(frozen=True)
class RecordedCalibration:
    """What the record says about the session's passive calibration."""

    calibration: PassiveCalibration | None
    error: str | None
    validation: ValidationData | None


def recorded_calibration(record: RunRecord) -> RecordedCalibration:
    """The calibration the run used (its ``setting`` event), the reason it failed (its ``calibration`` event),
    and the validation half of the orthosis samples it was fitted on."""
    cal: PassiveCalibration | None = None
    validation: ValidationData | None = None
    span: Mapping[str, Any] | None = None
    for e in record.events_of("setting"):
        if "calibration" in e.data:
            cal = PassiveCalibration.from_dict(e.data["calibration"])
            span = e.data.get("samples")
    errors = [str(e.data["error"]) for e in record.events_of("calibration") if "error" in e.data]
    # a fit that raised: the runner faulted the session and its ``design`` event carries the error
    errors += [
        str(e.data.get("error"))
        for e in record.events_of("design")
        if e.data.get("name") == CALIBRATION_DESIGN and not e.data.get("ok", True)
    ]
    if cal is not None and span is not None and record.has(ORTHOSIS_STREAM):
        validation = _validation_of(record, float(span["t_first_s"]), float(span["t_last_s"]), int(span["n"]))
    return RecordedCalibration(cal, errors[0] if errors else None, validation)


def _validation_of(record: RunRecord, t_first: float, t_last: float, n: int) -> ValidationData:
    def validation() -> Mapping[str, Any]:
        s = record.stream(ORTHOSIS_STREAM)
        i0 = int(np.searchsorted(s.t_s, t_first, side="left"))
        i1 = int(np.searchsorted(s.t_s, t_last, side="right"))
        if i1 - i0 != n:
            raise ValueError(
                f"the record holds {i1 - i0} orthosis samples where the passive model was fitted on {n}"
            )
        t = s.t_s[i0:i1]
        names = set(s.names)
        values = {
            c: (s.column(c)[i0:i1] if c in names else np.full(len(t), np.nan)) for c in ORTHOSIS_CHANNELS
        }
        return validation_half(t, values)[1]

    return validation

"""Results models of the VO2 protocols and the analysis helpers they share (thesis 5.3.6, 5.4.4).

The models keep the JSON of the results as the runs gave them before the port (issue 12): a block that is not
computed (no calibration on a station that estimates the work rate itself, no model when the identification
failed, ...) is left out of the JSON as it was (``OMIT_IF_NONE``), and the simulator's truth is the ``sim_truth``
block (it used to be ``simulator_truth``), ``null`` on a real station.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Sequence

from pydantic import SerializerFunctionWrapHandler, model_serializer

from backend.domain.analysis.step_response_fit import fitted_rise_time
from backend.domain.design.arx import ArxModel
from backend.domain.protocols.base import ProtocolResults
from backend.domain.protocols.vo2_design import model_is_stable, model_static_gain, model_time_constant_s
from backend.domain.protocols.util import rounded


class Vo2Results(ProtocolResults):
    """What both VO2 protocols report: the inner loop (calibration, tracking) and the VO2 measurement."""

    max_work_rate_w: float | None
    max_work_rate_source: str
    feedback_estimate: str
    sample_rate_hz: float
    calibration_error: str | None = None
    passive_model: dict[str, Any] | None = None
    passive_calibration: dict[str, Any] | None = None
    cross_validation: dict[str, Any] | None = None
    recalibration: Any = None
    stored_models_compared: list[str] | None = None
    averaging_period_s: float
    rest_vo2_ml_min: float | None
    passive_vo2_ml_min: float | None
    inner_loop_tracking: dict[str, Any]
    breaths: int
    suspender: dict[str, Any]
    patient_updates: dict[str, Any] | None = None

    #: fields left out of the JSON when ``None`` (the results before the port had no such key then)
    OMIT_IF_NONE: ClassVar[frozenset[str]] = frozenset({
        "calibration_error", "passive_model", "passive_calibration", "cross_validation", "recalibration",
        "stored_models_compared", "patient_updates"})

    @model_serializer(mode="wrap")
    def _omit_absent(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        out: dict[str, Any] = handler(self)
        return {k: v for k, v in out.items() if not (v is None and k in self.OMIT_IF_NONE)}


class Vo2IdentificationResults(Vo2Results):
    prbs: dict[str, Any] | None = None
    data: dict[str, Any] | None = None
    identification_error: str | None = None
    models: list[dict[str, Any]] | None = None
    order_table: dict[str, float | None] | None = None
    selected: dict[str, Any] | None = None
    choice_rule: str | None = None
    operating_point: dict[str, float] | None = None
    split_index: int | None = None
    #: the model the controller is designed on (issue 15): output error, with its gain and time constant and
    #: their 95 % intervals (design/unbiased.py); ``selected`` stays Table 5.2's least-squares ARX choice
    design_model: dict[str, Any] | None = None
    oe_order_table: dict[str, float | None] | None = None
    #: LS, OE, BJ, ARMAX, SRIV, RIV of the design model's orders on the same data, with their intervals
    estimators: list[dict[str, Any]] | None = None

    OMIT_IF_NONE: ClassVar[frozenset[str]] = Vo2Results.OMIT_IF_NONE | {
        "identification_error", "models", "order_table", "selected", "choice_rule", "operating_point",
        "split_index", "design_model", "oe_order_table", "estimators"}


class Vo2ControlResults(Vo2Results):
    controller: dict[str, Any] | None = None
    vector_margin: float | None = None
    design: dict[str, Any] | None = None
    design_model: dict[str, Any] | None = None
    design_notes: list[str] | None = None
    arming: dict[str, Any] | None = None
    reference: dict[str, Any] | None = None
    tracking: dict[str, Any] | None = None
    saturation: dict[str, Any] | None = None
    rise_time_s: dict[str, Any] | None = None
    windows: dict[str, list[Any]] | None = None
    cross_subject_check: list[dict[str, Any]] | None = None

    OMIT_IF_NONE: ClassVar[frozenset[str]] = Vo2Results.OMIT_IF_NONE | {
        "controller", "vector_margin", "design", "design_model", "design_notes", "arming", "reference", "tracking",
        "saturation", "rise_time_s", "windows", "cross_subject_check"}


# ---------------------------------------------------------------------------------------------- identification


def fill_gaps(ys: Sequence[float | None], max_gap: int = 2) -> tuple[list[float] | None, int]:
    """Linear interpolation over runs of at most ``max_gap`` missing samples; None if a longer run (or the ends)."""
    n_missing = sum(1 for y in ys if y is None)
    if n_missing == 0:
        return [float(y) for y in ys if y is not None], 0
    out = list(ys)
    i = 0
    while i < len(out):
        if out[i] is not None:
            i += 1
            continue
        j = i
        while j < len(out) and out[j] is None:
            j += 1
        a, b = (out[i - 1] if i > 0 else None), (out[j] if j < len(out) else None)
        if a is None or b is None or j - i > max_gap:
            return None, n_missing
        for m in range(i, j):
            out[m] = a + (b - a) * (m - i + 1) / (j - i + 1)
        i = j
    return [float(y) for y in out if y is not None], n_missing


def model_row(m: ArxModel) -> dict[str, Any]:
    return {"na": m.na, "nb1": m.nb1, "k": m.k, "name": m.name, "fit_pct": rounded(m.fit_pct, 2),
            "A": [round(x, 6) for x in m.A], "B": [round(x, 6) for x in m.B]}


def selected_row(m: ArxModel, ts: float) -> dict[str, Any]:
    g = model_static_gain(m.A, m.B)
    tau = model_time_constant_s(m.A, ts)
    return {
        "A": [round(x, 6) for x in m.A], "B": [round(x, 6) for x in m.B], "k": m.k, "na": m.na, "nb1": m.nb1,
        "name": m.name, "fit_pct": rounded(m.fit_pct, 2), "stable": model_is_stable(m.A),
        "static_gain_ml_min_per_w": rounded(g, 4) if math.isfinite(g) else None,
        "time_constant_s": rounded(tau, 1),
        "rise_time_10_90_s": rounded(math.log(9.0) * tau, 1) if tau else None,
    }


# ---------------------------------------------------------------------------------------------- control


def rise_times(rows: list[dict[str, Any]], ts: float, designed_s: float, fit: bool = True) -> dict[str, Any]:
    """10-90 % rise time of the measured and of the ideal VO2 after the reference steps of the active phase,
    from the ensemble average of the normalised step responses (thesis 5.4.4: "the ideal response has a rise
    time of 200 s").  Each response is normalised from the mean of the (up to) three samples before its step
    to the new reference, so a level not quite reached before the step does not bias the next one.  ``fit``: also
    the fitted step response's reading (``measured_fit``, ``fit``; a least-squares fit, about 20 ms), for a caller
    that uses it."""
    pre = [r for r in rows if r["phase"] == "armed"][-3:]  # before the first step (arming ref -> low level)
    act = pre + [r for r in rows if r["phase"] == "active"]
    steps = [i for i in range(max(1, len(pre)), len(act))
             if abs(act[i]["reference_ml_min"] - act[i - 1]["reference_ml_min"]) > 1e-6]
    meas, ideal = [], []
    for n, i in enumerate(steps):
        end = steps[n + 1] if n + 1 < len(steps) else len(act)
        r1 = act[i]["reference_ml_min"]
        before = [x["vo2_ml_min"] for x in act[max(0, i - 3): i] if x["vo2_ml_min"] is not None]
        if not before:
            continue
        y_pre = sum(before) / len(before)
        i_pre = act[i - 1]["ideal_ml_min"]
        if abs(r1 - y_pre) < 1e-6 or abs(r1 - i_pre) < 1e-6:
            continue
        seg = act[i - 1: end]  # from the last sample before the step
        meas.append([None if x["vo2_ml_min"] is None else (x["vo2_ml_min"] - y_pre) / (r1 - y_pre) for x in seg])
        ideal.append([(x["ideal_ml_min"] - i_pre) / (r1 - i_pre) for x in seg])
    if not meas:
        return {"measured": None, "ideal": None, "designed": designed_s, "n_steps": 0}
    # a step cut short by the end of the phase would shorten the ensemble: leave it out
    longest = max(len(m) for m in meas)
    keep = [j for j, m in enumerate(meas) if len(m) >= 0.8 * longest]
    meas, ideal = [meas[j] for j in keep], [ideal[j] for j in keep]
    n_len = min(len(m) for m in meas)
    avg_m = [_mean([m[j] for m in meas]) for j in range(n_len)]
    avg_i = [_mean([m[j] for m in ideal]) for j in range(n_len)]
    fitted = fitted_rise_time(avg_m, ts) if fit else None
    return {
        "measured": _rise(avg_m, ts), "ideal": _rise(avg_i, ts), "designed": designed_s, "n_steps": len(meas),
        "window_s": (n_len - 1) * ts,
        "measured_fit": None if fitted is None else fitted["rise_s"], "fit": fitted,
        "note": "measured: the first 10 % and 90 % crossings of the ensemble-averaged normalised step responses, "
        "linear interpolation between the 20 s samples (biased early on noisy data); measured_fit: the 10-90 % "
        "rise of a second-order-plus-dead-time step response fitted to the same average "
        "(analysis/step_response_fit.py)",
    }


def _mean(xs: Sequence[float | None]) -> float | None:
    v = [x for x in xs if x is not None]
    return sum(v) / len(v) if v else None


def _rise(z: list[float | None], ts: float) -> float | None:
    """Time from the first reaching of 10 % to the first reaching of 90 % (linear interpolation)."""

    def cross(level: float) -> float | None:
        for j, v in enumerate(z):
            if v is None or v < level:
                continue
            a = z[j - 1] if j > 0 else None
            if a is None or a >= level:
                return j * ts
            return (j - 1 + (level - a) / (v - a)) * ts
        return None

    t10, t90 = cross(0.1), cross(0.9)
    return None if t10 is None or t90 is None else round(t90 - t10, 1)

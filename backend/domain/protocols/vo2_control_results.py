"""The results of a recorded ``vo2_control`` session (a pure function of the record, issue 12).

Read from the record: the model and the controller the run used (its ``controller_design`` event, the design as
``RSTDesign.to_dict`` with the model's polynomials), the reference at arming and the square wave's levels (its
``arming`` event), the 20 s windows with the controller's reference, ideal response and output (``vo2_loop``),
the phases, the parameters and the patient record as they were at the start, and on a simulator its truth.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from backend.domain.design.rst_design import RSTDesign
from backend.domain.protocols.vo2_control import ARMING_EVENT, DESIGN_EVENT, Vo2Control
from backend.domain.protocols.vo2_design import VO2_MODEL_KEY, closed_loop_check, cross_subject_check, \
    model_static_gain, thesis_model
from backend.domain.protocols.vo2_loop import gas_truth, recorded_windows, vo2_common_results
from backend.domain.protocols.vo2_params import Vo2ControlParams, resolve_max_work_rate
from backend.domain.protocols.vo2_reference_models import REFERENCE_MODELS
from backend.domain.protocols.vo2_results import rise_times
from backend.domain.protocols.work_rate_calibration import recorded_calibration
from backend.domain.protocols.util import rounded
from backend.domain.protocols.work_rate_results import common_fields, truth_note
from backend.domain.runner.record import RunRecord

_MODEL_KEYS = ("A", "B", "k", "source", "fit_pct", "name", "session_id", "units", "work_rate_range_w", "method",
               "estimator", "gain_ci", "time_constant_s", "time_constant_ci_s", "confidence_level")
_WINDOW_KEYS = ("t_s", "vo2_ml_min", "reference_ml_min", "ideal_ml_min", "target_w", "v_w", "mean_estimate_w",
                "phase")


def design_from_event(data: Mapping[str, Any]) -> RSTDesign:
    """The :class:`RSTDesign` the run used, rebuilt from its ``controller_design`` event."""
    d = data["design"]
    pf = d.get("prefilter")
    return RSTDesign(
        A=tuple(data["A"]), B=tuple(data["B"]), delay=int(d["delay"]), sample_time_s=float(d["sample_time_s"]),
        R=tuple(d["R"]), S=tuple(d["S"]), T=tuple(d["T"]), Am=tuple(d["Am"]), Ao=tuple(d["Ao"]), Ro=tuple(d["Ro"]),
        B_plus=tuple(d["B_plus"]), B_minus=tuple(d["B_minus"]), lam=float(d["lambda"]), integral=bool(d["integral"]),
        vector_margin=float(d["vector_margin"]), vector_margin_omega_rad_s=float(d["vector_margin_omega_rad_s"]),
        closed_loop_poles=tuple(complex(p["re"], p["im"]) for p in d["closed_loop_poles"]), nyquist=d["nyquist"],
        prefilter_num=tuple(pf["num"]) if pf else None, prefilter_den=tuple(pf["den"]) if pf else None,
        rise_time_report=d.get("rise_time", {}),
    )


def cross_models(model: Mapping[str, Any], patient: Mapping[str, Any],
                 params: Vo2ControlParams) -> list[tuple[str, Mapping[str, Any]]]:
    """The models of the cross-subject check (thesis 5.4.3): the design model, eq. 5.2, the patient's own,
    the reference identifications and the ones given in the parameters."""
    models: list[tuple[str, Mapping[str, Any]]] = [("design model", model)]
    models.append(("thesis eq. 5.2", thesis_model(patient.get("body_mass_kg"))))
    stored = (patient.get("models") or {}).get(VO2_MODEL_KEY)
    if isinstance(stored, Mapping) and not str(model.get("source", "")).startswith("patient"):
        models.append(("patient's identified model", stored))
    for label, m in REFERENCE_MODELS.items():
        models.append((f"{label} (reference identification)", m))
    for cm in params.cross_check_models:
        models.append((cm.label, cm.model_dump()))
    return models


def control_results(record: RunRecord) -> dict[str, Any]:
    p = Vo2ControlParams.model_validate(record.params)
    m, src = resolve_max_work_rate(Vo2Control.id, p, record.patient)
    # the calibration block as the work-rate tests report it (the control stores nothing on the patient)
    out: dict[str, Any] = {**common_fields(record, p, m, src, recorded_calibration(record)),
                           **vo2_common_results(record, p)}
    ev = record.events_of(DESIGN_EVENT)
    if not ev:
        return out  # the session ended before the controller was armed
    data = ev[0].data
    d = design_from_event(data)
    model = data["model"]
    gain = model_static_gain(d.A, d.B)
    u_max = p.max_target_fraction * m
    arm = record.events_of(ARMING_EVENT)
    y_base = float(arm[0].data["arming_reference_ml_min"]) if arm else None
    levels = [float(x) for x in arm[0].data["levels_ml_min"]] if arm else None
    armed = record.phase("armed")
    out["controller"] = {"R": list(d.R), "S": list(d.S), "T": list(d.T), "Ao": list(d.Ao), "Am": list(d.Am),
                         "Ro": list(d.Ro), "anti_windup": p.anti_windup, "prefilter": p.prefilter,
                         "limits_w": [0.0, round(u_max, 3)]}
    out["vector_margin"] = round(d.vector_margin, 4)
    out["design"] = d.to_dict()
    out["design_model"] = {k: v for k, v in model.items() if k in _MODEL_KEYS}
    out["design_model"]["static_gain_ml_min_per_w"] = rounded(gain, 4)
    out["design_notes"] = list(data["notes"])
    out["arming"] = {"vector_margin": round(d.vector_margin, 4), "min_vector_margin": p.min_vector_margin,
                     "override_reason": p.vector_margin_override_reason,
                     "armed_at_s": rounded(armed.t_start_s if armed else None, 2),
                     "reference_ml_min": rounded(y_base, 1), "arming_reference": p.arming_reference,
                     "uncertainty": model.get("uncertainty_check"),
                     "robustness_override_reason": p.robustness_override_reason}
    out["reference"] = {"levels_ml_min": [round(x, 1) for x in levels] if levels else None,
                        "levels_work_rate_w": [round(p.reference_low_fraction * m, 2),
                                               round(p.reference_high_fraction * m, 2)],
                        "square_period_s": p.square_period_s}
    rows = [r for r in recorded_windows(record) if r["phase"] in ("armed", "active")]
    act = [r for r in rows if r["phase"] == "active" and r["vo2_ml_min"] is not None]
    if act:
        y = np.array([r["vo2_ml_min"] for r in act])
        rr = np.array([r["reference_ml_min"] for r in act])
        yi = np.array([r["ideal_ml_min"] for r in act])
        out["tracking"] = {"rmse_ml_min": round(float(np.sqrt(np.mean((y - rr) ** 2))), 2),
                           "rmse_vs_ideal_ml_min": round(float(np.sqrt(np.mean((y - yi) ** 2))), 2),
                           "mean_error_ml_min": round(float(np.mean(y - rr)), 2), "n": len(act)}
    else:
        out["tracking"] = {"rmse_ml_min": None, "rmse_vs_ideal_ml_min": None, "n": 0}
    sat = [r for r in rows if r["phase"] == "active" and r["vo2_ml_min"] is not None]
    n_sat = sum(1 for r in sat if abs(r["v_w"] - r["target_w"]) > 1e-9)
    out["saturation"] = {"fraction_of_active_periods": round(n_sat / len(sat), 3) if sat else None,
                         "limits_w": [0.0, round(u_max, 3)]}
    designed = p.prefilter_rise_time_s if p.prefilter else p.am_rise_time_s
    out["rise_time_s"] = rise_times(rows, p.averaging_period_s, designed)
    out["windows"] = {k: [rounded(r.get(k), 3) if not isinstance(r.get(k), str) else r.get(k) for r in rows]
                      for k in _WINDOW_KEYS}
    out["cross_subject_check"] = cross_subject_check(d, cross_models(model, record.patient, p))
    if record.sim_truth is not None:
        out["sim_truth"] = control_truth(record.sim_truth, d, p.averaging_period_s)
    return out


def control_truth(sim_truth: Mapping[str, Any], d: RSTDesign, T: float) -> dict[str, Any]:
    """The simulated subject's nominal plant (first order with its gain and tau2 at Ts, no phase I, no delay):
    a check of stability on the truth, next to the identified models."""
    truth = gas_truth(sim_truth)
    st: dict[str, Any] = {"note": truth_note(), **truth}
    if "vo2_gain_ml_min_per_w" in truth and "tau2_s" in truth:
        a = math.exp(-T / float(truth["tau2_s"]))
        b = round(float(truth["vo2_gain_ml_min_per_w"]) * (1 - a), 5)
        plant: dict[str, Any] = {"A": [1.0, -round(a, 5)], "B": [b], "k": 1,
                                 "note": "reference -> VO2 needs the inner-loop gain too; this is per true W"}
        plant.update(closed_loop_check(d, plant["A"], plant["B"], 1))
        st["nominal_plant"] = plant
    return st

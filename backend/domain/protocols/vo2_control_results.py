"""The results of a recorded ``vo2_control`` session (a pure function of the record, issue 12).

Read from the record: the model and the controller the run used (its ``controller_design`` event, the design as
``RSTDesign.to_dict`` with the model's polynomials), the reference at arming and the square wave's levels (its
``arming`` event), the 20 s windows with the controller's reference, ideal response and output (``vo2_loop``),
the phases, the parameters and the patient record as they were at the start, and on a simulator its truth.

When the design model has a measured disturbance (the excess CO2 output of a hyperventilating subject, issue 15:
``design_model.continuous.measured_disturbance`` with ``used``), the rise time is also given with the
episodes' estimated effect taken out (``rise_time_s.disturbance_corrected``, :func:`disturbance_corrected_rise`).
The raw figure stays.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.signal import lfilter

from backend.domain.analysis.vo2_averaging import average_breaths
from backend.domain.control.rst import RSTController
from backend.domain.design import polynomials as qp
from backend.domain.design.rst_design import RSTDesign
from backend.domain.design.vo2_kinetics_fit import PARAM_NAMES, breath_midpoints, excess_gas_exchange, \
    lowpass_irregular, model_output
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
    try:
        corrected = disturbance_corrected_rise(record, rows, d, model, p, u_max, designed)
    except (ValueError, ArithmeticError, KeyError, TypeError, np.linalg.LinAlgError) as exc:
        # a secondary figure: its failure must not cost the session's results
        corrected = {"measured": None, "error": f"{type(exc).__name__}: {exc}"[:300]}
    if corrected is not None:  # only with a measured disturbance in the model: the other results stay as they were
        out["rise_time_s"]["disturbance_corrected"] = corrected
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


# ---------------------------------------------------------------------------------------------- measured disturbance

#: breaths before the armed phase used to start the disturbance filters (they start at 0; the lags are <= 120 s)
_LEAD_S = 240.0


def output_sensitivity(d: RSTDesign, x: Sequence[float]) -> np.ndarray:
    """``S_yp(q^-1) x``: the closed loop's response at the output to a disturbance ``x`` added at the output,
    zero state before ``x[0]``.

    The plant is ``A y = q^-k B u + A x`` and the controller ``R u = T r - S y`` (this project's notation,
    ``rst_design``: R acts on u, S on y), so ``y = (q^-k B T / P) r + (A R / P) x`` with ``P = A R + q^-k B S``:
    ``S_yp = A R / (A R + q^-k B S)``, the output sensitivity function (Landau & Zito 2006, Digital Control
    Systems, who write it ``A S / (A S + q^-d B R)``: their R and S are swapped; here the thesis's eq. 2.19).
    Linear: it ignores the saturation of the work rate."""
    a, b, r, s = (qp.as_poly(v) for v in (d.A, d.B, d.R, d.S))
    num = qp.pmul(a, r)
    den = qp.padd(num, qp.pmul(qp.delay(b, d.delay), s))
    return np.asarray(lfilter(num, den, np.asarray(x, dtype=float)))


def episode_vo2(t_s: np.ndarray, vo2: np.ndarray, vco2: np.ndarray, ve: np.ndarray, disturbance: Mapping[str, Any],
                theta: Mapping[str, float], switch_t_s: np.ndarray, levels: np.ndarray) -> tuple[np.ndarray,
                                                                                                   np.ndarray, float]:
    """The VO2 of the hyperventilation episodes at each breath, estimated from the gas exchange with the model
    the identification fitted (``vo2_kinetics_fit.fit_vo2_kinetics`` with ``co2_rer``): ``d = g x`` with
    ``tau_z x' = ExCO2 - R (lag_c(m) - m) - x``.

    - ``ExCO2 = VCO2 - R VO2`` less its median (``excess_gas_exchange``: Issekutz & Rodahl 1961), ``R`` the
      median RER of this record's breaths that VE does not flag: the regressor is defined on each record as the
      identification defined it on its own.
    - ``R (lag_c(m) - m)``: the metabolic part of ExCO2 in a work-rate transient (the CO2 stores make VCO2 lag
      VO2), ``m`` the kinetics model (``theta``) driven by the work rate the controller asked for
      (``levels[j]`` from ``switch_t_s[j]``, 0 before), ``lag_c`` its first-order lag ``tau_co2_lag_s``.
    - ``g`` (``gain_ml_min_per_ml_min``), ``tau_z_s`` and ``tau_co2_lag_s``: the patient's identified values.

    Every breath is kept: Lamarra's outlier rule (which the fit applies) flags an episode's first breaths, the
    very ones needed here.  Returns ``(t, d, R)``: the breath times kept, the episodes' VO2 there (ml/min) and
    the RER used."""
    keep = np.isfinite(vo2) & np.isfinite(vco2) & np.isfinite(ve)
    t, y, c, v = t_s[keep], vo2[keep], vco2[keep], ve[keep]
    ex = excess_gas_exchange(t, y, c, v, switch_t_s, levels, float(t[0]) if t.size else 0.0, kinds=("exco2",))
    assert ex is not None  # the exco2 regressor needs no detection
    z, info = ex[0][:, 0], ex[1]
    rer = float(info["rer_outside_episodes"])
    mid = breath_midpoints(t)
    th = [float(theta.get(n, 0.0)) for n in PARAM_NAMES]
    th[0] = th[6] = 0.0  # baseline and initial-condition term: only the work-rate response enters
    m = model_output(th, mid, switch_t_s, np.diff(np.r_[0.0, levels]), float(mid[0]) if mid.size else 0.0)
    tau_c = disturbance.get("tau_co2_lag_s")
    if tau_c:
        z = z - rer * (lowpass_irregular(mid, m - m[0], float(tau_c)) - (m - m[0]))
    g = float((disturbance.get("gain_ml_min_per_ml_min") or [0.0])[0])
    x = lowpass_irregular(mid, z, float(disturbance["tau_z_s"]))
    return t, g * x, rer


def window_means(t_s: np.ndarray, x: np.ndarray, window_end_s: Sequence[float], ts: float) -> list[float]:
    """The time-weighted mean over ``[t_end - ts, t_end)`` of ``x`` held from each breath to the next (the
    averaging of the VO2 windows, thesis Fig. 5.2, ``vo2_averaging.average_breaths``); 0 where no breath."""
    out = []
    for te in window_end_s:
        _, val, _ = average_breaths(t_s, x, period_s=ts, t0_s=te - ts, t_end_s=te + 1e-9)
        out.append(float(val[0]) if val.size and math.isfinite(val[0]) else 0.0)
    return out


def loop_disturbance_effect(d: RSTDesign, rows: Sequence[Mapping[str, Any]], d_windows: Sequence[float],
                            u_limits_w: tuple[float, float], anti_windup: bool = True,
                            prefilter: bool = False) -> np.ndarray:
    """The disturbance's effect on the output of the nominal loop, through the controller's saturation: the
    design model (``A y = q^-k B u``) under the run's RST controller (its limits, anti-windup and pre-filter,
    ``RSTController``) fed the windows' references, once with ``d_windows`` added at the output and once without;
    the difference of the two outputs.  While the work rate stays inside ``u_limits_w`` the loop is linear and
    this is ``S_yp(q) d`` exactly (:func:`output_sensitivity`).  An episode as large as the reference step
    drives the work rate to its 0 W limit, and there the linear ``S_yp`` overstates the loop's reaction.
    ``rows``: the windows from the first with the loop closed (the armed phase's first); a window without a
    measurement leaves the controller's output held, as the run did."""
    a = [float(x) for x in d.A]
    b = qp.delay(qp.as_poly(d.B), d.delay).tolist()
    out = []
    for with_d in (True, False):
        ctrl = RSTController.from_design(d, output_low=u_limits_w[0], output_high=u_limits_w[1],
                                         anti_windup=anti_windup, use_prefilter=prefilter)
        ctrl.enable(0.0)
        ys: list[float] = []
        us: list[float] = []
        u = 0.0
        for k, (row, dk) in enumerate(zip(rows, d_windows)):
            y = sum(b[j] * us[k - j] for j in range(1, len(b)) if k - j >= 0)
            y -= sum(a[i] * ys[k - i] for i in range(1, len(a)) if k - i >= 0)
            ys.append(y)
            meas = y + (dk if with_d else 0.0)
            if row.get("vo2_ml_min") is not None:
                u = ctrl.step(float(row["reference_ml_min"]) - float(rows[0]["reference_ml_min"]), meas)
            us.append(u)
        out.append(np.asarray(ys) + (np.asarray(d_windows[:len(ys)], dtype=float) if with_d else 0.0))
    return out[0] - out[1]


def corrected_rows(rows: list[dict[str, Any]], d_windows: Sequence[float], d: RSTDesign,
                   u_limits_w: tuple[float, float] | None = None, anti_windup: bool = True,
                   prefilter: bool = False) -> list[dict[str, Any]]:
    """The windows with the disturbance's effect taken out of the measured VO2 of the armed and active ones (the
    loop closes at the first armed window: before it a disturbance had no loop to pass through).  The effect is
    ``S_yp(q) d`` (:func:`output_sensitivity`) without ``u_limits_w``, and :func:`loop_disturbance_effect`
    through the saturation with them.  ``rows[i]`` goes with ``d_windows[i]``; other phases are left as they
    are."""
    loop = [i for i, r in enumerate(rows) if r["phase"] in ("armed", "active")]
    dl = [d_windows[i] for i in loop]
    if not loop:
        eff = np.zeros(0)
    elif u_limits_w is None:
        eff = output_sensitivity(d, dl)
    else:
        eff = loop_disturbance_effect(d, [rows[i] for i in loop], dl, u_limits_w, anti_windup, prefilter)
    out = [dict(r) for r in rows]
    for j, i in enumerate(loop):
        if out[i]["vo2_ml_min"] is not None:
            out[i]["vo2_ml_min"] = out[i]["vo2_ml_min"] - float(eff[j])
    return out


def disturbance_corrected_rise(record: RunRecord, rows: list[dict[str, Any]], d: RSTDesign,
                               model: Mapping[str, Any], p: Vo2ControlParams, u_max_w: float,
                               designed_s: float) -> dict[str, Any] | None:
    """The 10-90 % rise time (:func:`rise_times`) of the reference response alone, when the design model has a
    measured disturbance (issue 15); ``None`` when it has none (nothing changes then).

    The loop is linear: ``y = T_yr r + S_yp d`` (:func:`output_sensitivity`), with ``d`` the VO2 the
    hyperventilation episodes add at the output.  The analyser measures ``d`` through the excess CO2 output
    (:func:`episode_vo2`, with the patient's identified gain and lags).  Its window means ``d_hat`` through
    ``S_yp`` are subtracted from the measured VO2, and the rise time is measured on what is left
    (``measured_linear``).  Linear superposition holds only while the work rate is not saturated, and the
    episodes drive it to 0 W: ``measured`` takes the effect through the saturation instead
    (:func:`loop_disturbance_effect`, the nominal loop with the run's limits, with and without ``d_hat``).  Both
    are as good as ``d_hat`` and the design model."""
    cont = model.get("continuous")
    if not isinstance(cont, Mapping):
        return None
    md = cont.get("measured_disturbance")
    if not isinstance(md, Mapping) or not md.get("used") or not record.has("breath"):
        return None
    armed = record.phase("armed")
    if armed is None:
        return None
    b = record.stream("breath")
    if not all(c in b.names for c in ("vo2_ml_min", "vco2_ml_min", "ve_l_min")):
        return None
    passive = record.phase("passive")
    t_from = max(armed.t_start_s - _LEAD_S, passive.t_start_s if passive else -math.inf)
    sel = b.t_s >= t_from
    if int(sel.sum()) < 40:
        return None
    sw = [(r["t_s"], r["target_w"]) for r in rows if r["phase"] in ("armed", "active") and r["target_w"] is not None]
    switch_t = np.array([s[0] for s in sw], dtype=float)
    levels = np.array([s[1] for s in sw], dtype=float)
    t_b, d_b, rer = episode_vo2(b.t_s[sel], b.column("vo2_ml_min")[sel], b.column("vco2_ml_min")[sel],
                                b.column("ve_l_min")[sel], md, cont.get("theta") or {}, switch_t, levels)
    ts = p.averaging_period_s
    d_w = window_means(t_b, d_b, [r["t_s"] for r in rows], ts)
    rt = rise_times(corrected_rows(rows, d_w, d, (0.0, u_max_w), p.anti_windup, p.prefilter), ts, designed_s)
    lin = rise_times(corrected_rows(rows, d_w, d), ts, designed_s, fit=False)  # its first crossings only
    loop_d = [x for r, x in zip(rows, d_w) if r["phase"] in ("armed", "active")]
    return {
        "measured": rt["measured"], "measured_linear": lin["measured"], "measured_fit": rt["measured_fit"],
        "fit": rt["fit"], "n_steps": rt["n_steps"],
        "designed": designed_s,
        "episode_vo2_max_ml_min": round(max(loop_d), 1) if loop_d else None,
        "rer": round(rer, 4), "g_ml_min_per_ml_min": md.get("gain_ml_min_per_ml_min"), "tau_z_s": md.get("tau_z_s"),
        "tau_co2_lag_s": md.get("tau_co2_lag_s"),
        "note": "10-90 % rise time of the measured VO2 less the loop's response to d_hat, the hyperventilation "
        "episodes' VO2 from the excess CO2 output with the patient's identified gain and lags (window means); "
        "'measured': that response through the controller's 0 W / maximum limits on the design model; "
        "'measured_linear': S_yp(q) d_hat, S_yp = A R / (A R + q^-k B S) the output sensitivity (no saturation); "
        "'measured_fit': 'measured' read from a fitted step response (analysis/step_response_fit.py); "
        "the raw rise_time_s.measured stays the measurement",
    }

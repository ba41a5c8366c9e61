"""``vo2_identification`` (thesis 5.3.4, 5.3.6): rest, passive walking, a PRBS reference work rate, ARX models.

Rest (baseline VO2), passive walking (the work-rate estimator's passive model), then a PRBS reference work rate
between 25 % and 50 % of the patient's maximum "such that the longest time between a change in work rate levels
was approximately equal to the expected rise time" (200 s, 5.5); ARX models of the orders of Table 5.2 fitted on
the first part and validated on the rest (eq. 2.15), one chosen by ``choose_model`` (fit minus 4 points per
parameter, which picks arx111 as the thesis did); stored on the patient.

The run records the PRBS it used (a ``prbs`` event, with its sequence) and the 20 s averages (``vo2_loop``);
:meth:`Vo2Identification.compute` fits the models from those (deterministic least squares: the same record gives
the same models, bit for bit).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from backend.domain.design.arx import identify_arx
from backend.domain.design.unbiased import unbiased_design_model
from backend.domain.design.vo2_kinetics_fit import kinetics_design_model
from backend.domain.design.prbs import PRBS, hold_lengths, prbs
from backend.domain.devices.base import StationInfo
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolRun, RunContext
from backend.domain.protocols.vo2_design import VO2_MODEL_KEY, model_static_gain, model_time_constant_s
from backend.domain.protocols.vo2_loop import gas_truth, recorded_windows, vo2_common_results
from backend.domain.protocols.vo2_params import (
    LOKOMAT_STATIONS,
    TABLE_5_2_ORDERS,
    Vo2IdentificationParams,
    resolve_max_work_rate,
)
from backend.domain.protocols.vo2_results import Vo2IdentificationResults, fill_gaps, model_row, selected_row
from backend.domain.protocols.vo2_run import Vo2RunBase, check_vo2_station, vo2_phases
from backend.domain.protocols.work_rate_calibration import recorded_calibration
from backend.domain.protocols.util import json_safe, rounded
from backend.domain.protocols.work_rate_results import common_fields, passive_model_update, truth_note
from backend.domain.runner.record import RunRecord

PRBS_EVENT = "prbs"
#: the estimator of the model stored for control (issue 15): ``"ct_kinetics"``, the continuous-time kinetics
#: fitted on the breaths (design/vo2_kinetics_fit.py), or ``"bj"``, the discrete Box-Jenkins model of the order
#: Table 5.2 chose (design/unbiased.py), which is also the fallback when the kinetics fit fails
DESIGN_MODEL_ESTIMATOR = "ct_kinetics"


def identification_prbs(p: Vo2IdentificationParams, low_w: float, high_w: float, sample_time_s: float,
                        seed: int) -> PRBS:
    """The identification's PRBS (thesis 5.3.4): ``prbs_s`` of samples at the averaging period, between ``low_w``
    and ``high_w``, holds from ``min_hold_s`` to about the expected rise time (``expected_rise_time_s``)."""
    T = sample_time_s
    return prbs(int(math.ceil(p.prbs_s / T)) + 1, low=low_w, high=high_w, min_hold=max(1, round(p.min_hold_s / T)),
                max_hold=max(2, round(p.expected_rise_time_s / T)), seed=seed, method=p.prbs_method,
                sample_time_s=T)


class Vo2IdentificationRun(Vo2RunBase):
    """Holds the walking loop and the VO2 averaging (``Vo2RunBase``); sets the PRBS target in phase ``prbs``."""

    def __init__(self, params: Vo2IdentificationParams, info: StationInfo, patient: Mapping[str, Any],
                 max_work_rate_w: float) -> None:
        super().__init__(params, info, patient, max_work_rate_w, target_phases=("prbs",), after_passive="prbs")
        self.ip = params
        self.low_w = params.low_fraction * max_work_rate_w
        self.high_w = params.high_fraction * max_work_rate_w
        self.u: list[float] = []

    def on_start(self, ctx: RunContext) -> None:
        super().on_start(ctx)
        p, T = self.ip, self.vo2.T
        seq = identification_prbs(p, self.low_w, self.high_w, T, ctx.seed)
        self.u = [float(x) for x in seq.values]
        info = {"low_w": round(self.low_w, 3), "high_w": round(self.high_w, 3), "method": p.prbs_method,
                "min_hold_s": seq.min_hold * T, "max_hold_s": seq.max_hold * T,
                "holds_s": [int(h) * T for h in hold_lengths(seq.values)]}
        ctx.event(PRBS_EVENT, f"PRBS {self.low_w:.1f}/{self.high_w:.1f} W, holds {info['min_hold_s']:g}-"
                  f"{info['max_hold_s']:g} s", {"prbs": info, "u_w": self.u})

    def target_phase_started(self, phase: Phase, ctx: RunContext) -> None:
        self.vo2.reanchor(ctx.t_s)
        self.walk.visible = self.ip.show_estimate
        self.walk.message = ""
        self.walk.target_w = self.u[0]

    def update_target(self, t_s: float) -> None:
        k = min(max(self.vo2.period_index(t_s), 0), len(self.u) - 1)
        self.walk.target_w = self.u[k]

    def on_window(self, row: dict[str, Any], ctx: RunContext) -> None:
        k = row["k"]
        if row["phase"] == "prbs" and 0 <= k < len(self.u):
            row["reference_w"] = self.u[k]  # u(k): held over the period that starts now

    def live_extra(self) -> dict[str, Any]:
        return {"prbs_low_w": round(self.low_w, 2), "prbs_high_w": round(self.high_w, 2)}


class Vo2Identification(ProtocolDefinition[Vo2IdentificationParams]):
    id = "vo2_identification"
    title = "VO2 identification (PRBS work rate)"
    description = (
        "Rest, passive walking (calibration), a PRBS reference work rate between 25 % and 50 % of the "
        "maximum followed by biofeedback; 20 s VO2 averages; ARX models of Table 5.2 on the first part, "
        "validated on the rest; the chosen model is stored on the patient (thesis 5.3.3-5.3.6)."
    )
    stations = LOKOMAT_STATIONS
    Params = Vo2IdentificationParams
    Results = Vo2IdentificationResults

    def phases(self, params: Vo2IdentificationParams) -> list[Phase]:
        return vo2_phases(params) + [Phase("prbs", "Active walking: follow the target", params.prbs_s, "target",
                                           kind="prbs", role="identification", guide="none")]

    def check_station(self, station: StationInfo) -> None:
        super().check_station(station)
        check_vo2_station(station)

    def create_run(self, params: Vo2IdentificationParams, station: StationInfo,
                   patient: Mapping[str, Any]) -> ProtocolRun:
        m, _ = resolve_max_work_rate(self.id, params, patient)
        return Vo2IdentificationRun(params, station, patient, m)

    def compute(self, record: RunRecord) -> Vo2IdentificationResults:
        return Vo2IdentificationResults.model_validate(json_safe(identification_results(record)))


def identification_data(rows: Sequence[Mapping[str, Any]], u: Sequence[float], discard_s: float,
                        T: float) -> tuple[list[int], list[float], list[float | None], list[float | None]]:
    """``k``, ``u(k)``, ``y(k)``, mean true work rate over period k (sim) for k >= the discarded start."""
    k_d = int(math.ceil(discard_s / T - 1e-9))
    ks: list[int] = []
    us: list[float] = []
    ys: list[float | None] = []
    ts: list[float | None] = []
    by_k = {r["k"]: r for r in rows}
    for k in sorted(by_k):
        if k < max(k_d, 1):
            continue
        r = by_k[k]
        ks.append(k)
        us.append(u[k])
        ys.append(r["vo2_ml_min"])
        nxt = by_k.get(k + 1)  # the true mean work rate over period k arrives with window k+1
        ts.append(nxt.get("mean_true_w") if nxt else None)
    return ks, us, ys, ts


def identification_results(record: RunRecord) -> dict[str, Any]:
    """The results of a recorded ``vo2_identification`` session (a pure function of ``record``)."""
    p = Vo2IdentificationParams.model_validate(record.params)
    m, src = resolve_max_work_rate(Vo2Identification.id, p, record.patient)
    T = p.averaging_period_s
    rc = recorded_calibration(record)  # the calibration block as the work-rate tests report it
    out: dict[str, Any] = {**common_fields(record, p, m, src, rc), **vo2_common_results(record, p)}
    passive_update = passive_model_update(record, rc)
    ev = record.events_of(PRBS_EVENT)
    u: list[float] = [float(x) for x in ev[0].data["u_w"]] if ev else []
    out["prbs"] = ev[0].data["prbs"] if ev else None
    rows = [r for r in recorded_windows(record) if r["phase"] == "prbs" and 0 <= r["k"] < len(u)]
    ks, us, ys, trues = identification_data(rows, u, p.discard_s, T)
    started = record.phase("prbs")
    out["data"] = {"k": ks, "u_w": [round(x, 3) for x in us], "y_ml_min": [rounded(y, 2) for y in ys],
                   "sample_time_s": T, "t0_s": rounded(started.t_start_s if started else None, 3),
                   "discard_s": p.discard_s}
    y_filled, n_missing = fill_gaps(ys)
    out["data"]["missing_samples"] = n_missing
    if y_filled is None or len(ks) < 20:
        out["identification_error"] = (f"{n_missing} of {len(ys)} VO2 samples missing" if y_filled is None
                                       else f"only {len(ks)} samples after the discarded start")
        return out
    try:
        ident = identify_arx(us, y_filled, p.orders or list(TABLE_5_2_ORDERS), split=p.split)
    except ValueError as exc:
        out["identification_error"] = str(exc)
        return out
    out["models"] = [model_row(x) for x in ident.models]
    out["order_table"] = {x.name: rounded(x.fit_pct, 1) for x in ident.models}
    out["selected"] = selected_row(ident.best, T)
    out["choice_rule"] = f"maximal fit - {ident.penalty_pct_per_parameter:g} points per parameter (arx.py)"
    out["operating_point"] = {"u0_w": round(ident.u0, 3), "y0_ml_min": round(ident.y0, 2)}
    out["split_index"] = ident.split_index
    stored = {
        **out["selected"], "sample_time_s": T, "units": "W -> ml/min", "u0_w": round(ident.u0, 3),
        "y0_ml_min": round(ident.y0, 2), "passive_vo2_ml_min": out["passive_vo2_ml_min"],
        "rest_vo2_ml_min": out["rest_vo2_ml_min"],
        "work_rate_range_w": [round(p.low_fraction * m, 3), round(p.high_fraction * m, 3)],
        "max_work_rate_w": m, "feedback_estimate": out["feedback_estimate"], "show_estimate": p.show_estimate,
        "order_table": out["order_table"],
    }
    try:
        dm = unbiased_design_model(us, y_filled, p.orders or list(TABLE_5_2_ORDERS), p.split, T,
                                   structure=(ident.best.na, ident.best.nb1, ident.best.k))
    except (ValueError, np.linalg.LinAlgError) as exc:
        out["identification_error"] = f"the output-error identification failed: {exc}"
        dm = None
    if dm is not None:
        out["design_model"] = dm["design_model"]
        out["oe_order_table"] = dm["oe_order_table"]
        out["estimators"] = dm["estimators"]
    if DESIGN_MODEL_ESTIMATOR == "ct_kinetics" and started is not None:
        km, why = breath_kinetics_model(record, u, started.t_start_s, T, ks, y_filled, p.split)
        if km is not None:
            if dm is not None:  # the discrete BJ model stays in the results beside it
                bj = {k: v for k, v in dm["design_model"].items() if k not in ("theta", "covariance")}
                out["estimators"] = [*dm["estimators"], bj]
                km["bj_design_model"] = bj
            dm = {"design_model": km}
            out["design_model"] = km
        elif dm is not None:
            dm["design_model"]["note"] = f"the breath kinetics fit failed ({why}): Box-Jenkins; " + str(
                dm["design_model"].get("note", ""))
    if dm is not None:
        # the controller is designed on the unbiased model (issue 15), not on the least-squares ARX of Table 5.2
        stored = {**stored, **{k: v for k, v in dm["design_model"].items() if k != "order_table"},
                  "arx_selected": out["selected"]}
    out["patient_updates"] = {"models": {**passive_update, VO2_MODEL_KEY: stored}}
    if record.sim_truth is not None:
        out["sim_truth"] = identification_truth(record.sim_truth, us, trues, y_filled, p.split, T)
    return out


def breath_kinetics_model(record: RunRecord, u: Sequence[float], t0_s: float, T: float, ks: Sequence[int],
                          y_avg: Sequence[float], split: float) -> tuple[dict[str, Any] | None, str]:
    """The continuous-time kinetics design model fitted on the PRBS phase's breaths (``vo2_kinetics_fit``), with
    Lamarra's outlier removal, the drift's noise model and a robust loss, and the excess CO2 output as a
    measured disturbance when the data show hyperventilation (``fit_with_excess_co2``; dropping the breaths that
    VE flags did not make S_B/S_D's model usable, and on S_A it dropped 60 good breaths);
    ``(None, reason)`` when the record has no breaths or the fit fails."""
    if not record.has("breath") or not u:
        return None, "no breath stream"
    b = record.stream("breath")
    started = record.phase("prbs")
    t_end = started.t_end_s if started is not None and started.t_end_s is not None else record.end_t_s
    m = (b.t_s >= t0_s - 30.0) & (b.t_s <= t_end)
    ve = b.column("ve_l_min")[m] if "ve_l_min" in b.names else None
    vco2 = b.column("vco2_ml_min")[m] if "vco2_ml_min" in b.names else None
    try:
        km = kinetics_design_model(b.t_s[m], b.column("vo2_ml_min")[m], ve, u, t0_s, T, ks, y_avg, split,
                                   vco2=vco2, detect_hyperventilation=False)
    except (ValueError, np.linalg.LinAlgError, KeyError) as exc:
        return None, str(exc)
    return km, ""


def identification_truth(sim_truth: Mapping[str, Any], us: Sequence[float], trues: Sequence[float | None],
                         y_filled: Sequence[float], split: float, T: float) -> dict[str, Any]:
    """The simulator's truth next to the identified model: the inner loop's true gain and the expected static
    gain of the model, and arx111 identified with the true work rate as input (the ARX step on its own).

    The inner loop's static gain is the slope of the true work rate on the reference over the *settled* periods
    (the reference the same as in the two periods before): in the first period after a switch the patient has not
    yet reached the new target, and a slope over every period read 5.6-6.1 % low on every preset (15 seeds each,
    issue 15), which made every identified gain look 6-9 % high.  That slope is kept beside it
    (``inner_loop_gain_all_periods_w_per_reference_w``)."""
    truth = gas_truth(sim_truth)
    st: dict[str, Any] = {"note": truth_note(), **truth}
    pairs = [(u, t) for u, t in zip(us, trues) if t is not None]
    if len(pairs) <= 10:
        return st
    uu = np.array([q[0] for q in pairs])
    tt = np.array([q[1] for q in pairs])
    slope_all = float(np.polyfit(uu, tt, 1)[0]) if np.ptp(uu) > 0 else None
    settled = [i for i in range(2, min(len(us), len(trues)))
               if trues[i] is not None and us[i] == us[i - 1] == us[i - 2]]
    us_s = np.array([us[i] for i in settled], dtype=float)
    slope = (float(np.polyfit(us_s, np.array([trues[i] for i in settled], dtype=float), 1)[0])
             if len(settled) > 10 and np.ptp(us_s) > 0 else slope_all)
    st["inner_loop_gain_true_w_per_reference_w"] = rounded(slope, 4)
    st["inner_loop_gain_all_periods_w_per_reference_w"] = rounded(slope_all, 4)
    st["mean_true_work_rate_w"] = rounded(float(tt.mean()), 3)
    if slope is not None and "vo2_gain_ml_min_per_w" in truth:
        st["expected_model_static_gain_ml_min_per_w"] = rounded(slope * truth["vo2_gain_ml_min_per_w"], 4)
    n_t = len(trues)
    while n_t and trues[n_t - 1] is None:  # the last period's truth arrives after the session
        n_t -= 1
    filled_t, _ = fill_gaps(trues[:n_t])
    if filled_t is not None:
        st["true_work_rate_w"] = [round(x, 3) for x in filled_t]
    if filled_t is not None and n_t > 20:
        try:
            mt = identify_arx(filled_t, list(y_filled[:n_t]), [(1, 1, 1)], split=split).best
        except ValueError:
            return st
        st["arx111_on_true_work_rate"] = {
            "A": [round(x, 5) for x in mt.A], "B": [round(x, 5) for x in mt.B], "fit_pct": rounded(mt.fit_pct, 2),
            "static_gain_ml_min_per_w": rounded(model_static_gain(mt.A, mt.B), 4),
            "time_constant_s": rounded(model_time_constant_s(mt.A, T), 1),
        }
    return st


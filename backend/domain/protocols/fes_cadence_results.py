"""fes_cadence's results: a pure function of the recorded run (``compute(record)``, thesis 3.4).

Per reference segment the tracking RMSE, per step the 10-90 % rise time and overshoot, the time at the throttle's
limits with the recovery after each episode (the anti-windup check), the rejection of the simulator's pushes,
the motor-voltage trend over the active phase (the fatigue indicator), the rider's torque per phase and the
stimulation dose per muscle; and the design (R, S, T, vector margin, Nyquist points) the run armed with.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, Field

from backend.domain.control.fes_stimulation import (
    STIM_FREQUENCY_HZ,
    channels,
    current_actuator,
    pulse_width_actuator,
)
from backend.domain.design.rst_design import RSTDesign
from backend.domain.protocols.base import ProtocolResults
from backend.domain.protocols.fes_identification import SAMPLE_TIME_S
from backend.domain.runner.record import RunRecord

PUBLISHED_VECTOR_MARGIN = 1.00
#: the phases under cadence control (their segments are scored)
CONTROLLED = ("track", "passive", "zero_watt", "active", "cooldown")


class Segment(BaseModel):
    phase: str
    t0_s: float
    t1_s: float
    reference_rpm: float | None
    rmse_rpm: float | None


class StepMetrics(BaseModel):
    t_s: float
    from_rpm: float
    to_rpm: float
    rise_time_s: float | None
    overshoot_pct: float | None


class FesCadenceResults(ProtocolResults):
    model: dict[str, Any] | None = None
    design: dict[str, Any] | None = None
    published_vector_margin: float = PUBLISHED_VECTOR_MARGIN
    vector_margin_note: str = ("thesis 3.4.2 prints a vector margin of 1.00 for eqs. 3.4-3.6; it does not "
                               "reproduce (0.745 from eqs. 3.1-3.3, 0.737 from the rise-time specs)")
    segments: list[Segment] = Field(default_factory=list)
    steps: list[StepMetrics] = Field(default_factory=list)
    saturation: dict[str, Any] | None = None
    disturbances: list[dict[str, Any]] = Field(default_factory=list)
    voltage_trend_active_v_per_min: float | None = None
    rider_torque_nm_by_phase: dict[str, float | None] = Field(default_factory=dict)
    stimulation_dose: dict[str, dict[str, float]] = Field(default_factory=dict)


def _r(x: float | None, n: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), n)


def _steps(t: np.ndarray, r: np.ndarray, y: np.ndarray) -> list[StepMetrics]:
    out = []
    edges = np.flatnonzero(np.abs(np.diff(r)) > 1e-6) + 1
    bounds = list(edges) + [len(r)]
    for i, e in enumerate(edges):
        end = bounds[i + 1]
        seg_t, seg_y = t[e:end] - t[e], y[e:end]
        r0, r1 = float(r[e - 1]), float(r[e])
        dy = r1 - r0
        if abs(dy) < 1e-6 or len(seg_t) < 5:
            continue
        frac = (seg_y - float(y[e - 1])) / dy
        i10, i90 = np.argmax(frac >= 0.1), np.argmax(frac >= 0.9)
        rise = float(seg_t[i90] - seg_t[i10]) if frac.max() >= 0.9 else None
        over = 100.0 * max(0.0, float(frac.max()) - 1.0)
        out.append(StepMetrics(t_s=round(float(t[e]), 3), from_rpm=round(r0, 3), to_rpm=round(r1, 3),
                               rise_time_s=_r(rise, 2), overshoot_pct=_r(over, 2)))
    return out


def _settled(t: np.ndarray, e: np.ndarray, from_index: int, band: float = 1.0, hold_s: float = 1.0) -> float | None:
    """The first time at or after ``t[from_index]`` from which ``|e|`` stays within ``band`` for ``hold_s``
    (None: never in the data)."""
    n_hold = max(1, int(round(hold_s / SAMPLE_TIME_S)))
    inside = np.abs(e) <= band
    for i in range(from_index, len(e) - n_hold + 1):
        if inside[i:i + n_hold].all():
            return float(t[i])
    return None


def _saturation(t: np.ndarray, u: np.ndarray, sat: np.ndarray, r: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """Time at the 0 or 5 V limit while the controller asked beyond it, and after each episode the time until
    the cadence first comes back within 1 rpm of the reference (a wound-up integrator keeps the motor at its
    limit and the cadence away long after the reference is back in reach: long).  First return, not settling:
    a ramp reference is tracked with a steady lag, so the error may stay above 1 rpm while the ramp runs."""
    on = sat > 0.5
    episodes = []
    i, n = 0, len(on)
    while i < n:
        if not on[i]:
            i += 1
            continue
        j = i
        while j < n and on[j]:
            j += 1
        back = _settled(t, y - r, j, hold_s=SAMPLE_TIME_S) if j < n else None
        rec = None if back is None else back - float(t[j - 1])
        episodes.append({"t0_s": round(float(t[i]), 3), "t1_s": round(float(t[j - 1]), 3),
                         "at_v": round(float(u[i]), 3), "recovery_s": _r(rec, 2)})
        i = j
    return {"time_s": round(float(on.sum()) * SAMPLE_TIME_S, 3), "fraction": _r(float(on.mean()) if n else None),
            "episodes": episodes}


def compute_results(record: RunRecord, reference: str, model: dict[str, Any], d: RSTDesign,
                    out: FesCadenceResults) -> FesCadenceResults:
    """The results of ``record`` armed with ``model`` and its design ``d`` (``reference``: the params' mode)."""
    nyq = {k: [round(v, 6) for v in vals[::8]] for k, vals in d.nyquist.items()}
    out = out.model_copy(update={"model": model, "design": {
        "R": list(d.R), "S": list(d.S), "T": list(d.T), "Am": list(d.Am), "Ao": list(d.Ao),
        "vector_margin": round(d.vector_margin, 4),
        "vector_margin_omega_rad_s": round(d.vector_margin_omega_rad_s, 4),
        "rise_time": d.rise_time_report, "nyquist": nyq}})
    if not record.has("ctrl_cadence"):
        return out
    c = record.stream("ctrl_cadence")
    t, r, y, u, sat = (c.t_s, c.column("reference_rpm"), c.column("cadence_rpm"), c.column("throttle_v"),
                       c.column("saturated"))
    segments, steps = [], []
    for ph in record.phases:
        if ph.name not in CONTROLLED:
            continue
        m = (t >= ph.t_start_s) & (t < (ph.t_end_s or record.end_t_s))
        if m.sum() < 2:
            continue
        tt, rr, yy = t[m], r[m], y[m]
        edges: list[int] = [0, *(int(i) for i in np.flatnonzero(np.abs(np.diff(rr)) > 1e-6) + 1), len(rr)]
        if reference in ("sine", "ramp") and ph.name == "track":
            edges = [0, len(rr)]
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a < 2:
                continue
            err = yy[a:b] - rr[a:b]
            segments.append(Segment(phase=ph.name, t0_s=round(float(tt[a]), 3),
                                    t1_s=round(float(tt[b - 1]), 3),
                                    reference_rpm=_r(float(rr[a]), 3)
                                    if reference in ("constant", "square", "throttle")
                                    or ph.name != "track" else None,
                                    rmse_rpm=_r(float(np.sqrt(np.mean(err ** 2))), 3)))
        if reference == "throttle":  # each move of the clinician's throttle is a step
            steps += _steps(tt, rr, yy)
        elif ph.name == "track" and reference == "square":
            steps = _steps(tt, rr, yy)
    out = out.model_copy(update={"segments": segments, "steps": steps,
                                 "saturation": _saturation(t, u, sat, r, y)})
    # disturbances the simulator applied (its truth block): peak deviation, and the time from the push's end
    # until the cadence stays within 1 rpm of the reference for 1 s
    pushes = (record.sim_truth or {}).get("pushes") or []
    dist = []
    for push in pushes:
        t0 = float(push["t_s"])
        m = (t >= t0) & (t < t0 + 15.0)
        if m.sum() < 3:
            continue
        tm, e = t[m], y[m] - r[m]
        end = t0 + float(push["duration_s"])
        back = _settled(tm, e, int(np.searchsorted(tm, end)))
        dist.append({"t_s": t0, "torque_nm": push["torque_nm"], "peak_deviation_rpm": _r(float(e.max()), 3),
                     "recovery_s": _r(None if back is None else back - end, 2)})
    # fatigue indicator: the motor voltage's trend over the active phase (V/min)
    trend = None
    act = record.phase("active")
    if act is not None:
        m = (t >= act.t_start_s) & (t < (act.t_end_s or record.end_t_s))
        if m.sum() > 10:
            trend = _r(float(np.polyfit(t[m] / 60.0, u[m], 1)[0]), 4)
    torque: dict[str, float | None] = {}
    if record.has("crank"):
        cr = record.stream("crank")
        for ph in record.phases:
            w = cr.window(ph.t_start_s, ph.t_end_s or record.end_t_s)
            col = w.column("rider_torque_nm")
            torque[ph.name] = _r(float(np.nanmean(col)), 3) if len(w) else None
    dose: dict[str, dict[str, float]] = {}
    if record.has("commands"):
        cm = record.stream("commands")
        dt = 1.0 / record.control_rate_hz
        for mus, side in channels():
            cur, pw = cm.column(current_actuator(mus, side)), cm.column(pulse_width_actuator(mus, side))
            q = np.nan_to_num(cur * pw)  # nC per pulse
            on = q > 0
            dose[f"{mus}_{side}"] = {"charge_uc": round(float(q.sum()) * dt * STIM_FREQUENCY_HZ * 1e-3, 3),
                                     "on_time_s": round(float(on.sum()) * dt, 3),
                                     "mean_current_ma_when_on":
                                         round(float(cur[on].mean()) if on.any() else 0.0, 3)}
    return out.model_copy(update={"disturbances": dist, "voltage_trend_active_v_per_min": trend,
                                  "rider_torque_nm_by_phase": torque, "stimulation_dose": dose})

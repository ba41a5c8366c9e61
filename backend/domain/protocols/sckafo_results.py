"""Results of ``sckafo_walk``: a pure function of the record (``docs/adding_a_protocol.md`` section 6).

* ``controllers``: per controller (the walk it ran in), the knee tracking RMSE while tracking (swing, lock
  released), both legs, and per swing part of the leg's own cycle (Table 2: initial, mid, terminal swing).
* ``phase_detection``: against the simulator's true part (the ``sim_truth`` stream; ``None`` on a real
  station): ``accuracy`` the fraction of walking ticks whose detected part is the true one, ``latency_ms`` the
  median delay from a true change of part to its detection (changes detected within 0.5 s).
* ``lock``: time locked while the leg is truly in swing and unlocked while truly in stance (both legs, s), and
  the median delay of the lock's engagement after the true heel strike and of its release after the true toe off.
* ``gait``: steps and cadence (steps/min) per walk, stride times (mean, sd) from the detector's step counters.
* ``comparison``: the controllers ordered by their RMSE.
* ``paper_simulation``: the paper's Figs. 13-14 set-up for each recorded design (``sckafo_knee.paper_simulation``:
  eq. 4 under the controller, eq. 1 over the whole cycle, no lock), beside the paper's MSE (PI^lambda 0.0025,
  I^alpha(PD) 0.0031, unit not stated).  It does not reproduce: 2.2e-5 and 5.4e-5 rad^2 (RMSE 0.27 and 0.42
  deg), and I^alpha(PD) tracks better than PI^lambda here, the other way round from the paper.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel

from backend.domain.control.sckafo_knee import paper_simulation
from backend.domain.protocols.base import ProtocolResults
from backend.domain.runner.record import RunRecord

PART_NAMES = {6: "initial_swing", 7: "mid_swing", 8: "terminal_swing"}
WALKS = {"walk_ipd": "i_alpha_pd", "walk_pi": "pi_lambda", "walk_pid": "pid"}
LEGS = ("right", "left")


class PartRmse(BaseModel):
    part: str
    rmse_deg: float | None
    n: int


class ControllerResult(BaseModel):
    phase: str
    knee_rmse_deg: float | None
    by_part: list[PartRmse]
    max_abs_v: float | None


class SckafoWalkResults(ProtocolResults):
    controllers: dict[str, ControllerResult] = {}
    phase_detection: dict[str, Any] = {}
    lock: dict[str, Any] = {}
    gait: dict[str, Any] = {}
    comparison: list[dict[str, Any]] = []
    designs: dict[str, Any] | None = None
    thresholds: dict[str, Any] | None = None
    alarms: list[str] = []
    paper_simulation: dict[str, Any] = {}


def _r(x: float | None, n: int = 3) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), n)


def _at(t_src: np.ndarray, v_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``v_src`` at the times ``t`` (the newest sample at or before each)."""
    i = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 1)
    return v_src[i]


def compute_results(record: RunRecord) -> SckafoWalkResults:
    designs = [e.data["designs"] for e in record.events_of("setting") if "designs" in e.data]
    ths = [e.data["thresholds"] for e in record.events_of("setting") if "thresholds" in e.data]
    out = SckafoWalkResults(partial=not record.completed, sim_truth=record.sim_truth,
                            designs=designs[-1] if designs else None, thresholds=ths[-1] if ths else None,
                            alarms=[str(e.data.get("code")) for e in record.events_of("alarm")])
    if designs:
        paper: dict[str, Any] = {"paper_mse": {"pi_lambda": 0.0025, "i_alpha_pd": 0.0031}}
        for kind, d in designs[-1].items():
            sim = paper_simulation(kind, d)
            paper[kind] = {"mse_rad2": _r(sim["mse_rad2"], 8), "rmse_deg": _r(sim["rmse_deg"], 4)}
        out = out.model_copy(update={"paper_simulation": paper})
    walks = [(ph, WALKS[ph.name]) for ph in record.phases if ph.name in WALKS]
    if not walks or not record.has("ctrl_knee"):
        return out
    controllers: dict[str, ControllerResult] = {}
    gait: dict[str, Any] = {}
    det = record.stream("gait") if record.has("gait") else None
    for ph, kind in walks:
        t1 = ph.t_end_s if ph.t_end_s is not None else record.end_t_s
        w = record.stream("ctrl_knee").window(ph.t_start_s, t1)
        errs, parts, vmax = [], [], 0.0
        for leg in LEGS:
            m = w.column(f"tracking_{leg}") > 0.5
            errs.append((w.column(f"ref_{leg}_deg") - w.column(f"knee_{leg}_deg"))[m])
            parts.append(w.column(f"own_part_{leg}")[m])
            vmax = max(vmax, float(np.max(np.abs(w.column(f"v_{leg}")))) if len(w) else 0.0)
        e, p = np.concatenate(errs), np.concatenate(parts)
        by = [PartRmse(part=name, rmse_deg=_r(float(np.sqrt(np.mean(e[p == k] ** 2)))) if np.any(p == k) else None,
                       n=int(np.sum(p == k))) for k, name in PART_NAMES.items()]
        controllers[kind] = ControllerResult(phase=ph.name, knee_rmse_deg=_r(float(np.sqrt(np.mean(e ** 2))))
                                             if len(e) else None, by_part=by, max_abs_v=_r(vmax))
        if det is not None:
            dw = det.window(ph.t_start_s, t1)
            g: dict[str, Any] = {}
            if len(dw) > 1:
                steps = sum(float(dw.column(f"steps_{leg}")[-1] - dw.column(f"steps_{leg}")[0]) for leg in LEGS)
                rt = dw.t_s[np.flatnonzero(np.diff(dw.column("steps_right")) > 0) + 1]
                strides = np.diff(rt)
                g = {"steps": int(steps), "cadence_steps_min": _r(steps / (t1 - ph.t_start_s) * 60.0, 2),
                     "stride_s_mean": _r(float(np.mean(strides))) if len(strides) else None,
                     "stride_s_sd": _r(float(np.std(strides))) if len(strides) > 1 else None,
                     "stride_times_s": [round(float(x), 3) for x in strides]}
            gait[kind] = g
    comparison = sorted(({"controller": k, "knee_rmse_deg": c.knee_rmse_deg} for k, c in controllers.items()),
                        key=lambda d: (d["knee_rmse_deg"] is None, d["knee_rmse_deg"] or 0.0))
    out = out.model_copy(update={"controllers": controllers, "gait": gait, "comparison": comparison})
    if det is None or not record.has("sim_truth"):
        return out.model_copy(update={"phase_detection": {"accuracy": None, "latency_ms": None,
                                                          "note": "no simulator truth (real station)"}})
    tr = record.stream("sim_truth")
    walking = tr.column("walking") > 0.5
    in_walk = np.zeros(len(tr), dtype=bool)
    for ph, _ in walks:
        in_walk |= (tr.t_s >= ph.t_start_s) & (tr.t_s <= (ph.t_end_s or record.end_t_s))
    sel = walking & in_walk
    t, true_part = tr.t_s[sel], tr.column("part")[sel]
    det_part = _at(det.t_s, det.column("part"), t)
    acc = float(np.mean(det_part == true_part)) if len(t) else None
    lat = []
    change = np.flatnonzero(np.diff(true_part) != 0) + 1
    dt_all, dp_all = det.t_s, det.column("part")
    for i in change:
        t0, p_new = float(t[i]), true_part[i]
        j0, j1 = np.searchsorted(dt_all, [t0 - 0.05, t0 + 0.5])
        hit = np.flatnonzero(dp_all[j0:j1] == p_new)
        if len(hit):
            lat.append(float(dt_all[j0 + hit[0]]) - t0)
    pd = {"accuracy": _r(acc, 4), "latency_ms": _r(1000.0 * float(np.median(lat)), 1) if lat else None,
          "latency_ms_p95": _r(1000.0 * float(np.percentile(lat, 95)), 1) if lat else None,
          "changes": int(len(change)), "detected": len(lat)}
    lock: dict[str, Any] = {"locked_in_swing_s": 0.0, "unlocked_in_stance_s": 0.0}
    if record.has("joints"):
        jt = record.stream("joints")
        dt = 1.0 / record.control_rate_hz
        hs_delay, to_delay = [], []
        for leg in LEGS:
            stance = tr.column(f"stance_{leg}")[sel] > 0.5
            locked = _at(jt.t_s, jt.column(f"lock_{leg}"), t) > 0.5
            lock["locked_in_swing_s"] += float(np.sum(~stance & locked)) * dt
            lock["unlocked_in_stance_s"] += float(np.sum(stance & ~locked)) * dt
            d = np.diff(stance.astype(int))
            for i in np.flatnonzero(d == 1) + 1:
                k = np.flatnonzero(locked[i:i + 1000])
                if len(k):
                    hs_delay.append(k[0] * dt)
            for i in np.flatnonzero(d == -1) + 1:
                k = np.flatnonzero(~locked[i:i + 1000])
                if len(k):
                    to_delay.append(k[0] * dt)
        lock = {"locked_in_swing_s": _r(lock["locked_in_swing_s"]),
                "unlocked_in_stance_s": _r(lock["unlocked_in_stance_s"]),
                "lock_after_heel_strike_ms": _r(1000 * float(np.median(hs_delay)), 1) if hs_delay else None,
                "release_after_toe_off_ms": _r(1000 * float(np.median(to_delay)), 1) if to_delay else None}
    return out.model_copy(update={"phase_detection": pd, "lock": lock})

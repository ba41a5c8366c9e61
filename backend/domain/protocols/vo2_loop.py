"""The VO2 measurement of both VO2 runs: breath-by-breath VO2 averaged over 20 s periods (thesis 5.3.3, Fig. 5.2).

:class:`Vo2WindowEstimator` is the averaging itself, a runner ``EstimatorSlot`` (:func:`vo2_estimator_slot`): the
runner feeds it every tick's samples in every state, also while the session is paused, and records its newest
window in the ``vo2_avg`` stream, on which the runner-owned VO2 ceiling watches (``vo2_suspenders.py``: a 20 s
average above ``vo2_ceiling_fraction`` of the VO2 peak pauses the session, and it resumes by itself once the
averages are back at or below the resume level, which they can only be seen to be if the averaging goes on while
paused).  The grid is anchored at a phase start (``reanchor``, the run's call).

:class:`Vo2Averaging` is what a VO2 run holds on top of it: the work-rate estimates (and, on a simulator, the true
work rate) averaged over each period, and the ``vo2_loop`` stream, the control loop's samples: one row per window
closed in the session's running time or while paused on a grid the run kept (with the period index ``k``, the index
of the phase it closed in and the run's reference, target and controller columns).

The compute side reads that stream back (:func:`recorded_windows`) and gives the results both protocols share
(:func:`vo2_common_results`).  Sample convention (docs/vo2.md): ``y(k)`` is the average over
``[t0 + (k-1)T, t0 + kT)``, available at ``t0 + kT``.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from backend.domain.analysis.vo2_averaging import AveragedSample, BreathAverager
from backend.domain.devices.base import ChannelSpec, Sample, StreamSpec
from backend.domain.protocols.base import RunContext
from backend.domain.protocols.vo2_params import (
    BREATH_STREAM,
    HR_CHANNEL,
    HR_STREAM,
    SIM_TRUTH_RECORD,
    VO2_CHANNEL,
    VO2_RECORD,
    Vo2Params,
    vo2_peak,
)
from backend.domain.protocols.vo2_suspenders import HR_SUSPENDER, VO2_ESTIMATE, VO2_SUSPENDER
from backend.domain.runner.components import EstimatorSlot
from backend.domain.protocols.util import TrackingStats, rounded
from backend.domain.protocols.work_rate_feedback import WORK_RATE_RECORD, FeedbackSample
from backend.domain.runner.record import RunRecord

#: vo2_loop channels filled from a window row's keys (row key -> channel)
_ROW_CHANNELS = (("reference_w", "reference_w"), ("reference_ml_min", "reference_ml_min"),
                 ("ideal_ml_min", "ideal_ml_min"), ("target_w", "target_w"), ("v_w", "controller_v_w"),
                 ("mean_estimate_w", "mean_estimate_w"))


def vo2_record_specs(period_s: float) -> tuple[StreamSpec, ...]:
    """``vo2_loop`` and its simulator-truth companion (rows only on a simulated station)."""
    rate = 1.0 / period_s
    return (StreamSpec(VO2_RECORD, rate, (
        ChannelSpec("vo2_avg_ml_min", "ml/min", 0.0, 8000.0, role="estimate"),
        ChannelSpec("n_breaths", "1", 0.0, 100.0, role="status"),
        ChannelSpec("reference_w", "W", 0.0, 500.0, role="reference"),
        ChannelSpec("reference_ml_min", "ml/min", 0.0, 8000.0, role="reference"),
        ChannelSpec("ideal_ml_min", "ml/min", 0.0, 8000.0, role="reference"),
        ChannelSpec("target_w", "W", 0.0, 500.0, role="command"),
        ChannelSpec("controller_v_w", "W", -1000.0, 1000.0, role="estimate"),
        ChannelSpec("mean_estimate_w", "W", -200.0, 500.0, role="estimate"),
        ChannelSpec("k", "1", -1.0, 1e6, role="status"),
        ChannelSpec("phase_index", "1", 0.0, 1000.0, role="status"),
    )), StreamSpec(SIM_TRUTH_RECORD, rate, (ChannelSpec("mean_true_w", "W", -200.0, 500.0, role="status"),)))


class Vo2WindowEstimator:
    """Breath-by-breath VO2 averaged over ``averaging_period_s`` (``BreathAverager``, thesis Fig. 5.2), as a runner
    estimator (``runner.components.Estimate``): ``update`` feeds a tick's breaths and returns the newest window it
    closed (``vo2_ml_min`` NaN when the window had no breath to average; ``k`` its period index on the grid;
    ``window_t_s`` its end), ``None`` when none closed.  Every closed window also waits in :meth:`take` for the run
    (a tick closes at most one window on a 20 s grid, but a silent analyser's gap may close several at once)."""

    def __init__(self, params: Vo2Params) -> None:
        self.T = params.averaging_period_s
        self.max_hold_s = params.breath_max_hold_s
        self.averager = BreathAverager(self.T, 0.0, max_hold_s=self.max_hold_s)
        self.grid_t0 = 0.0
        self.last_breath: tuple[float, float] | None = None
        self.last_hr: float | None = None
        self._closed: list[AveragedSample] = []

    def reanchor(self, t_s: float) -> None:
        """Restart the grid at ``t_s``, holding the latest breath value across (Fig. 5.2's hold); the windows
        closed on the old grid and not taken yet are dropped."""
        self.averager = BreathAverager(self.T, t_s, max_hold_s=self.max_hold_s)
        lb = self.last_breath
        if lb is not None and t_s - lb[0] < self.max_hold_s:
            self.averager.add_breath(t_s, lb[1])
        self.grid_t0 = t_s
        self._closed = []

    def period_index(self, t_s: float) -> int:
        return int(math.floor((t_s - self.grid_t0) / self.T + 1e-9))

    def update(self, t_s: float, samples: Sequence[Sample]) -> dict[str, float] | None:
        closed: list[AveragedSample] = []
        for s in samples:
            if s.stream == BREATH_STREAM:
                v = s.values.get(VO2_CHANNEL)
                if v is not None and math.isfinite(v):
                    closed += self.averager.add_breath(s.t_s, v)
                    self.last_breath = (s.t_s, v)
            elif s.stream == HR_STREAM:
                hr = s.values.get(HR_CHANNEL)
                if hr is not None and math.isfinite(hr):
                    self.last_hr = hr
        closed += self.averager.update(t_s)
        if not closed:
            return None
        self._closed += closed
        w = closed[-1]
        return {"vo2_ml_min": math.nan if w.value is None else w.value, "n_breaths": float(w.n_breaths),
                "k": float(self.period_index(w.t_s)), "window_t_s": w.t_s}

    def take(self) -> list[AveragedSample]:
        """The windows closed since the last call, oldest first."""
        out, self._closed = self._closed, []
        return out


def vo2_estimator_slot(estimator: Vo2WindowEstimator) -> EstimatorSlot:
    """The runner's slot of the averaging: stream ``vo2_avg`` (one row per tick that closed a window)."""
    return EstimatorSlot(VO2_ESTIMATE, StreamSpec(VO2_ESTIMATE, 1.0 / estimator.T, (
        ChannelSpec("vo2_ml_min", "ml/min", 0.0, 8000.0, role="estimate"),
        ChannelSpec("n_breaths", "1", 0.0, 100.0, role="status"),
        ChannelSpec("k", "1", -1.0, 1e6, role="status"),
        ChannelSpec("window_t_s", "s", 0.0, 1e6, role="status"),
    )), estimator)


class Vo2Averaging:
    """See the module docstring.  ``phase_index`` is the index of the phase running now (the run keeps it)."""

    def __init__(self, params: Vo2Params, patient: Mapping[str, Any]) -> None:
        self.params = params
        self.T = params.averaging_period_s
        self.estimator = Vo2WindowEstimator(params)
        self.last_window: dict[str, Any] | None = None
        peak = vo2_peak(params, patient)
        self.vo2_ceiling_ml_min = params.vo2_ceiling_fraction * peak if peak else None
        self.vo2_resume_ml_min = params.vo2_resume_level_fraction * peak if peak else None
        self._period_est: dict[int, list[float]] = {}
        self._period_truth: dict[int, list[float]] = {}

    def reanchor(self, t_s: float) -> None:
        """Restart the 20 s grid at ``t_s`` (see :meth:`Vo2WindowEstimator.reanchor`)."""
        self.estimator.reanchor(t_s)
        self._period_est = {}
        self._period_truth = {}

    def period_index(self, t_s: float) -> int:
        return self.estimator.period_index(t_s)

    def add_estimates(self, new: Sequence[FeedbackSample], truth_w: float | None) -> None:
        """The estimates of a target phase, for each period's mean (and the true work rate's, on a simulator)."""
        for fs in new:
            k = self.period_index(fs.t_s)
            self._period_est.setdefault(k, []).append(fs.displayed_w)
            if truth_w is not None and math.isfinite(truth_w):
                self._period_truth.setdefault(k, []).append(truth_w)

    def windows(self) -> list[dict[str, Any]]:
        """The windows the estimator closed since the last call (this tick's, in a running session) as rows
        (``t_s``, ``k``, ``vo2_ml_min``, ``n_breaths``, ``mean_estimate_w``, ``mean_true_w``)."""
        rows = []
        for w in self.estimator.take():
            k = self.period_index(w.t_s)
            est = self._period_est.pop(k - 1, None)
            tru = self._period_truth.pop(k - 1, None)
            rows.append({"t_s": w.t_s, "k": k, "vo2_ml_min": w.value, "n_breaths": w.n_breaths,
                         "mean_estimate_w": (sum(est) / len(est)) if est else None,
                         "mean_true_w": (sum(tru) / len(tru)) if tru else None})
        return rows

    def record(self, row: dict[str, Any], phase_index: int, ctx: RunContext) -> None:
        """Record a closed window with the columns the run added (the VO2 ceiling is the runner's suspender)."""
        self.last_window = row
        rec = {"vo2_avg_ml_min": row["vo2_ml_min"] if row["vo2_ml_min"] is not None else math.nan,
               "n_breaths": float(row["n_breaths"])}
        for key, ch in _ROW_CHANNELS:
            v = row.get(key)
            if v is not None:
                rec[ch] = v
        rec["k"] = float(row["k"])
        rec["phase_index"] = float(phase_index)
        ctx.record(VO2_RECORD, row["t_s"], rec)
        if ctx.sim is not None:
            mt = row.get("mean_true_w")
            ctx.record(SIM_TRUTH_RECORD, row["t_s"], {"mean_true_w": math.nan if mt is None else mt})

    def publish(self, ctx: RunContext, target_w: float, estimate_w: float | None, extra: Mapping[str, Any]) -> None:
        last, lb = self.last_window, self.estimator.last_breath
        ctx.set_live("vo2", {
            "breath_ml_min": rounded(lb[1], 1) if lb else None,
            "breath_t_s": rounded(lb[0], 2) if lb else None,
            "average_ml_min": rounded(last["vo2_ml_min"], 1) if last else None,
            "average_t_s": last["t_s"] if last else None,
            "reference_ml_min": rounded(last.get("reference_ml_min"), 1) if last else None,
            "ideal_ml_min": rounded(last.get("ideal_ml_min"), 1) if last else None,
            "reference_w": rounded(last.get("reference_w"), 2) if last else None,
            "target_w": rounded(target_w, 2),
            "estimate_w": rounded(estimate_w, 2),
            "hr_bpm": rounded(self.estimator.last_hr, 1),
            "hr_ceiling_bpm": self.params.hr_ceiling_bpm,
            "vo2_ceiling_ml_min": rounded(self.vo2_ceiling_ml_min, 1),
            **extra,
        })


# ---------------------------------------------------------------------------------------------- compute side


def _num(x: float) -> float | None:
    return None if math.isnan(x) else x


def recorded_windows(record: RunRecord) -> list[dict[str, Any]]:
    """Every window the run recorded (``vo2_loop``), as the run's rows: ``phase`` is the name of the phase it
    closed in, missing values ``None``; ``mean_true_w`` from the ``sim_truth`` stream (``None`` without)."""
    if VO2_RECORD not in record.streams:
        return []
    st = record.stream(VO2_RECORD)
    names = [str(p["name"]) for p in record.plan]
    truth = record.streams.get(SIM_TRUTH_RECORD)
    true_w = truth.column("mean_true_w").tolist() if truth is not None and len(truth) == len(st) else None
    cols = {c: st.column(c).tolist() for c in st.names}
    rows = []
    for i, t in enumerate(st.t_s.tolist()):
        rows.append({
            "t_s": t, "k": int(cols["k"][i]), "phase": names[int(cols["phase_index"][i])],
            "vo2_ml_min": _num(cols["vo2_avg_ml_min"][i]), "n_breaths": int(cols["n_breaths"][i]),
            "mean_estimate_w": _num(cols["mean_estimate_w"][i]),
            "mean_true_w": _num(true_w[i]) if true_w is not None else None,
            "reference_w": _num(cols["reference_w"][i]), "reference_ml_min": _num(cols["reference_ml_min"][i]),
            "ideal_ml_min": _num(cols["ideal_ml_min"][i]), "target_w": _num(cols["target_w"][i]),
            "v_w": _num(cols["controller_v_w"][i]),
        })
    return rows


def phase_window_mean(rows: Sequence[Mapping[str, Any]], phase: str, last_s: float) -> float | None:
    """Mean of a phase's windows over its last ``last_s`` (the rest and passive VO2)."""
    sel = [w for w in rows if w["phase"] == phase and w["vo2_ml_min"] is not None]
    if not sel:
        return None
    t_end = sel[-1]["t_s"]
    vals = [w["vo2_ml_min"] for w in sel if w["t_s"] > t_end - last_s - 1e-9]
    return sum(vals) / len(vals) if vals else None


def inner_loop_tracking(record: RunRecord) -> dict[str, Any]:
    """RMSE and fraction within +-10 % of the displayed estimate against the target, over the estimates with a
    target (the target phases: the target is 0 in rest and passive walking)."""
    stats = TrackingStats()
    if WORK_RATE_RECORD in record.streams:
        st = record.stream(WORK_RATE_RECORD)
        for tgt, est in zip(st.column("target_w").tolist(), st.column("displayed_w").tolist()):
            if tgt > 0.0:
                stats.add(tgt, est)
    return stats.to_dict()


def pauses(record: RunRecord) -> list[dict[str, Any]]:
    """The suspenders' pauses (both the runner's: heart rate, VO2): when each tripped, why, and when the session
    resumed (a person, or the runner once the signal was back at or below the resume level)."""
    out: list[dict[str, Any]] = []
    for e in record.events:
        if e.kind == "suspender" and e.data.get("tripped") and e.data.get("suspender") in (HR_SUSPENDER,
                                                                                             VO2_SUSPENDER):
            if out and out[-1]["resumed_t_s"] is None and out[-1]["signal"] == e.data["suspender"]:
                continue
            out.append({"t_s": round(e.t_s, 2), "signal": e.data["suspender"], "reason": e.message,
                        "value": rounded(e.data.get("value"), 1), "resumed_t_s": None})
        elif e.kind == "command" and e.message == "resume":
            for p in out:
                if p["resumed_t_s"] is None:
                    p["resumed_t_s"] = round(e.t_s, 2)
                    p["resumed_by"] = "suspender" if e.data.get("suspender") else "person"
    return out


def vo2_common_results(record: RunRecord, params: Vo2Params) -> dict[str, Any]:
    rows = recorded_windows(record)
    peak = vo2_peak(params, record.patient)
    ceiling = params.vo2_ceiling_fraction * peak if peak else None
    resume = params.vo2_resume_level_fraction * peak if peak else None
    n_breaths = 0
    if BREATH_STREAM in record.streams:
        v = record.stream(BREATH_STREAM).column(VO2_CHANNEL).tolist()
        n_breaths = sum(1 for x in v if math.isfinite(x))
    return {
        "averaging_period_s": params.averaging_period_s,
        "rest_vo2_ml_min": rounded(phase_window_mean(rows, "rest", params.passive_vo2_window_s), 1),
        "passive_vo2_ml_min": rounded(phase_window_mean(rows, "passive", params.passive_vo2_window_s), 1),
        "inner_loop_tracking": inner_loop_tracking(record),
        "breaths": n_breaths,
        "suspender": {
            "hr_ceiling_bpm": params.hr_ceiling_bpm,
            "hr_ceiling_hold_s": params.hr_ceiling_hold_s,
            "hr_resume_bpm": params.hr_resume_level_bpm,
            "hr_resume_after_s": params.hr_resume_after_s,
            "hr_auto_resume": params.hr_auto_resume,
            "vo2_ceiling_ml_min": rounded(ceiling, 1),
            "vo2_resume_ml_min": rounded(resume, 1),
            "vo2_resume_after_s": params.vo2_resume_after_s,
            "vo2_auto_resume": params.vo2_auto_resume,
            "vo2_peak_ml_min": rounded(peak, 1),
            "pauses": pauses(record),
        },
    }


def gas_truth(sim_truth: Mapping[str, Any] | None) -> dict[str, Any]:
    """The simulated subject's kinetics (the gas analyser's part of ``record.sim_truth``; ``{}`` without)."""
    if not sim_truth:
        return {}
    parts = [sim_truth, *(v for v in sim_truth.values() if isinstance(v, Mapping))]
    t = next((p for p in parts if "vo2_gain_ml_min_per_w" in p), None)
    if t is None:
        return {}
    keys = ("vo2_gain_ml_min_per_w", "tau2_s", "delay2_s", "vo2_rest_ml_min", "vo2_passive_walking_ml_min",
            "vo2_peak_ml_min", "max_work_rate_w", "subject_id")
    return {k: (rounded(t[k], 4) if isinstance(t.get(k), float) else t.get(k)) for k in keys if k in t}

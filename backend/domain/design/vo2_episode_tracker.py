"""The VO2 that hyperventilation episodes add to each breath, estimated breath by breath while the session runs
(issue 15): the causal form of ``vo2_control_results.episode_vo2``, so that the VO2 controller can be fed the
metabolic VO2 instead of the episodes' artefact.

A hyperventilating patient washes CO2 out of the body's stores: VCO2 rises far more than VO2, and the VO2 measured
at the mouth rises by an amount that has nothing to do with the work rate (Wasserman et al., Principles of Exercise
Testing and Interpretation, ch. 2 and 4).  The identification (``vo2_kinetics_fit.fit_with_excess_co2``) fitted
that amount as a measured disturbance of the patient's model:

    d = g x,    tau_z x' = z - x,    z = ExCO2 - median(ExCO2) - R (lag_c(m) - m),    ExCO2 = VCO2 - R VO2

(Issekutz & Rodahl 1961), ``m`` the kinetics' response to the work rate asked for, ``lag_c`` the CO2 stores'
first-order lag ``tau_co2_lag_s``.  Here every term is computed from the breaths received so far only: ``R`` is
the patient's identified RER outside the episodes, the median is the running median of the ExCO2 of this
session's breaths, the lags are stepped breath by breath at the breaths' midpoints as
``vo2_kinetics_fit.lowpass_irregular`` steps them.  Without the running median this is ``episode_vo2`` exactly
(``tests/unit/design/test_vo2_episode_tracker.py``).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from backend.domain.design.vo2_kinetics_fit import PARAM_NAMES, model_output

#: a breath lasts at least / at most this long when its midpoint is placed (``breath_midpoints``)
_BREATH_S = (0.5, 10.0)


def has_episode_model(model: Mapping[str, Any]) -> bool:
    """Whether a stored VO2 model carries the excess-CO2 disturbance (the identification kept it by BIC)."""
    cont = model.get("continuous")
    if not isinstance(cont, Mapping):
        return False
    md = cont.get("measured_disturbance")
    return (isinstance(md, Mapping) and bool(md.get("used")) and md.get("tau_z_s") is not None
            and md.get("rer") is not None and isinstance(cont.get("theta"), Mapping))


class EpisodeVo2Tracker:
    """See the module docstring.  ``work_rate`` registers the work rate asked for (from ``t_s`` on);
    ``breath`` takes each breath as it ends and returns the episodes' VO2 estimate there (ml/min);
    ``window_mean`` the mean over a window of that estimate held from each breath to the next (the 20 s
    averaging, thesis Fig. 5.2)."""

    def __init__(self, model: Mapping[str, Any]) -> None:
        if not has_episode_model(model):
            raise ValueError("the model has no excess-CO2 disturbance")
        cont = model["continuous"]
        md = cont["measured_disturbance"]
        th = [float(cont["theta"].get(n, 0.0)) for n in PARAM_NAMES]
        th[0] = th[6] = 0.0  # baseline and initial-condition term: only the work-rate response enters
        self._theta = th
        self.gain = float((md.get("gain_ml_min_per_ml_min") or [0.0])[0])
        self.tau_z_s = float(md["tau_z_s"])
        tau_c = md.get("tau_co2_lag_s")
        self.tau_c_s = float(tau_c) if tau_c else None
        self.rer = float(md["rer"])
        self._switch_t: list[float] = []
        self._du: list[float] = []
        self._u = 0.0
        self._ex_sorted: list[float] = []
        self._t_end: float | None = None
        self._mid: float | None = None
        self._m0: float | None = None
        self._lag_m = 0.0
        self._x = 0.0
        #: ``(breath end, estimate)`` of the recent breaths, for :meth:`window_mean`
        self.recent: deque[tuple[float, float]] = deque(maxlen=64)

    def work_rate(self, t_s: float, u_w: float) -> None:
        if u_w != self._u:
            self._switch_t.append(t_s)
            self._du.append(u_w - self._u)
            self._u = u_w

    def _m(self, t_s: float) -> float:
        if not self._switch_t:
            return 0.0
        return float(model_output(self._theta, np.array([t_s]), np.array(self._switch_t), np.array(self._du),
                                  t_s)[0])

    def breath(self, t_end_s: float, vo2_ml_min: float, vco2_ml_min: float) -> float | None:
        """The episodes' VO2 at the breath ending at ``t_end_s``; ``None`` (and nothing kept) for a breath
        without both gases."""
        if not (math.isfinite(vo2_ml_min) and math.isfinite(vco2_ml_min)):
            return None
        prev_end, prev_mid = self._t_end, self._mid
        dur = (t_end_s - prev_end) if prev_end is not None else _BREATH_S[0]
        mid = t_end_s - 0.5 * min(max(dur, _BREATH_S[0]), _BREATH_S[1])
        ex = vco2_ml_min - self.rer * vo2_ml_min
        bisect.insort(self._ex_sorted, ex)
        n = len(self._ex_sorted)
        med = (self._ex_sorted[n // 2] if n % 2 else 0.5 * (self._ex_sorted[n // 2 - 1] + self._ex_sorted[n // 2]))
        z = ex - med
        m = self._m(mid)
        if self._m0 is None:
            self._m0 = m
        dt = 0.0 if prev_mid is None else mid - prev_mid
        if self.tau_c_s:
            a_c = math.exp(-dt / self.tau_c_s)
            self._lag_m = a_c * self._lag_m + (1.0 - a_c) * (m - self._m0)
            z -= self.rer * (self._lag_m - (m - self._m0))
        a = math.exp(-dt / self.tau_z_s)
        self._x = a * self._x + (1.0 - a) * z
        self._t_end, self._mid = t_end_s, mid
        d = self.gain * self._x
        self.recent.append((t_end_s, d))
        return d

    def window_mean(self, t_end_s: float, period_s: float) -> float:
        """Time-weighted mean over ``[t_end_s - period_s, t_end_s)`` of the estimate held from each breath to the
        next (0 before the first breath), over the part of the window it covers."""
        t0 = t_end_s - period_s
        acc = covered = 0.0
        pts = list(self.recent)
        for i, (tb, d) in enumerate(pts):
            t_next = pts[i + 1][0] if i + 1 < len(pts) else math.inf
            a, b = max(tb, t0), min(t_next, t_end_s)
            if b > a:
                acc += d * (b - a)
                covered += b - a
        return acc / covered if covered > 0.0 else 0.0

"""The rise time of a noisy step response, read from a fitted model instead of from its first crossings.

Why (issue 15).  The closed-loop VO2 rise time is the 10-90 % rise of the ensemble-averaged, normalised step
responses (``vo2_results.rise_times``, thesis 5.4.4).  Read as the *first* time the average reaches 10 % and 90 %,
it is biased early on noisy data: near 90 % the response climbs slowly, so the noise reaches the level before the
response does (a first-passage bias, larger the flatter the response and the noisier the record).  Measured on the
simulator (``bench/bench_vo2_identification_bias.py --truth-rise``), the same loops' rise time read on the breaths'
noise-free VO2 and on the measured VO2 differ by up to 30 %.

Method.  Least squares (``scipy.optimize.least_squares``) of a second-order step response with a dead time, the
usual low-order model of a closed loop's reference response (e.g. Seborg, Edgar & Mellichamp, *Process Dynamics
and Control*, ch. 6 and 12, fitting step-test data):

    z(t) = K * (1 + (s2 exp(s1 tau) - s1 exp(s2 tau)) / (s1 - s2)),  tau = t - theta > 0;  z = 0 before   (SR.1)

    s1, s2 = w_n * (-zeta +- sqrt(zeta^2 - 1))                                                              (SR.2)

with ``K`` the final value (1 when the loop reaches its reference), ``w_n`` the natural frequency, ``zeta`` the
damping (under- and over-damped alike, through complex arithmetic) and ``theta`` the dead time.  The rise time is
the fitted curve's 10-90 % of the reference, the definition of ``rise_times``.  Every sample of the average weighs
alike; samples missing from it are left out.  The samples are window means (20 s): the fit reads them as point
values, which shifts ``theta`` by about half a window and leaves the rise time (a difference of two times) as it is.

The fit extrapolates: a 90 % crossing after the end of the averaged window is reported with
``beyond_window = True``.  No number is given when the fit's final value stays below 90 %.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.optimize import least_squares

#: (K, w_n rad/s, zeta, theta s) bounds; theta at most a third of the window is set per call
_K_BOUNDS = (0.3, 2.0)
_WN_BOUNDS = (1e-4, 1.0)
_ZETA_BOUNDS = (0.2, 5.0)


def second_order_step(t_s: np.ndarray, k: float, wn_rad_s: float, zeta: float, theta_s: float) -> np.ndarray:
    """Eq. SR.1-SR.2 at the times ``t_s``."""
    z = zeta if abs(zeta - 1.0) > 1e-4 else 1.0 + 1e-4  # the critically damped limit, to 1e-4
    root = np.sqrt(complex(z * z - 1.0))
    s1, s2 = wn_rad_s * (-z + root), wn_rad_s * (-z - root)
    tau = np.maximum(np.asarray(t_s, dtype=float) - theta_s, 0.0)
    y = 1.0 + (s2 * np.exp(s1 * tau) - s1 * np.exp(s2 * tau)) / (s1 - s2)
    return k * np.real(y)


def _crossing(t: np.ndarray, y: np.ndarray, level: float) -> float | None:
    above = np.nonzero(y >= level)[0]
    if above.size == 0:
        return None
    j = int(above[0])
    if j == 0:
        return float(t[0])
    return float(t[j - 1] + (level - y[j - 1]) / (y[j] - y[j - 1]) * (t[j] - t[j - 1]))


def fitted_rise_time(z: Sequence[float | None], ts_s: float) -> dict[str, Any] | None:
    """Fit eq. SR.1 to the normalised step response ``z`` (``z[0]`` the last sample before the step, sampled every
    ``ts_s``) and read its 10-90 % rise time (module docstring).  ``None`` for fewer than 6 samples."""
    t = np.arange(len(z), dtype=float) * ts_s
    ok = np.array([v is not None and math.isfinite(v) for v in z])
    if ok.sum() < 6:
        return None
    tt = t[ok]
    zz = np.array([v for v in z if v is not None and math.isfinite(v)], dtype=float)
    window = float(t[-1])
    lo = np.array([_K_BOUNDS[0], _WN_BOUNDS[0], _ZETA_BOUNDS[0], 0.0])
    hi = np.array([_K_BOUNDS[1], _WN_BOUNDS[1], _ZETA_BOUNDS[1], max(window / 3.0, ts_s)])

    def resid(p: np.ndarray) -> np.ndarray:
        return second_order_step(tt, float(p[0]), float(p[1]), float(p[2]), float(p[3])) - zz

    best = None
    for zeta0 in (0.7, 1.5, 3.0):  # a few starts: the cost has local minima in zeta
        for span in (window / 3.0, window / 1.5):
            # a second-order response of damping zeta rises in about (1 + 1.1 zeta + 1.4 zeta^2) / w_n
            wn0 = (1.0 + 1.1 * zeta0 + 1.4 * zeta0 * zeta0) / max(span, ts_s)
            p0 = np.clip([1.0, wn0, zeta0, ts_s / 2.0], lo + 1e-9, hi - 1e-9)
            sol = least_squares(resid, p0, bounds=(lo, hi), x_scale=np.array([1.0, wn0, 1.0, ts_s]))
            if best is None or sol.cost < best.cost:
                best = sol
    assert best is not None
    k, wn, zeta, theta = (float(v) for v in best.x)
    grid = np.linspace(0.0, 4.0 * window, 8001)
    y = second_order_step(grid, k, wn, zeta, theta)
    t10, t90 = _crossing(grid, y, 0.1), _crossing(grid, y, 0.9)
    rise = None if t10 is None or t90 is None else round(t90 - t10, 1)
    rms = float(np.sqrt(np.mean(best.fun ** 2)))
    return {
        "rise_s": rise, "beyond_window": bool(t90 is not None and t90 > window),
        "final_value": round(k, 4), "natural_frequency_rad_s": round(wn, 6), "damping": round(zeta, 4),
        "dead_time_s": round(theta, 1), "overshoot_pct": round(max(0.0, float(y.max()) - 1.0) * 100.0, 1),
        "residual_rms": round(rms, 4), "n_samples": int(ok.sum()),
    }

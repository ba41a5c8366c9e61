"""OE, BJ, ARMAX (design/prediction_error.py) and SRIV/RIV (design/refined_iv.py) on known systems.

The known system is VO2-like (issue 15): a first-order plant at Ts = 20 s (pole 0.86, b 0.8: gain 5.71, tau
133 s) driven by a two-level PRBS with holds of 2-10 samples, plus a slow AR(1) drift (pole 0.875, 150 s) and a
little white noise.  Least squares is biased there (the equation error is coloured); the others must not be,
and their 95 % intervals must cover the truth about as often as they say.  Checked against independent
computations: the OE minimiser against ``scipy.optimize.least_squares`` on a simulation error written here as
a plain loop, the gain interval against the spread of the Monte Carlo estimates.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.signal import lfilter

from backend.domain.design.arx import estimate_arx
from backend.domain.design.prediction_error import (
    estimate_armax,
    estimate_bj,
    estimate_oe,
    gain_tau_ci,
    identify_oe,
    simulate_model,
)
from backend.domain.design.refined_iv import estimate_riv, estimate_sriv
from backend.domain.design.unbiased import DESIGN_ESTIMATOR, unbiased_design_model

B0, F1, TS = 0.8, -0.86, 20.0
GAIN = B0 / (1 + F1)
TAU = -TS / math.log(-F1)


def prbs(rng: np.random.Generator, n: int) -> np.ndarray:
    out: list[int] = []
    level = int(rng.integers(2))
    while len(out) < n:
        out += [level] * int(rng.integers(2, 11))
        level = 1 - level
    return np.array(out[:n], dtype=float)


def data(seed: int, n: int = 200, drift_sd: float = 12.0, white_sd: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng([seed, 15])
    u = 24.0 * prbs(rng, n + 20) - 12.0
    y = lfilter([0.0, B0], [1.0, F1], u)
    y += lfilter([1.0], [1.0, -0.875], rng.standard_normal(n + 20)) * drift_sd * math.sqrt(1 - 0.875**2)
    y += white_sd * rng.standard_normal(n + 20)
    u, y = u[20:], y[20:]
    return u - u.mean(), y - y.mean()


def test_noise_free_data_give_the_system_exactly() -> None:
    u, _ = data(1)
    y = lfilter([0.0, 0.0, 0.5, 0.2], [1.0, -1.2, 0.4], u)
    m = estimate_oe(u, y, 2, 2, 2)
    assert m.B == pytest.approx((0.5, 0.2), abs=1e-6) and m.F == pytest.approx((1.0, -1.2, 0.4), abs=1e-6)
    for est in (estimate_sriv(u, y, 2, 2, 2), estimate_riv(u, y, 2, 2, 2)):
        assert est.B == pytest.approx((0.5, 0.2), abs=1e-6) and est.F == pytest.approx((1.0, -1.2, 0.4), abs=1e-6)
    y1 = lfilter([0.0, B0], [1.0, F1], u)
    bj = estimate_bj(u, y1 + 1e-3 * np.random.default_rng(0).standard_normal(u.size), 1, 1, 1, 1, 1)
    assert bj.B[0] == pytest.approx(B0, rel=1e-3) and bj.F[1] == pytest.approx(F1, abs=1e-4)
    ax = estimate_armax(u, y1, 1, 1, 1, 1)
    assert ax.B[0] == pytest.approx(B0, rel=1e-6) and ax.A[1] == pytest.approx(F1, abs=1e-6)


def test_oe_is_the_minimiser_of_the_simulation_error() -> None:
    """Independent computation: the simulation error as a plain loop (its own initial output as a
    parameter), minimised by scipy's least_squares from a different start."""
    u, y = data(3, n=90)

    def sim_error(p: np.ndarray) -> np.ndarray:
        b, f, w0 = p
        w, out = w0, np.empty(u.size)
        for t in range(u.size):
            out[t] = w
            w = -f * w + b * u[t]  # w(t+1) = -f w(t) + b u(t): y = q^-1 b / (1 + f q^-1) u
        return y - out

    ref = least_squares(sim_error, np.array([0.3, -0.5, 0.0]), method="lm", xtol=1e-12, ftol=1e-12).x
    m = estimate_oe(u, y, 1, 1, 1)
    assert m.B[0] == pytest.approx(ref[0], rel=1e-4) and m.F[1] == pytest.approx(ref[1], abs=1e-5)
    assert simulate_model(m, u).shape == u.shape


def test_monte_carlo_least_squares_is_biased_the_others_are_not() -> None:
    n_runs = 30
    gains: dict[str, list[float]] = {k: [] for k in ("ls", "oe", "bj", "armax", "sriv", "riv")}
    taus: dict[str, list[float]] = {k: [] for k in gains}
    covered: dict[str, int] = {k: 0 for k in gains}
    sd_oe: list[float] = []
    for s in range(n_runs):
        u, y = data(s)
        a = estimate_arx(u, y, 1, 1, 1)
        gains["ls"].append(a.B[0] / (1 + a.A[1]))
        taus["ls"].append(-TS / math.log(-a.A[1]))
        for name, m in (("oe", estimate_oe(u, y, 1, 1, 1)), ("bj", estimate_bj(u, y, 1, 1, 1, 1, 1)),
                        ("armax", estimate_armax(u, y, 1, 1, 1, 1)), ("sriv", estimate_sriv(u, y, 1, 1, 1)),
                        ("riv", estimate_riv(u, y, 1, 1, 1))):
            ci = gain_tau_ci(m, TS)
            gains[name].append(float(ci["static_gain"]))  # type: ignore[arg-type]
            taus[name].append(float(ci["time_constant_s"]))  # type: ignore[arg-type]
            lo, hi = ci["gain_ci"]  # type: ignore[misc]
            covered[name] += int(lo <= GAIN <= hi)
            if name == "oe":
                sd_oe.append(float(ci["static_gain_sd"]))  # type: ignore[arg-type]
    err = {k: float(np.median(v)) / GAIN - 1.0 for k, v in gains.items()}
    tau_err = {k: float(np.median(v)) / TAU - 1.0 for k, v in taus.items()}
    assert err["ls"] < -0.15 and tau_err["ls"] < -0.15  # the equation-error bias (about -30 % here)
    for k in ("oe", "bj", "armax", "riv", "sriv"):  # the medians scatter by 3 % (gain), 6 % (tau)
        assert abs(err[k]) < 0.06 and abs(tau_err[k]) < 0.10, (k, err[k], tau_err[k])
    # 95 % intervals: the noise-model estimators and OE's sandwich cover the truth about 91-93 % of the time
    # at 200 samples (150 runs: OE 0.91, BJ 0.93, RIV 0.91; these 30 seeds: 24-27); SRIV's white-noise formula
    # does not (it ignores the drift: about 0.5, as OE's would), which is why it is not the design estimator
    for k in ("oe", "bj", "riv"):
        assert covered[k] >= 0.75 * n_runs, (k, covered[k])
    assert covered["sriv"] < covered["oe"]
    # the OE intervals' width (median claimed sd) against the Monte Carlo spread of the OE gains (robust: the
    # interquartile range / 1.349, the estimates have a heavy tail): at 200 samples the asymptotic sandwich is
    # about 30 % too narrow (0.69 here), a small-sample effect stated in docs/vo2.md
    q1, q3 = np.percentile(gains["oe"], [25, 75])
    assert 0.55 < float(np.median(sd_oe)) / ((q3 - q1) / 1.349) < 1.4


def test_order_choice_by_validation_fit_finds_the_delay() -> None:
    u, y = data(5, n=120)
    y2 = lfilter([0.0, 0.0, B0], [1.0, F1], u) + (y - lfilter([0.0, B0], [1.0, F1], u))  # same noise, k = 2
    orders = [(nf, 1, k) for nf in (1, 2) for k in (1, 2, 3)]
    assert identify_oe(u, y, orders).chosen.name == "oe111"
    assert identify_oe(u, y2, orders).chosen.name == "oe112"


def test_the_design_model_is_not_least_squares() -> None:
    """Fails if least squares is put back as the design model: on data where LS reads 27 % low (median of 8
    seeds, 200 samples), the design model's gain and time constant are within 10 % (measured: +6 %, +6 %; the
    median of 8 scatters by about 5 %) and its interval covers the truth in at least 6 of 8."""
    assert DESIGN_ESTIMATOR != "ls"
    g, t, ls, cover = [], [], [], 0
    for s in range(8):
        u, y = data(100 + s, n=200)
        out = unbiased_design_model(u + 36.0, y + 700.0, [(1, 1, 1), (2, 1, 1)], 0.5, TS, structure=(1, 1, 1))
        dm = out["design_model"]
        g.append(dm["static_gain_ml_min_per_w"])
        t.append(dm["time_constant_s"])
        cover += int(dm["gain_ci"][0] <= GAIN <= dm["gain_ci"][1])
        ls.append(next(e for e in out["estimators"] if e["method"] == "ls")["static_gain_ml_min_per_w"])
        assert dm["method"] == DESIGN_ESTIMATOR and len(dm["covariance"]) == len(dm["theta"])
    assert float(np.median(ls)) < 0.85 * GAIN
    assert float(np.median(g)) == pytest.approx(GAIN, rel=0.10)
    assert float(np.median(t)) == pytest.approx(TAU, rel=0.10)
    assert cover >= 6

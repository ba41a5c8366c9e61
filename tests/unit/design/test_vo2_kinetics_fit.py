"""The continuous-time VO2 kinetics fit on breaths (issue 15, design/vo2_kinetics_fit.py).

Checked against independent computations: the simulator's own kinetics (noise-free, the structure must be exact),
a Cholesky whitening of the drift-plus-noise covariance (the Kalman filter must equal it), the sampled step
response (the discretisation must reproduce it), and least squares on the same data (which reads the time
constant short: the design model must not be it).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import lfilter

from backend.domain.design import vo2_kinetics_fit as vk
from backend.domain.design.arx import identify_arx
from backend.domain.protocols import vo2_identification
from sim_devices.vo2.kinetics import Vo2Kinetics
from sim_devices.vo2.subjects import SUBJECTS

T = 20.0
T0 = 300.0


def _prbs(n: int = 100, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lev: list[int] = []
    level = 0
    while len(lev) < n:
        lev += [level] * int(rng.integers(2, 11))  # holds of 40-200 s, as the protocol's
        level = 1 - level
    return np.where(np.array(lev[:n]) == 1, 49.0, 24.5)


def _simulated_breaths(u: np.ndarray, period_s: float = 3.0) -> tuple[np.ndarray, np.ndarray, Vo2Kinetics]:
    """S_A's kinetics without noise, 300 s of passive walking then the PRBS, breaths of ``period_s``."""
    kin = Vo2Kinetics(replace(SUBJECTS["vo2_sa"].kinetics, drift_sd_ml_min=0.0))
    kin.reset(0.0, 0.0, True)
    dt, t, acc, n = 0.25, 0.0, 0.0, 0
    tb, yb = [], []
    for _ in range(int((T0 + u.size * T) / dt)):
        uk = 0.0 if t < T0 else float(u[min(int((t - T0) // T), u.size - 1)])
        kin.step(dt, uk, True)
        t += dt
        acc += kin.vo2_ml_min
        n += 1
        if n * dt >= period_s - 1e-9:
            tb.append(t)
            yb.append(acc / n)
            acc, n = 0.0, 0
    return np.array(tb), np.array(yb), kin


@pytest.fixture(scope="module")
def noise_free() -> tuple[np.ndarray, np.ndarray, np.ndarray, Vo2Kinetics]:
    u = _prbs()
    tb, yb, kin = _simulated_breaths(u)
    return u, tb, yb, kin


def test_structure_is_exact_on_the_simulators_kinetics(noise_free: tuple) -> None:
    """Noise-free, the fit recovers the kinetics' gain, phase-II time constant and delay: the model is the
    simulator's structure (a first-order model on 20 s averages reads them 7-16 % / 17-32 % low, docs/vo2.md)."""
    u, tb, yb, kin = noise_free
    sw = T0 + T * np.arange(u.size)
    f = vk.fit_vo2_kinetics(tb, yb, sw, u, T0, T0, loss="linear", noise_model=False, reject_outliers=False)
    p = kin.p
    assert f.gain == pytest.approx(p.gain_ml_min_per_w, rel=0.01)
    assert f.tau2_s == pytest.approx(p.tau2_s, rel=0.01)
    assert f.param("Td") == pytest.approx(p.delay2_s, abs=0.5)
    assert f.param("f") == pytest.approx(p.phase1_fraction_work, abs=0.02)


def test_the_design_model_is_not_least_squares(noise_free: tuple) -> None:
    """Fails if least squares is put back as the design model: on the same noise-free record least squares
    (arx111 on the 20 s averages, thesis eq. 2.14) reads the time constant more than 15 % short, the design model
    of ``vo2_identification`` (``DESIGN_MODEL_ESTIMATOR``) is within 3 % in gain and time constant, and carries
    the covariance the arming rule uses."""
    assert vo2_identification.DESIGN_MODEL_ESTIMATOR == "ct_kinetics"
    u, tb, yb, kin = noise_free
    p = kin.p
    k = np.arange(10, u.size)
    # the controller's samples: y(k) the mean over [(k-1)T, kT) of the breath-held signal
    ya = np.array([np.mean(np.interp(T0 + (kk - 1) * T + np.linspace(0.5, T - 0.5, 20), tb, yb)) for kk in k])
    ls = identify_arx(list(u[k]), list(ya), [(1, 1, 1)], split=0.5).best
    ls_tau = -T / math.log(-ls.A[1])
    assert ls_tau < 0.85 * p.tau2_s
    dm = vk.kinetics_design_model(tb, yb, None, u, T0, T, list(k), list(ya), 0.5, loss="linear",
                                  noise_model=False, reject_outliers=False)
    assert dm["method"] == "ct_kinetics"
    assert dm["static_gain_ml_min_per_w"] == pytest.approx(p.gain_ml_min_per_w, rel=0.03)
    assert dm["time_constant_s"] == pytest.approx(p.tau2_s, rel=0.03)
    assert dm["fit_pct"] > 95.0
    A, B = dm["A"], dm["B"]
    assert sum(B) / (1.0 + A[1]) == pytest.approx(dm["static_gain_ml_min_per_w"], rel=1e-3)
    assert len(dm["theta"]) == len(B) + 1 == len(dm["covariance"])


def test_discretisation_reproduces_the_sampled_step_response() -> None:
    theta = (450.0, 5.8, 140.0, 10.0, 0.2, 8.0, 0.0)
    A, B, k = vk.discretise(theta, T)
    s = vk.step_response(theta, T, n=30)
    d = lfilter(np.r_[np.zeros(k), B], A, np.ones(30))
    assert k == 1 and A[1] == pytest.approx(-math.exp(-T / 140.0))
    assert np.max(np.abs(d - s)) < 0.01 * 5.8  # within 1 % of the gain at every sample
    assert sum(B) / (1 + A[1]) == pytest.approx(5.8, rel=1e-9)
    th_d, P_d = vk.discrete_covariance(theta, np.diag([1.0, 0.1, 100.0, 4.0, 0.0025, 4.0, 1.0]), T)
    assert len(th_d) == 5 and np.all(np.linalg.eigvalsh(np.array(P_d)) > -1e-12)


def test_kalman_whitening_equals_the_cholesky_whitening() -> None:
    """The innovations of the OU-drift Kalman filter are ``L^-1 e`` with ``L L^T`` the covariance of the drift plus
    white noise at the same irregular times (an independent computation of the same whitening)."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.gamma(25.0, 3.0 / 25.0, size=60))
    sd_d, tau_d, sd_w = 12.0, 150.0, 17.0
    S = sd_d ** 2 * np.exp(-np.abs(t[:, None] - t[None, :]) / tau_d) + sd_w ** 2 * np.eye(t.size)
    e = rng.normal(size=t.size) * 20.0
    z_chol = np.linalg.solve(np.linalg.cholesky(S), e)
    z_kf = vk.innovations(e, vk.ou_filter(t, sd_d, tau_d, sd_w))
    assert np.allclose(z_kf, z_chol, rtol=1e-9, atol=1e-9)


def test_outliers_and_hyperventilation_are_found() -> None:
    rng = np.random.default_rng(5)
    t = np.cumsum(np.full(600, 3.0))
    y = 700.0 + rng.normal(size=t.size) * 15.0
    y[[50, 300]] *= (0.4, 1.8)  # artefact breaths (cough, swallow: thesis 5.3.3)
    out = vk.lamarra_outliers(y)
    assert out[50] and out[300] and out.sum() <= 10  # the artefacts, and at most their 4 neighbours each
    ve = 25.0 * (1.0 + 0.05 * rng.normal(size=t.size))
    ep = (t > 900) & (t < 950)
    ve[ep] *= 1.9  # a hyperventilation episode (VE x 1.9 for 50 s)
    hv = vk.hyperventilation_mask(t, ve)
    assert hv[ep].mean() > 0.9 and hv[t < 850].sum() <= 3

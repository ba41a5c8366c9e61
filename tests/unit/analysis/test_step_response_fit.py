"""The rise time read from a fitted step response (analysis/step_response_fit.py, issue 15) against the analytic
rise time of known responses, clean and with noise, and against the first-crossing reading it stands beside."""

from __future__ import annotations

import statistics

import numpy as np
import pytest
from scipy import signal

from backend.domain.analysis.step_response_fit import fitted_rise_time, second_order_step
from backend.domain.protocols.vo2_results import _rise

TS = 20.0
T = np.arange(21) * TS  # the control protocol's 400 s step, sampled every 20 s


def analytic_rise(wn: float, zeta: float) -> float:
    """10-90 % rise time of wn^2 / (s^2 + 2 zeta wn s + wn^2), from scipy's own step response (independent of
    eq. SR.1's closed form)."""
    t = np.linspace(0.0, 3000.0, 300001)
    _, y = signal.step(signal.lti([wn * wn], [1.0, 2.0 * zeta * wn, wn * wn]), T=t)
    return float(t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)])


@pytest.mark.parametrize(("wn", "zeta"), [(0.022, 1.2), (0.012, 0.7), (0.05, 3.0), (0.03, 0.4)])
def test_closed_form_matches_scipy_and_a_clean_response_gives_its_rise_time(wn: float, zeta: float) -> None:
    t = np.linspace(0.0, 1000.0, 2001)
    _, y = signal.step(signal.lti([wn * wn], [1.0, 2.0 * zeta * wn, wn * wn]), T=t)
    assert np.max(np.abs(second_order_step(t, 1.0, wn, zeta, 0.0) - y)) < 1e-6
    z = second_order_step(T, 1.0, wn, zeta, 10.0)
    fit = fitted_rise_time(list(z), TS)
    assert fit is not None and fit["rise_s"] is not None
    assert fit["rise_s"] == pytest.approx(analytic_rise(wn, zeta), rel=0.005)
    assert fit["damping"] == pytest.approx(zeta, rel=0.01)


def test_with_noise_the_fit_is_less_biased_than_the_first_crossings() -> None:
    """White noise of 10 % of the step on each 20 s sample (about the simulator's ensemble averages,
    residual RMS 0.03-0.11): the first crossings read early, the fit within a few %."""
    wn, zeta = 0.022, 1.2
    true = analytic_rise(wn, zeta)
    clean = second_order_step(T, 1.0, wn, zeta, 10.0)
    raw, fit = [], []
    for rep in range(60):
        z = clean + 0.1 * np.random.default_rng(rep).normal(size=T.size)
        z[0] = 0.0
        r = _rise(list(z), TS)
        f = fitted_rise_time(list(z), TS)
        assert f is not None
        raw.append(np.inf if r is None else r)
        fit.append(np.inf if f["rise_s"] is None else f["rise_s"])
    bias_raw = statistics.median(raw) / true - 1.0
    bias_fit = statistics.median(fit) / true - 1.0
    assert abs(bias_fit) < 0.06
    assert bias_raw < -0.08
    assert abs(bias_fit) < abs(bias_raw)


def test_a_response_that_stays_below_90_percent_has_no_rise_time() -> None:
    z = second_order_step(T, 0.8, 0.03, 1.0, 10.0)
    fit = fitted_rise_time(list(z), TS)
    assert fit is not None
    assert fit["rise_s"] is None
    assert fit["final_value"] == pytest.approx(0.8, abs=0.01)


def test_a_rise_past_the_window_is_flagged_and_missing_samples_are_left_out() -> None:
    z: list[float | None] = list(second_order_step(T, 1.0, 0.008, 1.0, 10.0))
    z[5] = None
    fit = fitted_rise_time(z, TS)
    assert fit is not None
    assert fit["n_samples"] == T.size - 1
    assert fit["beyond_window"] is True
    assert fit["rise_s"] == pytest.approx(analytic_rise(0.008, 1.0), rel=0.01)
    assert fitted_rise_time([0.0, 0.2, None, 0.5, 0.7], TS) is None

"""Hyperventilation as a measured disturbance in the VO2 kinetics fit (issue 15, design/vo2_kinetics_fit.py).

Synthetic breaths, written here and not with the simulator's episode model: the kinetics of the module, a slow
drift and breath noise, VCO2 following VO2 through a CO2-store lag, and hyperventilation episodes that raise VE,
VCO2 (much) and VO2 (less).  The fit without the regressor (the design model before) is far off; the fit with the
excess CO2 output as a second input recovers the gain and time constant; without episodes it changes nothing.
"""

from __future__ import annotations


import numpy as np
import pytest

from backend.domain.design import vo2_kinetics_fit as vk

T = 20.0
T0 = 300.0
GAIN, TAU2 = 6.0, 120.0
THETA = (700.0, GAIN, TAU2, 12.0, 0.2, 6.0, 0.0)


def _prbs(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lev: list[int] = []
    level = 0
    while len(lev) < n:
        lev += [level] * int(rng.integers(2, 11))
        level = 1 - level
    return np.where(np.array(lev[:n]) == 1, 50.0, 25.0)


def _record(seed: int, episodes: bool, n: int = 70) -> dict[str, np.ndarray]:
    """``n`` PRBS periods of breaths (~3 s): VO2 = kinetics + OU drift (10 ml/min, 120 s) + noise (15 ml/min);
    VCO2 = 0.85 lag_25s(VO2_metabolic) + correlated noise; VE = 0.03 VCO2_metabolic.  Episodes (every ~130 s,
    30-60 s, trapezoids with 6 s ramps): VO2 + 100-300 ml/min, VCO2 + 2.5 times that, VE x 1.8."""
    rng = np.random.default_rng(seed)
    u = _prbs(n, seed)
    sw = T0 + T * np.arange(u.size)
    tb = T0 - 30.0 + np.cumsum(rng.gamma(30.0, 3.0 / 30.0, size=int((n * T + 60) / 2.5)))
    tb = tb[tb < T0 + n * T]
    mid = tb - 1.5
    met = vk.model_output(THETA, mid, sw, np.diff(np.r_[0.0, u]), T0)
    met = met + vk.ou_sample_path(tb, 10.0, 120.0, rng)
    co2 = 0.85 * (met[0] + vk.lowpass_irregular(tb, met - met[0], 25.0))
    level = np.zeros(tb.size)
    amp = np.zeros(tb.size)
    if episodes:
        ts = T0 + rng.uniform(0, 60)
        while ts < tb[-1]:
            dur = rng.uniform(30.0, 60.0)
            a = rng.uniform(100.0, 300.0)
            e = np.clip(np.minimum((tb - ts) / 6.0, (ts + dur - tb) / 6.0), 0.0, 1.0)
            level = np.maximum(level, e)
            amp += a * e
            ts += dur + rng.exponential(90.0)
    n1, n2 = rng.normal(size=(2, tb.size))
    vo2 = met + amp + 15.0 * n1
    vco2 = co2 + 2.5 * amp + 15.0 * 0.85 * (0.8 * n1 + 0.6 * n2)
    ve = 0.03 * co2 * (1.0 + 0.8 * level) * (1.0 + 0.04 * rng.normal(size=tb.size))
    return {"t": tb, "vo2": vo2, "vco2": vco2, "ve": ve, "u": u, "sw": sw}


def test_excess_co2_regressor_removes_the_hyperventilation_bias() -> None:
    """Fails on the old code: the fit without the regressor reads the gain 51 % low here (seeds 1, 4, 5 of the
    same generator: -22 / -60 / +45 %, the regressor's fit +5 / +13 / +11 %; ~3 s each, so one seed in CI)."""
    r = _record(2, episodes=True)
    old = vk.fit_vo2_kinetics(r["t"], r["vo2"], r["sw"], r["u"], T0, T0, ve=r["ve"], detect_hyperventilation=False)
    new, info = vk.fit_with_excess_co2(r["t"], r["vo2"], r["vco2"], r["ve"], r["sw"], r["u"], T0, T0,
                                       detect_hyperventilation=False)
    assert abs(old.gain / GAIN - 1.0) > 0.25  # the design model before
    assert info["used"] and info["log_likelihood_gain"] > info["bic_penalty"]
    assert new.gain == pytest.approx(GAIN, rel=0.10)
    assert new.tau2_s == pytest.approx(TAU2, rel=0.25)
    lo, hi = new.ci("K")
    assert lo <= GAIN <= hi
    # the regressor's gain: the episode's VO2 excess per ml/min of excess CO2, 1 / (2.5 - 0.85) = 0.61
    assert info["gain_ml_min_per_ml_min"][0] == pytest.approx(1.0 / (2.5 - 0.85), rel=0.2)


def test_without_episodes_the_fit_is_unchanged() -> None:
    r = _record(3, episodes=False)
    old = vk.fit_vo2_kinetics(r["t"], r["vo2"], r["sw"], r["u"], T0, T0, ve=r["ve"], detect_hyperventilation=False)
    new, info = vk.fit_with_excess_co2(r["t"], r["vo2"], r["vco2"], r["ve"], r["sw"], r["u"], T0, T0,
                                       detect_hyperventilation=False)
    assert not info["used"]
    assert new.theta == old.theta
    assert new.gain == pytest.approx(GAIN, rel=0.2)

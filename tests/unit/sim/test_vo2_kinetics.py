"""VO2 kinetics of the virtual subjects (thesis 5.2.3) and S_A's consistency with thesis eq. 5.2."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import curve_fit, least_squares

from sim_devices.vo2.kinetics import (
    KineticsParams,
    Vo2Kinetics,
    steady_state_vo2_ml_min,
    thesis_eq_5_2_static_gain_ml_kg_min_per_w,
    thesis_eq_5_2_time_constant_s,
)
from sim_devices.vo2.subjects import SUBJECTS, draw_subject

SA = SUBJECTS["vo2_sa"].kinetics.noiseless()


def run(
    p: KineticsParams,
    work_rate: float | Callable[[float], float],
    t_end_s: float,
    dt: float = 1.0,
    walking: bool | Callable[[float], bool] = True,
    start_walking: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Noiseless response: work_rate(t) and walking(t) callables or constants; returns t, VO2, VCO2, HR."""
    k = Vo2Kinetics(p)
    k.reset(0.0, 0.0, start_walking)
    wr = work_rate if callable(work_rate) else (lambda t, c=work_rate: c)
    wk = walking if callable(walking) else (lambda t, c=walking: c)
    n = round(t_end_s / dt)
    t = np.arange(1, n + 1) * dt
    out = np.empty((n, 3))
    for i in range(n):
        t0 = i * dt
        k.step(dt, wr(t0), wk(t0))
        out[i] = (k.vo2_ml_min, k.vco2_ml_min, k.hr_bpm)
    return t, out[:, 0], out[:, 1], out[:, 2]


def test_units_inferred_from_eq_5_2() -> None:
    # 0.01127 / (1 - 0.8602) = 0.0806 ml/kg/min per W; pole 0.8602 at 20 s is a 132.8 s time constant
    assert thesis_eq_5_2_static_gain_ml_kg_min_per_w() == pytest.approx(0.08062, abs=1e-4)
    assert thesis_eq_5_2_time_constant_s() == pytest.approx(132.8, abs=0.1)
    # S_A (72 kg, Table 5.1) then has 5.80 ml/min per W
    assert SUBJECTS["vo2_sa"].kinetics.gain_ml_min_per_w == pytest.approx(0.08062 * 72, rel=1e-3)


def test_steady_state_gain_and_phase_iii() -> None:
    base = steady_state_vo2_ml_min(SA, 0.0, True)
    assert base == pytest.approx(SA.vo2_rest_ml_min + SA.walking_vo2_ml_min)
    _t, vo2, _, _ = run(SA, 30.0, 1500.0)
    # phase III: after > 10 time constants VO2 has settled to the rest + walking + gain * W
    assert vo2[-1] - base == pytest.approx(SA.gain_ml_min_per_w * 30.0, rel=1e-3)
    assert abs(vo2[-1] - vo2[-100]) < 0.01
    assert vo2[-1] == pytest.approx(steady_state_vo2_ml_min(SA, 30.0, True), rel=1e-4)


def test_phase_ii_time_constant_and_delay_recovered_by_a_fit() -> None:
    """Fit thesis eq. 5.1 (with the phase-I share and the transport delay) to a noiseless step response."""
    p = replace(SA, tau2_s=97.0, delay2_s=14.0)
    t, vo2, _, _ = run(p, 40.0, 1200.0, dt=0.5)
    y = vo2 - steady_state_vo2_ml_min(p, 0.0, True)
    f, tau1 = p.phase1_fraction_work, p.tau1_s

    def model(t: np.ndarray, gain: float, tau2: float, delay: float) -> np.ndarray:
        ph2 = np.where(t > delay, 1.0 - np.exp(-(t - delay) / tau2), 0.0)
        return gain * 40.0 * (f * (1.0 - np.exp(-t / tau1)) + (1.0 - f) * ph2)

    (gain, tau2, delay), _ = curve_fit(model, t, y, p0=[4.0, 60.0, 5.0])
    assert tau2 == pytest.approx(97.0, rel=0.01)
    assert delay == pytest.approx(14.0, abs=0.6)
    assert gain == pytest.approx(p.gain_ml_min_per_w, rel=0.005)


def test_phase_i_cardiodynamic_jump_from_rest_but_little_between_work_rates() -> None:
    p = SA
    # rest -> walking at t = 0: within the phase-II delay only phase I has moved
    t, vo2, _, _ = run(p, 0.0, 60.0, dt=0.5, walking=True, start_walking=False)
    i = int(np.searchsorted(t, p.delay2_s - 1.0))
    rise = vo2[i] - p.vo2_rest_ml_min
    expect = p.phase1_fraction_walk * p.walking_vo2_ml_min * (1 - math.exp(-t[i] / p.tau1_s))
    assert rise == pytest.approx(expect, rel=0.02)
    assert rise > 0.2 * p.walking_vo2_ml_min  # the abrupt phase I of thesis Fig. 5.1
    # walking 0 W -> 40 W: the early share is only phase1_fraction_work (Whipp: less apparent)
    t, vo2, _, _ = run(p, 40.0, 60.0, dt=0.5)
    early = vo2[i] - steady_state_vo2_ml_min(p, 0.0, True)
    share = early / (p.gain_ml_min_per_w * 40.0)
    assert share == pytest.approx(p.phase1_fraction_work * (1 - math.exp(-t[i] / p.tau1_s)), rel=0.02)
    assert share < 0.7 * rise / p.walking_vo2_ml_min


def test_slow_component_only_above_threshold() -> None:
    """Below the threshold the response is linear in W at every instant; above it VO2 exceeds that."""
    p = SA
    thr = p.threshold_work_rate_w
    base = steady_state_vo2_ml_min(p, 0.0, True)
    t, v_low, _, _ = run(p, 0.4 * thr, 1800.0)
    t, v_mid, _, _ = run(p, 0.95 * thr, 1800.0)
    above = thr + 30.0
    t, v_high, _, _ = run(p, above, 1800.0)
    # superposition below the threshold: no slow component at any time
    assert np.allclose((v_mid - base) / 0.95, (v_low - base) / 0.4, rtol=1e-9, atol=1e-9)
    # above: the excess over the linear extrapolation ("VO2 recorded exceeds that predicted from extrapolation
    # from the relationship at moderate intensity", thesis 5.2.3) is delayed, then grows slowly
    excess = v_high - (base + (v_low - base) * above / (0.4 * thr))
    amp = p.slow_gain_ml_min_per_w * 30.0

    def at(s: float) -> float:
        return float(excess[int(np.searchsorted(t, s))])

    assert abs(at(90.0)) < 1e-6 * amp  # within the slow component's delay
    assert 0.4 * amp < at(360.0) < 0.8 * amp
    assert at(900.0) > 0.9 * amp
    assert at(1790.0) == pytest.approx(amp, rel=0.01)
    assert at(900.0) - at(360.0) > 0.2 * amp  # still rising long after phase II (tau2) has settled


def test_vo2_peak_is_a_ceiling_and_hr_stays_below_max() -> None:
    p = SA
    _t, vo2, _vco2, hr = run(p, 2000.0, 1500.0)
    assert vo2.max() <= p.vo2_peak_ml_min
    assert vo2[-1] > 0.97 * p.vo2_peak_ml_min
    assert hr.max() <= p.hr_max_bpm + 1e-9


def test_vco2_slower_than_vo2_and_hr_faster() -> None:
    p = SA
    t, vo2, vco2, hr = run(p, 40.0, 1500.0, dt=0.5)

    def t63(x: np.ndarray) -> float:
        x = x - x[0]
        return float(t[int(np.argmax(x >= 0.63 * x[-1]))])

    assert t63(vco2) > t63(vo2) + 15.0  # CO2 stores: slower (thesis 5.2.3)
    assert t63(hr) < t63(vo2) - 30.0  # cardiac output leads VO2 (thesis 5.2.3, [132])
    assert vco2[-1] / vo2[-1] == pytest.approx(0.84, abs=0.03)  # RER in light exercise


def _average_20s(vo2: np.ndarray, dt: float) -> np.ndarray:
    m = round(20.0 / dt)
    n = vo2.size // m
    return vo2[: n * m].reshape(n, m).mean(axis=1)


def test_sa_consistent_with_eq_5_2_at_20_s() -> None:
    """S_A's 20 s-averaged step response is the first-order, one-sample-delay shape of eq. 5.2."""
    p = SA
    _t, vo2, _, _ = run(p, 1.0, 1600.0, dt=0.5)  # unit step of work rate at t = 0 while walking
    y = _average_20s(vo2 - steady_state_vo2_ml_min(p, 0.0, True), 0.5)
    k = np.arange(1, y.size + 1)  # sample k is the average over [20(k-1), 20k)

    def resid(th: np.ndarray) -> np.ndarray:
        a, b = th
        return b * (1 - a**k) / (1 - a) - y  # eq. 5.2 form: y(k) = a y(k-1) + b u(k-1)

    a, b = least_squares(resid, [0.8, 1.0]).x
    assert a == pytest.approx(0.8602, abs=0.01)
    assert b / 72.0 == pytest.approx(0.01127, rel=0.1)
    assert b / (1 - a) == pytest.approx(p.gain_ml_min_per_w, rel=0.01)


def _ls_arx1(y: np.ndarray, u: np.ndarray, k: int) -> tuple[float, float, float]:
    """Equation-error ARX (na=1, nb1=1, delay k) by least squares (eq. 2.14), and its simulation fit (eq.
    2.15).
    """
    yd, ud = y - y.mean(), u - u.mean()
    phi = np.column_stack([-yd[k - 1 : -1], ud[: yd.size - k]])
    a1, b0 = np.linalg.lstsq(phi, yd[k:], rcond=None)[0]
    ys = np.zeros_like(yd)
    for t in range(k, yd.size):
        ys[t] = -a1 * ys[t - 1] + b0 * ud[t - k]
    fit = 100 * (1 - np.linalg.norm(yd[k:] - ys[k:]) / np.linalg.norm(yd[k:] - yd[k:].mean()))
    return float(a1), float(b0), float(fit)


def test_sa_least_squares_arx111_on_prbs_noiseless() -> None:
    """ARX on noiseless 20 s data of a PRBS 25-50 % experiment: arx111 lands near eq. 5.2 and beats arx112.

    Sample convention: ``u(k)`` is the reference held over ``[20k, 20k + 20)``, ``y(k)`` the average over
    ``[20(k-1), 20k)`` (Fig. 5.2's ZOH output at ``20k``), so the averaging alone is the one sample of delay.
    """
    p = SA
    rng = np.random.default_rng(11)
    levels: list[int] = []
    level = 0
    while len(levels) < 150:  # holds of 2..10 samples (40..200 s, the longest near the rise time, 5.3.4)
        levels += [level] * int(rng.integers(2, 11))
        level = 1 - level
    u = np.where(np.array(levels[:150]) == 1, 60.0, 30.0)  # 25 % and 50 % of S_A's 120 W
    _t, vo2, _, _ = run(p, lambda t: u[min(int(t // 20.0), u.size - 1)], 150 * 20.0, dt=0.5)
    windows = _average_20s(vo2, 0.5)  # windows[j] = average over [20 j, 20 j + 20) = y(j + 1)
    # aligned samples y(i), u(i) for i = 10 .. 139 (the first 200 s walk from 0 W to the PRBS levels)
    y_s = windows[9:139]
    u_s = u[10:140]
    a1, b0, fit1 = _ls_arx1(y_s, u_s, 1)
    _, _, fit2 = _ls_arx1(y_s, u_s, 2)
    # equation-error least squares on a structure that is not exactly the plant's is biased a little
    # (measured: a1 = -0.826, b0 = 0.0125 ml/kg/min/W, static gain 11 % low); the step-response fit above is
    # tight
    assert -a1 == pytest.approx(0.8602, abs=0.04)
    assert b0 / 72.0 == pytest.approx(0.01127, rel=0.15)
    assert b0 / (1 + a1) == pytest.approx(p.gain_ml_min_per_w, rel=0.15)
    assert fit1 > fit2  # k = 1 beats k = 2, as in Table 5.2 (42.5 vs 33.2 for S_A)


def test_day_to_day_variation_is_seeded_and_small() -> None:
    base = SUBJECTS["vo2_sa"]
    a = draw_subject(base, np.random.default_rng(5))
    b = draw_subject(base, np.random.default_rng(5))
    c = draw_subject(base, np.random.default_rng(6))
    assert a == b and a != c
    gains = [draw_subject(base, np.random.default_rng(s)).kinetics.gain_ml_min_per_w for s in range(200)]
    assert np.mean(gains) == pytest.approx(base.kinetics.gain_ml_min_per_w, rel=0.02)
    assert np.std(gains) / np.mean(gains) == pytest.approx(0.04, abs=0.01)
    # the clinic's record is respected
    d = draw_subject(base, np.random.default_rng(5), patient={"body_mass_kg": 80.0, "max_work_rate_w": 60.0})
    assert d.body_mass_kg == 80.0
    assert d.max_work_rate_w == base.max_work_rate_w  # the record's maximum is a measurement, not the truth
    assert d.kinetics.vo2_rest_ml_min == pytest.approx(a.kinetics.vo2_rest_ml_min * 80.0 / 72.0)
    e = draw_subject(base, np.random.default_rng(5), patient={"true_max_work_rate_w": 60.0})
    assert e.kinetics.threshold_work_rate_w == pytest.approx(0.62 * 60.0)


def test_disturbance_has_the_stated_sd() -> None:
    p = replace(SUBJECTS["vo2_sc"].kinetics, drift_sd_ml_min=20.0, drift_tau_s=100.0)
    k = Vo2Kinetics(p, np.random.default_rng(2))
    k.reset(0.0, 0.0, True)
    d = []
    for _ in range(100_000):
        k.step(1.0, 0.0, True)
        d.append(k.drift)
    d = np.array(d)
    assert d.std() == pytest.approx(20.0, rel=0.1)
    lag = int(100 / 1.0)
    r = np.corrcoef(d[:-lag], d[lag:])[0, 1]
    assert r == pytest.approx(math.exp(-1.0), abs=0.08)

"""Work-rate arithmetic (thesis 4.3.3-4.3.8): segment powers, eq. 4.32, the filter, offset and biases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import signal

from backend.domain.analysis.lokomat_geometry import LOKOMAT_GEOMETRY, segment_angles
from backend.domain.analysis.passive_force_model import PassiveCalibration, calibrate_passive_model
from backend.domain.analysis.work_rate import (
    FORCE_CHANNELS,
    LEGS,
    FirstOrderLowPass,
    WorkRateEstimator,
    estimate_offline,
    expected_abs_w,
    expected_estimate_bias_w,
    internal_force_bias_w,
    interval_segment_powers_w,
    passive_offset_w,
    rectification_corrected_w,
    rise_time_s,
    segment_active_powers_w,
    total_work_rate_w,
)
from backend.domain.design.static_maps import FourierMap, default_candidates

finite = st.floats(-200, 200, allow_nan=False)


def test_rise_time_matches_thesis_and_scipy_step_response() -> None:
    """Thesis 4.3.7: 1.2 rad/s, rise time 1.8 s.  Check 10-90 % against scipy's continuous step response."""
    assert rise_time_s(1.2) == pytest.approx(1.8, abs=0.05)
    t = np.linspace(0, 10, 20001)
    _, y = signal.step(([1.2], [1.0, 1.2]), T=t)
    t10, t90 = t[np.argmax(y >= 0.1)], t[np.argmax(y >= 0.9)]
    assert rise_time_s(1.2) == pytest.approx(t90 - t10, abs=1e-3)
    f = FirstOrderLowPass(1.2)
    ys = [f.update(1.0, 0.2) for _ in range(50)]
    assert ys[-1] == pytest.approx(float(np.interp(10.0, t, y)), abs=1e-9)  # ZOH exact for a step


def test_filter_is_exact_under_irregular_intervals() -> None:
    a, b = FirstOrderLowPass(), FirstOrderLowPass()
    a.update(7.0, 0.3)
    b.update(7.0, 0.1)
    b.update(7.0, 0.2)
    assert a.y == pytest.approx(b.y, abs=1e-15)


def test_absolute_sum_eq_4_32() -> None:
    assert total_work_rate_w([3.0, -2.0, 0.5, -0.5]) == 6.0


def test_interval_power_is_work_over_the_interval() -> None:
    """Discrete eqs. 4.3-4.4: for constant forces the interval power tends to ``sum F dx / dt`` (eq. 4.1),
    with a second-order error, and equals continuous eqs. 4.9-4.10 at the mid-interval state."""
    th, tk, vh, vk = 0.12, 0.4, 1.1, -2.5
    df1, df2 = 35.0, -20.0
    t1, t2 = segment_angles(th, tk)
    cont = segment_active_powers_w(df1, df2, 0.0, 0.0, t1, t2, vh, vh - vk)
    errs = []
    for dt in (0.2, 0.1):
        a = (th - 0.5 * vh * dt, tk - 0.5 * vk * dt)
        b = (th + 0.5 * vh * dt, tk + 0.5 * vk * dt)
        up, low = interval_segment_powers_w(a[0], a[1], df1, df2, b[0], b[1], df1, df2, dt)
        assert (up, low) == pytest.approx(cont, abs=1e-12)
        g = LOKOMAT_GEOMETRY
        (a1, a2), (b1, b2) = segment_angles(*a), segment_angles(*b)
        work = df1 * (g.hip_actuator_length_m(b1) - g.hip_actuator_length_m(a1))
        work += df2 * (g.knee_actuator_length_m(b1, b2) - g.knee_actuator_length_m(a1, a2))
        errs.append(abs(up + low - work / dt))
    assert errs[1] < 0.05
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.1)


def test_passive_offset_is_the_mean_eq_4_41() -> None:
    assert passive_offset_w([1.0, 2.0, 6.0, float("nan")]) == pytest.approx(3.0)
    with pytest.raises(ValueError):
        passive_offset_w([])


def test_internal_force_bias_eq_4_40_hand_cases() -> None:
    assert internal_force_bias_w(5.0, 3.0, 0.0) == 0.0
    assert internal_force_bias_w(5.0, -1.0, 2.0) == pytest.approx(7 + 3 - 5 - 1)
    assert internal_force_bias_w(0.0, 0.0, 1.5) == pytest.approx(3.0)  # passive: pure distortion 2|X|


@given(finite, finite, finite)
def test_internal_force_bias_within_two_x(up: float, low: float, x: float) -> None:
    b = internal_force_bias_w(up, low, x)
    assert -2 * abs(x) - 1e-9 <= b <= 2 * abs(x) + 1e-9
    # without moduli the interaction term cancels (footnote 4)
    assert (up + x) + (low - x) == pytest.approx(up + low, abs=1e-9)


def test_expected_abs_against_monte_carlo() -> None:
    rng = np.random.default_rng(0)
    e = rng.standard_normal(400_000)
    for p, s in [(0.0, 2.0), (1.5, 2.0), (6.0, 2.0), (-3.0, 1.0)]:
        assert expected_abs_w(p, s) == pytest.approx(float(np.abs(p + s * e).mean()), rel=5e-3)
    assert expected_abs_w(0.0, 1.0) == pytest.approx(math.sqrt(2 / math.pi))


def test_expected_estimate_bias_limits() -> None:
    sd = [2.0, 3.0, 2.0, 3.0]
    assert expected_estimate_bias_w([0.0] * 4, sd) == pytest.approx(0.0, abs=1e-12)
    offset = sum(expected_abs_w(0.0, s) for s in sd)
    assert expected_estimate_bias_w([100.0] * 4, sd) == pytest.approx(-offset, rel=1e-6)
    mid = expected_estimate_bias_w([2.0] * 4, sd)
    assert -offset < mid < 0.0


@given(st.floats(0.0, 40.0), st.floats(0.2, 5.0))
def test_rectification_correction_inverts_folded_mean(p: float, s: float) -> None:
    noise = expected_abs_w(0.0, s)
    assert rectification_corrected_w(expected_abs_w(p, s), noise) == pytest.approx(p, abs=2e-3 * s + 1e-9)


def test_rectification_correction_zero_at_or_below_passive_level() -> None:
    assert rectification_corrected_w(1.0, 2.0) == 0.0
    assert rectification_corrected_w(5.0, 0.0) == 5.0


def _synthetic_session(n: int = 900, seed: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
    """Passive forces from known Fourier maps plus noise, on a gait-like motion at 5 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.2 + 0.004 * rng.standard_normal(n)
    maps = {}
    values: dict[str, np.ndarray] = {}
    for i, leg in enumerate(LEGS):
        p = (t / 1.85 + 0.5 * i) % 1.0
        th = 0.1 + 0.34 * np.cos(2 * np.pi * (p - 0.92))
        tk = 0.05 + 1.07 * np.exp(4 * (np.cos(2 * np.pi * (p - 0.72)) - 1))
        values[leg.hip_angle], values[leg.knee_angle] = th, tk
        for c in (leg.hip_force, leg.knee_force):
            maps[c] = FourierMap(2, tuple(rng.uniform(-200, 200, 9)))
            values[c] = maps[c].predict(th, tk) + 5.0 * rng.standard_normal(n)
    return t, values, maps


def test_step_object_equals_offline_vectorised_estimate_with_gaps() -> None:
    t, values, maps = _synthetic_session()
    values["left_knee_force_n"][100] = float("nan")  # a gap
    t[400:] += 3.0  # a pause longer than max_gap_s
    est = WorkRateEstimator(maps, offset_w=2.5)
    step = []
    for i in range(t.size):
        r = est.update(float(t[i]), {c: float(a[i]) for c, a in values.items()})
        if r is not None:
            step.append((r.t_s, r.raw_w, r.filtered_w, r.estimate_w, *r.segments_w))
    off = estimate_offline(maps, t, values, offset_w=2.5)
    s = np.array(step)
    assert s.shape[0] == off["t_s"].size == t.size - 1 - 2 - 1
    assert np.allclose(s[:, 0], off["t_s"])
    assert np.allclose(s[:, 1], off["raw_w"], atol=1e-9)
    assert np.allclose(s[:, 2], off["filtered_w"], atol=1e-9)
    assert np.allclose(s[:, 3], off["estimate_w"], atol=1e-9)
    assert np.allclose(s[:, 4:], off["segments_w"], atol=1e-9)


def test_missing_channel_returns_none() -> None:
    t, values, maps = _synthetic_session(n=5)
    est = WorkRateEstimator(maps)
    sample = {c: float(a[0]) for c, a in values.items()}
    assert est.update(0.0, sample) is None
    del sample["right_hip_force_n"]
    assert est.update(0.2, sample) is None
    with pytest.raises(ValueError):
        WorkRateEstimator({c: maps[c] for c in FORCE_CHANNELS[:3]})


def test_calibration_recovers_known_maps_and_serialises() -> None:
    t, values, maps = _synthetic_session(n=1200, seed=3)
    cal = calibrate_passive_model(t, values, candidates=default_candidates(range(1, 5), range(2, 7), range(1, 5)))
    # noise sd 5 N on forces of sd ~100-300 N: each drive's validation fit near its noise limit
    for leg in LEGS:
        for c in (leg.hip_force, leg.knee_force):
            clean = maps[c].predict(values[leg.hip_angle], values[leg.knee_angle])
            s_sig = clean[600:].std()
            assert cal.model.fit_pct[c] == pytest.approx(100 * (1 - 5.0 / math.hypot(s_sig, 5.0)), abs=1.5)
    # offset (eq. 4.41) equals the mean apparent power over the validation half
    off = estimate_offline(cal.model, t[600:], {c: a[600:] for c, a in values.items()})
    assert cal.offset_w == pytest.approx(float(off["raw_w"].mean()), rel=1e-9)
    assert sum(cal.segment_mean_abs_w) == pytest.approx(cal.offset_w, rel=1e-9)
    again = PassiveCalibration.from_dict(json.loads(json.dumps(cal.to_dict())))
    assert again.offset_w == cal.offset_w and again.summary() == cal.summary()
    probe = {c: float(a[700]) for c, a in values.items()}
    assert again.model.forces_n(probe) == pytest.approx(cal.model.forces_n(probe), abs=1e-9)
    assert set(cal.summary()) == {"type", "order", "fit_pct"}


def test_geometry_default_is_documented_constants() -> None:
    d = LOKOMAT_GEOMETRY.to_dict()
    assert d["l1_m"] == 0.28 and d["d2_m"] == 0.07

"""Breath-by-breath averaging of thesis Fig. 5.2 and the ideal response of eq. 2.22 (known sequences, by
hand).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.domain.analysis.vo2_averaging import (
    AveragedSample,
    BreathAverager,
    IdealResponse,
    average_breaths,
    ideal_response,
)

# thesis eq. 5.3: A_m for a rise time of 200 s and damping 0.9 at a 20 s sample time
AM_EQ_5_3 = [1.0, -1.5283, 0.5933]


def _step_all(
    breaths: Sequence[tuple[float, float]], period_s: float = 20.0, t_end: float | None = None, **kw: Any
) -> list[AveragedSample]:
    avg = BreathAverager(period_s, 0.0, **kw)
    out = avg.add_breaths(breaths)
    if t_end is not None:
        out += avg.update(t_end)
    return out


def test_integral_average_by_hand() -> None:
    # breaths at 3, 7, 12 s (300, 400, 500 ml/min), then 26 s (700) and 33 s (200).
    breaths = [(3.0, 300.0), (7.0, 400.0), (12.0, 500.0), (26.0, 700.0), (33.0, 200.0)]
    out = _step_all(breaths, t_end=40.0)
    assert [s.t_s for s in out] == [20.0, 40.0]
    # window 1 [0, 20): nothing held before 3 s; 300 for 4 s, 400 for 5 s, 500 for 8 s -> covered 17 s
    assert out[0].value == pytest.approx((300 * 4 + 400 * 5 + 500 * 8) / 17.0)
    assert out[0].coverage_s == pytest.approx(17.0)
    assert out[0].n_breaths == 3
    # window 2 [20, 40): 500 held 20..26, 700 for 26..33, 200 for 33..40
    assert out[1].value == pytest.approx((500 * 6 + 700 * 7 + 200 * 7) / 20.0)
    assert out[1].n_breaths == 2


def test_breath_mean_mode_by_hand() -> None:
    breaths = [(3.0, 300.0), (7.0, 400.0), (12.0, 500.0), (26.0, 700.0), (33.0, 200.0)]
    out = _step_all(breaths, t_end=60.0, mode="breath_mean")
    assert out[0].value == pytest.approx(400.0)
    assert out[1].value == pytest.approx(450.0)
    assert out[2].value is None  # no breath arrived in [40, 60)
    _t, v, n = average_breaths(
        [b[0] for b in breaths], [b[1] for b in breaths], t_end_s=60.0, mode="breath_mean"
    )
    assert v[:2] == pytest.approx([400.0, 450.0]) and math.isnan(v[2])
    assert list(n) == [3, 2, 0]


def test_constant_signal_at_irregular_breaths_averages_to_itself() -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(1.5, 6.0, size=200))
    v = np.full_like(t, 812.5)
    te, y, _ = average_breaths(t, v, t0_s=20.0, period_s=20.0)
    assert np.allclose(y, 812.5)
    assert te[0] == 40.0


def test_breath_exactly_on_a_boundary_starts_the_next_period() -> None:
    out = _step_all([(5.0, 100.0), (20.0, 300.0), (30.0, 500.0)], t_end=40.0)
    assert out[0].value == pytest.approx(100.0) and out[0].n_breaths == 1
    assert out[1].value == pytest.approx((300 * 10 + 500 * 10) / 20.0) and out[1].n_breaths == 2


def test_adjustable_period_two_halves_make_the_whole() -> None:
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(1.0, 5.0, size=300))
    v = 500 + 100 * np.sin(t / 60.0) + rng.normal(0, 30, size=t.size)
    te20, y20, _ = average_breaths(t, v, period_s=20.0, t0_s=10.0)
    te10, y10, _ = average_breaths(t, v, period_s=10.0, t0_s=10.0)
    # once everything is covered (from the first breath on), the 20 s mean is the mean of its two 10 s halves
    full = te20 - 20.0 >= t[0]
    pairs = 0.5 * (y10[0::2][: len(y20)] + y10[1::2][: len(y20)])
    assert np.allclose(y20[full], pairs[full])
    assert te10[1] - te10[0] == 10.0


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.3, 9.0), min_size=2, max_size=60),
    st.lists(st.floats(100.0, 3000.0), min_size=60, max_size=60),
    st.sampled_from([None, 6.0]),
    st.sampled_from(["integral", "breath_mean"]),
    st.sampled_from([10.0, 20.0, 30.0]),
)
def test_step_object_matches_batch(
    gaps: list[float], values: list[float], max_hold: float | None, mode: str, period: float
) -> None:
    t = np.cumsum(gaps)
    v = np.asarray(values[: t.size])
    t_end = float(t[-1]) + 25.0
    out = _step_all(list(zip(t, v)), period_s=period, t_end=t_end, max_hold_s=max_hold, mode=mode)
    te, y, n = average_breaths(t, v, period_s=period, t_end_s=t_end, max_hold_s=max_hold, mode=mode)
    assert [s.t_s for s in out] == pytest.approx(list(te))
    got = np.array([np.nan if s.value is None else s.value for s in out])
    assert np.allclose(got, y, equal_nan=True, rtol=1e-9, atol=1e-9)
    assert [s.n_breaths for s in out] == list(n)


def test_silent_analyser_is_a_gap_with_max_hold() -> None:
    breaths = [(2.0, 400.0), (5.0, 420.0)]
    thesis = _step_all(breaths, t_end=60.0)  # thesis reading: the last breath is held for ever
    assert [s.value for s in thesis] == pytest.approx([(400 * 3 + 420 * 15) / 18.0, 420.0, 420.0])
    guarded = _step_all(breaths, t_end=60.0, max_hold_s=10.0)
    assert guarded[0].value == pytest.approx((400 * 3 + 420 * 10) / 13.0)  # 13 s covered >= half the period
    assert guarded[1].value is None and guarded[2].value is None


def test_late_breath_is_taken_as_arriving_now() -> None:
    avg = BreathAverager(20.0)
    avg.add_breath(4.0, 100.0)
    avg.update(10.0)
    avg.add_breath(8.0, 300.0)  # stamped before the time already integrated
    out = avg.update(20.0)
    assert avg.late_breaths == 1
    assert out[0].value == pytest.approx((100 * 6 + 300 * 10) / 16.0)


def test_ideal_response_of_eq_5_3_hand_computed_and_rise_time() -> None:
    r = np.r_[0.0, np.ones(60)]
    y = ideal_response(r, AM_EQ_5_3, delay_samples=1, y0=0.0)
    lam = sum(AM_EQ_5_3)  # eq. 2.23 with B^- = 1: A_m(1) = 0.065
    assert lam == pytest.approx(0.065)
    # y(k) = 1.5283 y(k-1) - 0.5933 y(k-2) + lam r(k-1)
    assert y[:5] == pytest.approx(
        [0.0, 0.0, lam, 1.5283 * lam + lam, 1.5283 * (2.5283 * lam) - 0.5933 * lam + lam]
    )
    assert y[-1] == pytest.approx(1.0, abs=1e-5)  # unit static gain: zero steady-state error (5.4.4)

    def cross(level: float) -> float:
        i = int(np.argmax(y >= level))
        return 20.0 * (i - 1 + (level - y[i - 1]) / (y[i] - y[i - 1]))

    # thesis 5.3.5: rise time 200 s.  The printed A_m gives a 10-90 % rise time of 198.8 s
    assert cross(0.9) - cross(0.1) == pytest.approx(200.0, abs=5.0)
    assert y.max() < 1.01  # damping 0.9: overshoot about 0.15 %


def test_ideal_response_step_object_matches_lfilter_from_a_steady_state() -> None:
    rng = np.random.default_rng(3)
    r = 450.0 + np.repeat(rng.choice([0.0, 150.0, 300.0], size=12), 8)
    batch = ideal_response(r, AM_EQ_5_3, delay_samples=1, y0=450.0)
    step = IdealResponse(AM_EQ_5_3, delay_samples=1, y0=450.0)
    seq = [step.step(x) for x in r]
    assert np.allclose(seq, batch, atol=1e-9)
    # before the reference leaves its first value the ideal response stays at the passive VO2 (thesis 5.3.6)
    assert seq[0] == pytest.approx(450.0)


def test_ideal_response_rejects_non_monic_am() -> None:
    with pytest.raises(ValueError):
        IdealResponse([2.0, -1.0])
    with pytest.raises(ValueError):
        ideal_response([1.0, 2.0], [1.0, -0.5], b_minus=(1.0, -1.0))

"""Static two-variable maps (thesis 4.3.5-4.3.6): known maps are recovered, fits follow eq. 2.15."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backend.domain.design.static_maps import (
    Candidate,
    EmptyPartitionError,
    FourierMap,
    PiecewiseLinearMap,
    evaluate_candidates,
    fit_fourier_map,
    fit_map,
    fit_pct,
    fit_piecewise_linear_map,
    fit_polynomial_map,
    fourier_regressors,
    map_from_dict,
    select_map,
)

KINDS_ORDERS = [("fourier", 3), ("polynomial", 4), ("interp_equal_width", 4), ("interp_equal_count", 4)]


def gait_like(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Hip/knee angles on a gait-like closed curve (thesis ranges 0.68 and 1.07 rad), jittered."""
    rng = np.random.default_rng(seed)
    p = np.sort(rng.uniform(0, 40, n)) % 1.0
    th = 0.1 + 0.34 * np.cos(2 * np.pi * (p - 0.92)) + 0.01 * rng.standard_normal(n)
    tk = 0.05 + 1.07 * np.exp(4 * (np.cos(2 * np.pi * (p - 0.72)) - 1)) + 0.01 * rng.standard_normal(n)
    return th, tk


def test_fit_criterion_hand_computed() -> None:
    # ||e|| = 1, ||y - mean|| = sqrt(5): 100 (1 - 1/sqrt 5)
    assert fit_pct([1, 2, 3, 4], [1, 2, 3, 5]) == pytest.approx(100 * (1 - 1 / math.sqrt(5)), abs=1e-12)
    assert fit_pct([1, 2, 3], [1, 2, 3]) == 100.0
    assert fit_pct([1, 2, 3], [2, 2, 2]) == pytest.approx(0.0, abs=1e-12)  # the mean scores 0
    assert fit_pct([1, 2, 3], [3, 2, 1]) < 0.0  # worse than the mean, as in Table 4.2
    with pytest.raises(ValueError):
        fit_pct([2, 2, 2], [1, 2, 3])


def test_fourier_regressors_are_eq_4_27() -> None:
    phi = fourier_regressors([0.3], [0.7], 2)[0]
    expected = [0.5, math.cos(0.3), math.sin(0.3), math.cos(0.7), math.sin(0.7)]
    expected += [math.cos(0.6), math.sin(0.6), math.cos(1.4), math.sin(1.4)]
    assert phi == pytest.approx(expected, abs=1e-15)


def test_fourier_recovers_known_coefficients() -> None:
    rng = np.random.default_rng(1)
    th, tk = rng.uniform(-0.3, 0.45, 400), rng.uniform(0.0, 1.2, 400)
    true = FourierMap(order=3, coef=tuple(rng.uniform(-50, 50, 13)))
    y = true.predict(th, tk)
    m = fit_fourier_map(th, tk, y, 3)
    assert np.allclose(m.predict(th, tk), y, atol=1e-6)
    # over this short angle range the regressors are ill-conditioned; coefficients still come back
    assert np.allclose(m.coef, true.coef, rtol=1e-3, atol=1e-3)


def test_validation_fit_matches_noise_level() -> None:
    """With noise of sd s on a map of output sd S, the expected validation fit is 100 (1 - s / sqrt(S^2 + s^2))."""
    rng = np.random.default_rng(2)
    th, tk = gait_like(4000, seed=3)
    true = FourierMap(order=2, coef=(20.0, 80.0, -40.0, 30.0, 60.0, -10.0, 5.0, 12.0, -8.0))
    clean = true.predict(th, tk)
    s = 0.5 * clean.std()
    y = clean + s * rng.standard_normal(th.size)
    (res,) = evaluate_candidates(th, tk, y, [Candidate("fourier", 2)])
    expected = 100 * (1 - s / math.sqrt(clean[2000:].var() + s * s))
    assert res.fit_pct == pytest.approx(expected, abs=1.5)


def test_polynomial_recovers_additive_cubic() -> None:
    rng = np.random.default_rng(4)
    th, tk = rng.uniform(-0.3, 0.45, 200), rng.uniform(0.0, 1.2, 200)
    y = 3.0 - 20 * th + 50 * th**3 + 7 * tk - 4 * tk**2
    m = fit_polynomial_map(th, tk, y, 3)
    assert fit_pct(y, m.predict(th, tk)) == pytest.approx(100.0, abs=1e-6)
    assert m(0.1, 0.5) == pytest.approx(3.0 - 2.0 + 0.05 + 3.5 - 1.0, abs=1e-9)


def test_equal_width_cells_recover_cellwise_planes() -> None:
    """Method I on a function that is a different plane in each equal-width cell is recovered exactly."""
    rng = np.random.default_rng(5)
    th, tk = rng.uniform(0.0, 1.0, 3000), rng.uniform(0.0, 2.0, 3000)
    th[:2], tk[:2] = [0.0, 1.0], [0.0, 2.0]  # pin the range so the grid is [0,1] x [0,2]
    n = 3
    planes = rng.uniform(-5, 5, (n * n, 3))
    i = np.clip(np.ceil(th / (1.0 / n)).astype(int) - 1, 0, n - 1)
    j = np.clip(np.ceil(tk / (2.0 / n)).astype(int) - 1, 0, n - 1)
    p = planes[i * n + j]
    y = p[:, 0] + p[:, 1] * th + p[:, 2] * tk
    m = fit_piecewise_linear_map(th, tk, y, n, "equal_width")
    assert np.allclose(np.asarray(m.planes), planes, atol=1e-8)
    # eq. 4.30 by hand: theta = 0.5 with width 1/3 -> ceil(1.5) = partition 2 (1-based)
    assert m._cell(0.5, 0.1) == 1 * n + 0


def test_equal_count_cells_hold_equal_counts() -> None:
    th, tk = gait_like(2400, seed=6)
    y = np.sin(3 * th) + tk**2
    m = fit_piecewise_linear_map(th, tk, y, 5, "equal_count")
    counts = np.bincount(m.cells(th, tk), minlength=25)
    assert counts.max() - counts.min() <= 2
    assert counts.sum() == 2400
    with pytest.raises(EmptyPartitionError):
        fit_piecewise_linear_map(th[:60], tk[:60], y[:60], 5, "equal_count")


def test_equal_width_on_gait_curve_borrows_planes_for_empty_cells() -> None:
    th, tk = gait_like(1200, seed=7)
    y = 100 * th * tk + 30 * th
    m = fit_piecewise_linear_map(th, tk, y, 8, "equal_width")
    counts = np.bincount(m.cells(th, tk), minlength=64)
    assert (counts == 0).sum() > 10  # the gait curve leaves many grid cells empty
    assert np.isfinite(m.predict(th, tk)).all()
    assert fit_pct(y, m.predict(th, tk)) > 95.0


@pytest.mark.parametrize("kind,order", KINDS_ORDERS)
def test_plain_python_call_equals_numpy_predict_and_roundtrips(kind: str, order: int) -> None:
    th, tk = gait_like(800, seed=8)
    y = 50 * np.cos(th) - 30 * np.sin(2 * tk) + 10 * th * tk
    m = fit_map(kind, order, th, tk, y)
    rng = np.random.default_rng(9)
    qh, qk = rng.uniform(-0.5, 0.6, 300), rng.uniform(-0.2, 1.4, 300)  # includes extrapolation
    vec = m.predict(qh, qk)
    assert np.allclose([m(a, b) for a, b in zip(qh, qk)], vec, atol=1e-9)
    again = map_from_dict(json.loads(json.dumps(m.to_dict())))
    assert again == m
    assert np.allclose(again.predict(qh, qk), vec, atol=0.0)


def test_high_fourier_order_validates_worse() -> None:
    """Thesis 4.3.5 ("Limitations on the Fourier Series Order"): beyond some order validation fit drops."""
    rng = np.random.default_rng(10)
    th, tk = gait_like(300, seed=11)
    y = 40 * np.cos(th) + 25 * np.sin(tk) + 8 * rng.standard_normal(th.size)
    res = {r.order: r.fit_pct for r in evaluate_candidates(th, tk, y, [Candidate("fourier", n) for n in (2, 25)])}
    assert res[2] is not None and res[25] is not None
    assert res[25] < res[2] - 5.0


def test_select_map_picks_best_validation_fit() -> None:
    th, tk = gait_like(1500, seed=12)
    y = 100 * th * tk + 30 * th + np.random.default_rng(13).standard_normal(th.size)
    sel = select_map(th, tk, y)
    fits = [r.fit_pct for r in sel.results if r.fit_pct is not None]
    assert sel.fit_pct == max(fits)
    # a product term is not additive: the 2-D interpolation beats additive Fourier/polynomial here
    by_kind = sel.best_by_kind()
    assert by_kind["interp_equal_count"][1] > by_kind["fourier"][1]
    assert isinstance(sel.best, PiecewiseLinearMap)

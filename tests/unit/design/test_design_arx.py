"""ARX least squares (thesis eqs. 2.1-2.15), order tables and model choice (Tables 3.1, 5.2)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from backend.domain.design.arx import (
    ArxModel,
    arx_order_table,
    choose_model,
    estimate_arx,
    fit_percent,
    identify_arx,
    remove_operating_point,
    simulate_arx,
)
from backend.domain.design.prbs import prbs

# thesis Table 3.1 (cadence) and Table 5.2 column S_A (VO2)
TABLE_3_1 = {(1, 1, 1): 81.0, (1, 1, 2): 89.0, (1, 1, 3): 78.0, (2, 1, 1): 90.6, (2, 1, 2): 89.5, (2, 1, 3): 63.7,
             (3, 1, 1): 91.0, (3, 1, 2): 89.5, (3, 1, 3): 70.8, (4, 1, 1): 91.5, (4, 1, 2): 89.3, (4, 1, 3): 70.1}
TABLE_5_2_SA = {(1, 1, 1): 42.5, (1, 1, 2): 33.2, (1, 1, 3): 11.6, (1, 1, 4): 6.1, (2, 1, 1): 44.2, (2, 1, 2): 40.3,
                (2, 1, 3): 11.8, (2, 1, 4): 3.8, (3, 1, 1): 45.1, (3, 1, 2): 45.8, (3, 1, 3): 11.7, (4, 1, 1): 52.5,
                (4, 1, 2): 46.8, (4, 1, 3): 7.6}


def _table(d: dict) -> list[ArxModel]:
    return [ArxModel(na, nb1, k, (1.0,) * (na + 1), (1.0,) * nb1, fit) for (na, nb1, k), fit in d.items()]


def test_model_choice_reproduces_thesis_choices() -> None:
    assert choose_model(_table(TABLE_3_1)).name == "arx112"        # section 3.4.1
    assert choose_model(_table(TABLE_5_2_SA)).name == "arx111"     # section 5.4.1
    # below 10/3 points per parameter, arx411 would win Table 5.2: the rule is a stated trade-off
    assert choose_model(_table(TABLE_5_2_SA), penalty_pct_per_parameter=3.0).name == "arx411"
    assert choose_model(_table(TABLE_3_1), penalty_pct_per_parameter=0.0).name == "arx411"


def test_fit_criterion_hand_computed() -> None:
    y = np.array([1.0, 2.0, 3.0, 4.0])            # mean 2.5, sum sq dev = 5
    yh = np.array([1.0, 2.0, 3.0, 3.0])           # sum sq err = 1
    assert fit_percent(y, yh) == pytest.approx(100 * (1 - np.sqrt(1 / 5)))
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, 2.5)) == pytest.approx(0.0)
    with pytest.raises(ValueError):
        fit_percent(np.ones(4), np.ones(4))


def test_operating_point_removal() -> None:
    du, dy, u0, y0 = remove_operating_point([1, 2, 3], [10, 10, 13])
    assert (u0, y0) == (2.0, 11.0)
    np.testing.assert_allclose(du, [-1, 0, 1])
    np.testing.assert_allclose(dy, [-1, -1, 2])
    _, dy2, _, y02 = remove_operating_point([1, 2, 3], [10, 10, 13], y0=10.0)
    assert y02 == 10.0 and dy2[-1] == 3.0


def test_least_squares_recovers_noise_free_arx_exactly() -> None:
    """Known simulated truth: cadence model (3.1) with a second B coefficient."""
    u = prbs(400, min_hold=1, max_hold=10, seed=3).values
    a_true, b_true, k = [1.0, -0.7456], [213.4, 40.0], 2
    y = lfilter(np.r_[np.zeros(k), b_true], a_true, u)
    m = estimate_arx(u, y, 1, 2, k)
    np.testing.assert_allclose(m.A, a_true, atol=1e-10)
    np.testing.assert_allclose(m.B, b_true, atol=1e-8)


def test_least_squares_matches_normal_equations_with_noise() -> None:
    """Eq. 2.14 solved two ways (lstsq in the module, explicit normal equations here)."""
    rng = np.random.default_rng(7)
    u = prbs(600, min_hold=2, max_hold=16, seed=1).values
    y = lfilter([0, 0.011, 0.004], [1, -1.5, 0.6], u) + lfilter([1], [1, -1.5, 0.6], 0.002 * rng.standard_normal(600))
    m = estimate_arx(u, y, 2, 2, 1)
    t0 = 2
    phi = np.column_stack([u[t0 - 1:-1], u[t0 - 2:-2], -y[t0 - 1:-1], -y[t0 - 2:-2]])
    theta = np.linalg.solve(phi.T @ phi, phi.T @ y[t0:])
    np.testing.assert_allclose(list(m.B) + list(m.A[1:]), theta, rtol=1e-8)
    # ARX noise structure (1/A) is exactly the model's: the estimate is consistent
    np.testing.assert_allclose(m.A, [1, -1.5, 0.6], atol=0.02)


def test_simulate_uses_measured_initial_conditions() -> None:
    model = ArxModel(1, 1, 1, (1.0, -0.5), (2.0,))
    u = np.zeros(5)
    y = simulate_arx(model, u, u_past=[1.0], y_past=[4.0])
    # y(0) = 0.5*4 + 2*1 = 4, then halves
    np.testing.assert_allclose(y, [4.0, 2.0, 1.0, 0.5, 0.25])


def test_order_table_prefers_true_order_on_simulated_data() -> None:
    rng = np.random.default_rng(11)
    n = 1200
    u = 1.5 + prbs(n, low=0.0, high=1.0, min_hold=2, max_hold=20, seed=5).values
    # second-order plant, delay 1, output offset 30 (operating point must be removed), equation-error
    # noise d(t) through 1/A as in thesis eq. 2.3
    a_true = [1, -1.2, 0.35]
    y = 30.0 + lfilter([0, 0.2, 0.1], a_true, u - 1.5) + lfilter([1.0], a_true, 0.004 * rng.standard_normal(n))
    res = identify_arx(u, y, [(1, 1, 1), (2, 2, 1), (2, 1, 1), (3, 3, 1), (2, 2, 3)], split=0.5)
    fits = {m.name: m.fit_pct for m in res.models}
    assert fits["arx221"] > 90.0
    assert fits["arx221"] > fits["arx111"] + 5.0
    assert fits["arx223"] < fits["arx221"]
    assert res.best.name == "arx221"
    out = res.to_dict()
    assert out["best"]["na"] == 2 and len(out["models"]) == 5 and out["split_index"] == 600


def test_invalid_inputs() -> None:
    with pytest.raises(ValueError):
        estimate_arx([1, 2, 3], [1, 2], 1, 1, 1)
    with pytest.raises(ValueError):
        estimate_arx(np.ones(5), np.ones(5), 3, 3, 1)
    with pytest.raises(ValueError):
        arx_order_table(np.ones(100), np.arange(100.0), [], 0.5)
    with pytest.raises(ValueError):
        arx_order_table(np.ones(100), np.arange(100.0), [(1, 0, 1)], 0.5)
    with pytest.raises(ValueError):
        identify_arx([np.nan] * 50, np.ones(50), [(1, 1, 1)])

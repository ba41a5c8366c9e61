"""PID step controller: discrete law, derivative on measurement, anti-windup, bumpless."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.control.pid import PIDController


def test_pi_law_matches_hand_computed_sum() -> None:
    c = PIDController(2.0, 5.0, 0.0, 0.1, anti_windup="none")
    rng = np.random.default_rng(0)
    e = rng.standard_normal(50)
    u = [c.step(float(x), 0.0) for x in e]
    expected = 2.0 * e + 5.0 * 0.1 * np.concatenate([[0.0], np.cumsum(e)[:-1]])
    np.testing.assert_allclose(u, expected, atol=1e-12)


def test_derivative_acts_on_measurement_only() -> None:
    c = PIDController(1.0, 0.0, 0.5, 0.01, derivative_filter_n=10.0)
    c.step(0.0, 0.0)
    assert c.step(1.0, 0.0) == pytest.approx(1.0)       # reference step: no derivative kick
    c2 = PIDController(1.0, 0.0, 0.5, 0.01, derivative_filter_n=10.0)
    for k in range(2000):                                # measurement ramp of slope 2 /s
        c2.step(0.0, 2.0 * k * 0.01)
    assert c2.terms()["d"] == pytest.approx(-0.5 * 2.0, rel=1e-6)


@pytest.mark.parametrize("mode", ["backcalc", "clamp"])
def test_anti_windup_bounds_integral(mode: str) -> None:
    aw = PIDController(1.0, 2.0, 0.0, 0.01, output_low=-1.0, output_high=1.0, anti_windup=mode)
    nv = PIDController(1.0, 2.0, 0.0, 0.01, output_low=-1.0, output_high=1.0, anti_windup="none")
    for c in (aw, nv):
        for _ in range(1000):
            c.step(3.0, 0.0)
    assert nv.terms()["i"] == pytest.approx(2.0 * 3.0 * 0.01 * 999, rel=1e-9)     # wound up to ~60
    assert aw.terms()["i"] < 1.0
    assert aw.step(-0.5, 0.0) < 1.0 and nv.step(-0.5, 0.0) == 1.0


def test_bumpless_enable() -> None:
    c = PIDController(3.0, 1.0, 0.2, 0.01, output_low=0, output_high=10)
    for _ in range(20):
        c.step(1.0, 0.5)
    c.disable(4.2)
    assert c.step(1.0, 0.0) == 4.2
    c.enable(4.2)
    assert c.step(2.0, 1.5) == pytest.approx(4.2, abs=1e-12)


def test_invalid() -> None:
    with pytest.raises(ValueError):
        PIDController(1.0, -1.0, 0.0, 0.01)
    with pytest.raises(ValueError):
        PIDController(1.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        PIDController(1.0, 1.0, 0.0, 0.01, anti_windup="magic")  # type: ignore[arg-type]

"""Runtime PI^lambda and I^alpha(PD): exact fractional responses, Oustaloup vs GL, SCKAFO loop."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from backend.domain.control.base import Controller
from backend.domain.control.fractional import (
    FractionalIPDController,
    FractionalPIController,
    GLDerivative,
    OustaloupDerivative,
)
from backend.domain.design.fractional import design_fopi, design_ipd, oustaloup
from backend.domain.design.sckafo_model import EQ4_PUBLISHED

G, TAU = EQ4_PUBLISHED
DT = 1e-3


@pytest.mark.parametrize("method", ["oustaloup", "gl"])
def test_pi_lambda_step_response_matches_exact(method: str) -> None:
    kp, ki, lam = 37.46, 90.0, 0.68
    c = FractionalPIController(kp, ki, lam, DT, method=method, band_rad_s=(0.01, 1500.0), order=6, memory=2000)
    n = 1000
    u = np.array([c.step(1.0, 0.0) for _ in range(n)])
    t = np.arange(1, n + 1) * DT
    exact = kp + ki * t ** lam / math.gamma(1 + lam)
    sel = t >= 0.05
    np.testing.assert_allclose(u[sel], exact[sel], rtol=0.01)


@pytest.mark.parametrize("method", ["oustaloup", "gl"])
def test_i_alpha_pd_step_response_matches_exact(method: str) -> None:
    """s^-alpha (Kp + Kd s) on a unit step: Kp t^alpha/Gamma(1+alpha) + Kd t^(alpha-1)/Gamma(alpha)."""
    d = design_ipd(G, TAU, 100.0, 40.0)
    c = FractionalIPDController(d.kp, d.kd, d.alpha, DT, method=method, band_rad_s=(0.01, 1500.0), order=6,
                                memory=2000)
    n = 1000
    u = np.array([c.step(1.0, 0.0) for _ in range(n)])
    t = np.arange(1, n + 1) * DT
    exact = d.kp * t ** d.alpha / math.gamma(1 + d.alpha) + d.kd * t ** (d.alpha - 1) / math.gamma(d.alpha)
    sel = t >= 0.05
    np.testing.assert_allclose(u[sel], exact[sel], rtol=0.015)


def test_oustaloup_cascade_matches_continuous_frequency_response() -> None:
    """The biquad cascade's response at 10-300 rad/s equals the Oustaloup tf's (Tustin warping small)."""
    od = OustaloupDerivative(0.32, DT, 0.1, 1000.0, 4)
    w = np.array([10.0, 100.0, 300.0])
    z = np.exp(1j * w * DT)
    h = np.full(w.size, od.filter.gain, dtype=complex)
    for b0, b1, b2, a1, a2 in od.filter.sections:
        h *= (b0 + b1 / z + b2 / z ** 2) / (1 + a1 / z + a2 / z ** 2)
    cont = np.asarray(control.ss(oustaloup(0.32, 0.1, 1000.0, 4))(1j * w)).ravel()
    np.testing.assert_allclose(h, cont, rtol=0.03)
    dc = abs(complex(control.ss(oustaloup(0.32, 0.1, 1000.0, 4))(0.0)))
    assert od.filter.dc_gain() == pytest.approx(dc, rel=1e-6)


def test_gl_derivative_of_order_one_is_backward_difference() -> None:
    g = GLDerivative(1.0, 0.5, memory=4)
    out = [g.step(x) for x in (1.0, 3.0, 6.0, 10.0)]
    np.testing.assert_allclose(out, [2.0, 4.0, 6.0, 8.0])


class Eq4Plant:
    """theta'' = (G V - theta')/T, semi-implicit Euler at a fine step (the test's own simulation)."""

    def __init__(self, substeps: int = 10) -> None:
        self.theta = 0.0
        self.omega = 0.0
        self.n = substeps

    def advance(self, v: float, dt: float) -> None:
        h = dt / self.n
        for _ in range(self.n):
            self.omega += h * (G * v - self.omega) / TAU
            self.theta += h * self.omega


def _closed_loop(ctrl: Controller, n: int) -> np.ndarray:
    p = Eq4Plant()
    out = np.empty(n)
    for k in range(n):
        out[k] = p.theta
        p.advance(ctrl.step(1.0, p.theta), DT)
    return out


def test_sckafo_closed_loop_with_pi_lambda_oustaloup_vs_gl() -> None:
    d = design_fopi(G, TAU, 100.0, 40.0, lam=0.68)
    ou = FractionalPIController(d.kp, d.ki, d.lam, DT, band_rad_s=(0.1, 1500.0), order=5)
    gl = FractionalPIController(d.kp, d.ki, d.lam, DT, method="gl", memory=300)
    y_ou, y_gl = _closed_loop(ou, 1500), _closed_loop(gl, 1500)
    assert abs(y_ou[-1] - 1.0) < 0.01                 # integral action: no steady-state error
    overshoot = y_ou.max() - 1.0
    assert 0.15 < overshoot < 0.45                    # 40 deg phase margin
    np.testing.assert_allclose(y_ou, y_gl, atol=0.03)


def test_anti_windup_and_bumpless() -> None:
    c = FractionalPIController(2.0, 20.0, 0.7, DT, band_rad_s=(0.1, 1000.0), output_low=-1.0, output_high=1.0)
    naive = FractionalPIController(2.0, 20.0, 0.7, DT, band_rad_s=(0.1, 1000.0))
    for _ in range(3000):
        c.step(0.4, 0.0)
        naive.step(0.4, 0.0)
    assert c.terms()["v"] < 1.2                        # integral frozen near the limit
    assert naive.terms()["v"] > 5.0
    assert c.step(-0.4, 0.0) < 1.0
    c.enable(0.3)
    assert c.step(0.5, 0.5) == pytest.approx(0.3, abs=1e-12)
    ipd = FractionalIPDController(10.0, 0.1, 0.5, DT, method="gl", memory=50)
    ipd.enable(-0.2)
    assert ipd.step(0.1, 0.3) == pytest.approx(-0.2, abs=1e-12)


def test_invalid() -> None:
    with pytest.raises(ValueError):
        FractionalPIController(1.0, 1.0, 1.5, DT, band_rad_s=(0.1, 100.0))
    with pytest.raises(ValueError):
        FractionalPIController(1.0, 1.0, 0.5, DT)                              # Oustaloup needs a band
    with pytest.raises(ValueError):
        FractionalPIController(1.0, 1.0, 0.5, DT, band_rad_s=(0.1, 5000.0))  # above Nyquist

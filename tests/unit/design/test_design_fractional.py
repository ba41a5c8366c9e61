"""SCKAFO fractional designs (eqs. 5-18), Oustaloup and Grunwald-Letnikov, Table 3 model (eq. 4)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from backend.domain.design.fractional import (
    achieved_specs,
    design_fopi,
    design_ipd,
    fopi_kip_flat,
    fopi_kip_phase,
    fopi_phase_slope,
    gl_operator,
    gl_weights,
    oustaloup,
    oustaloup_error,
)
from backend.domain.design.sckafo_model import EQ4_PUBLISHED, reduce_to_eq4, state_space, transfer_function

G, TAU = EQ4_PUBLISHED


def test_ipd_ideal_loop_reproduces_tau_ref_and_alpha() -> None:
    d = design_ipd(G, TAU, 100.0, 40.0)
    assert d.alpha == pytest.approx(5 / 9, abs=1e-12)
    assert d.tau_ref == pytest.approx(0.00077, abs=5e-6)        # paper: 0.00077 (exact 7.743e-4)
    assert d.kp == pytest.approx(1 / (G * d.tau_ref))
    assert d.kd == pytest.approx(TAU * d.kp)
    # the ideal loop C P = 1/(tau_ref s^(alpha+1)) has |.| = 1 and phase -140 deg at 100 rad/s
    s = 1j * 100.0
    loop = (d.kp + d.kd * s) / s ** d.alpha * G / (s * (TAU * s + 1))
    assert abs(loop) == pytest.approx(1.0, rel=1e-12)
    assert math.degrees(np.angle(loop)) == pytest.approx(-140.0, abs=1e-9)


def test_fopi_lambda_0_68_kp_reproduces_ki_does_not() -> None:
    d = design_fopi(G, TAU, 100.0, 40.0, lam=0.68)
    assert d.kp == pytest.approx(37.48, rel=1e-3)               # paper 37.48 -> 37.46
    assert d.ki == pytest.approx(90.01, abs=0.01)                # paper 86.87: 3.6 % lower (see module doc)
    assert d.achieved["crossover_rad_s"] == pytest.approx(100.0, rel=1e-9)
    assert d.achieved["phase_margin_deg"] == pytest.approx(40.0, abs=1e-9)
    assert not d.flat_phase_feasible


def test_fopi_independent_solution_of_specs_i_and_iii() -> None:
    """Solve |CP| = 1 and arg CP = -140 deg at 100 rad/s for (Kp, Ki) as a 2x2 linear problem."""
    lam, w = 0.68, 100.0
    s = 1j * w
    p = G / (s * (TAU * s + 1))
    target = np.exp(1j * math.radians(-140.0)) / p            # C(jw) required, = Kp + Ki (jw)^-lam
    basis = s ** (-lam)
    ki = target.imag / basis.imag
    kp = target.real - ki * basis.real
    d = design_fopi(G, TAU, w, 40.0, lam=lam)
    assert d.kp == pytest.approx(kp, rel=1e-10)
    assert d.ki == pytest.approx(ki, rel=1e-10)


def test_published_fopi_triple_meets_specs_approximately() -> None:
    ach = achieved_specs(37.48, 86.87, 0.68, G, TAU)
    assert ach["crossover_rad_s"] == pytest.approx(99.91, abs=0.01)
    assert ach["phase_margin_deg"] == pytest.approx(40.19, abs=0.01)
    # the published Ki/Kp is what eq. 14 gives at lambda ~ 0.670
    assert fopi_kip_phase(0.6698, TAU, 100.0, 40.0) == pytest.approx(86.87 / 37.48, rel=1e-3)


def test_flat_phase_infeasible_for_every_lambda() -> None:
    for lam in np.linspace(0.05, 0.99, 95):
        assert fopi_kip_flat(float(lam), TAU, 100.0) is None       # eq. 15 discriminant < 0
        kip = fopi_kip_phase(float(lam), TAU, 100.0, 40.0)
        if kip > 0:
            slope = fopi_phase_slope(100.0, 1.0, kip, float(lam), TAU)
            assert -5.1e-3 < slope < -4.1e-3
    free = design_fopi(G, TAU, 100.0, 40.0, lam=None)
    assert not free.flat_phase_feasible and "cannot be met" in free.note
    assert free.lam == pytest.approx(1.0, abs=1e-3)                 # smallest |slope| at the integer PI
    assert free.achieved["phase_margin_deg"] == pytest.approx(40.0, abs=1e-6)


def test_phase_slope_matches_finite_difference() -> None:
    kp, ki, lam = 37.46, 90.0, 0.68
    h = 1e-4

    def ph(w: float) -> float:
        loop = (kp + ki * (1j * w) ** -lam) * G / (1j * w * (TAU * 1j * w + 1))
        return float(np.unwrap([np.angle(complex(loop))])[0])

    fd = (ph(100 + h) - ph(100 - h)) / (2 * h)
    assert fopi_phase_slope(100.0, kp, ki, lam, TAU) == pytest.approx(fd, rel=1e-5)


def test_fopi_invalid() -> None:
    with pytest.raises(ValueError):
        design_fopi(G, TAU, 100.0, 95.0)
    with pytest.raises(ValueError):
        design_fopi(-1.0, TAU, 100.0, 40.0)
    with pytest.raises(ValueError):
        design_fopi(G, TAU, 100.0, 40.0, lam=1.5)


@pytest.mark.parametrize("alpha,n", [(0.5, 4), (-0.68, 5), (0.32, 4)])
def test_oustaloup_error_shrinks_inside_band(alpha: float, n: int) -> None:
    edge = oustaloup_error(alpha, 1.0, 1e4, n)
    inner = oustaloup_error(alpha, 1.0, 1e4, n, inner_decades=1.0)
    assert inner["max_mag_error_db"] < 0.05
    assert inner["max_phase_error_deg"] < 4.0
    assert edge["max_phase_error_deg"] > inner["max_phase_error_deg"]
    # at the geometric centre of the band the phase is within the ripple (< 1 degree)
    tf = oustaloup(alpha, 1.0, 1e4, n)
    assert math.degrees(np.angle(complex(tf(1j * 100.0)))) == pytest.approx(alpha * 90.0, abs=1.0)


def test_gl_weights_are_binomial_coefficients() -> None:
    w = gl_weights(0.5, 5)
    expected = [(-1) ** j * math.gamma(1.5) / (math.gamma(j + 1) * math.gamma(1.5 - j)) for j in range(5)]
    np.testing.assert_allclose(w, expected, rtol=1e-12)
    np.testing.assert_allclose(gl_weights(1.0, 4), [1, -1, 0, 0], atol=1e-15)   # first difference


def test_gl_and_oustaloup_agree_with_exact_fractional_integral() -> None:
    """I^0.5 of a unit step is t^0.5/Gamma(1.5): GL, and Oustaloup (via Tustin), both within 1 %."""
    h = 1e-3
    t = np.arange(1, 2001) * h
    exact = t ** 0.5 / math.gamma(1.5)
    gl = gl_operator(np.ones(t.size), -0.5, h)
    assert np.max(np.abs(gl[99:] - exact[99:]) / exact[99:]) < 0.01
    # state space, not the 11th-order polynomial form (which loses precision under c2d)
    ou = control.c2d(control.ss(oustaloup(-0.5, 1e-2, 1e3, 5)), h, "tustin")
    y = control.forced_response(ou, U=np.ones(t.size)).outputs
    assert np.max(np.abs(y[99:] - exact[99:]) / exact[99:]) < 0.01
    np.testing.assert_allclose(gl[99:], y[99:], rtol=0.015)


def test_table3_reduces_to_eq4() -> None:
    gain, tau = reduce_to_eq4()
    assert gain == pytest.approx(3.58, abs=0.005)                # paper 3.58
    assert tau == pytest.approx(0.00876, abs=1e-5)               # paper rounds to 0.01 (documented)
    tf = transfer_function()
    w = np.array([1.0, 10.0, 50.0])
    full = np.asarray(tf(1j * w)).ravel()
    red = gain / (1j * w * (tau * 1j * w + 1))
    np.testing.assert_allclose(np.abs(full), np.abs(red), rtol=0.01)   # below the 1282 rad/s electrical pole
    assert state_space().nstates == 5

"""RST pole placement: thesis eqs. 2.26-2.37, 3.1-3.6, 5.2-5.7 and Table 5.3, plus properties."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.signal import freqz

from backend.domain.design import polynomials as qp
from backend.domain.design.rst_design import (
    RiseTimeSpec,
    design_rst,
    factor_b,
    implied_second_order,
    natural_frequency,
    normalized_rise_time,
    second_order_polynomial,
)

# Thesis eq. 3.1-3.3 (cadence, Ts = 0.2 s) and 5.2-5.4 (VO2, Ts = 20 s)
CAD_A, CAD_B, CAD_K, CAD_TS = [1.0, -0.7456], [213.4], 2, 0.2
CAD_AM, CAD_AO = [1.0, -1.4526, 0.5276], [1.0, -0.5559, 0.0775]
VO2_A, VO2_B, VO2_K, VO2_TS = [1.0, -0.8602], [0.01127], 1, 20.0
VO2_AM, VO2_AO = [1.0, -1.5283, 0.5933], [1.0, -0.6160, 0.1239]


def test_thesis_worked_example_2_26_to_2_37() -> None:
    """Section 2.3.6: R = B+ (cancelled zeros), S = -0.1 - 0.04 q^-1, T = 0.2 (1 - 0.2 q^-1)."""
    A = qp.pmul([1, -0.4], [1, -0.5])
    B = qp.pmul([1, -0.1], [1, -0.3])
    d = design_rst(A, B, 1, [1, -0.8], [1, -0.2], 1.0, integral=False)
    np.testing.assert_allclose(d.R, [1.0, -0.4, 0.03], atol=1e-12)   # (2.33)
    np.testing.assert_allclose(d.S, [-0.1, -0.04], atol=1e-12)       # (2.34)
    np.testing.assert_allclose(d.T, [0.2, -0.04], atol=1e-12)        # (2.35), lambda = 0.2 (2.37)
    assert d.lam == pytest.approx(0.2)
    np.testing.assert_allclose(d.B_plus, [1.0, -0.4, 0.03], atol=1e-12)
    # with B+ cancelled the closed-loop poles are the roots of B+ Am Ao
    np.testing.assert_allclose(np.sort_complex(np.array(d.closed_loop_poles)),
                               np.sort_complex(np.array([0.8, 0.2, 0.1, 0.3], dtype=complex)), atol=1e-9)


def test_cadence_rst_reproduces_eqs_3_4_to_3_6_to_4_decimals() -> None:
    d = design_rst(CAD_A, CAD_B, CAD_K, CAD_AM, CAD_AO, CAD_TS, integral=True)
    # printed to 4 decimals (S, T in units of 1e-3); the printed Am/Ao are themselves rounded, so the
    # last digit can differ by one unit: assert within 1e-4 of the printed numbers.
    np.testing.assert_allclose(d.R, [1.0, -1.2629, 0.3178, -0.0548], atol=1e-4)
    np.testing.assert_allclose(np.array(d.S) * 1e3, [0.7181, -0.5347], atol=1e-4)
    np.testing.assert_allclose(np.array(d.T) * 1e3, [0.3515, -0.1954, 0.0272], atol=1e-4)
    assert qp.value_at_one(d.R) == pytest.approx(0.0, abs=1e-12)      # integrator in R (2.38)


def test_cadence_vector_margin_differs_from_claimed_1_00() -> None:
    """The thesis says 1.00 (3.4.2); the loop of (3.1) with (3.4)-(3.5) has 0.745 at 2.98 rad/s."""
    d = design_rst(CAD_A, CAD_B, CAD_K, CAD_AM, CAD_AO, CAD_TS)
    assert d.vector_margin == pytest.approx(0.7454, abs=5e-4)
    assert d.vector_margin_omega_rad_s == pytest.approx(2.979, abs=5e-3)
    assert d.vector_margin < 1.0 - 0.2


def test_vo2_rst_reproduces_eqs_5_5_to_5_7_and_table_5_3() -> None:
    d = design_rst(VO2_A, VO2_B, VO2_K, VO2_AM, VO2_AO, VO2_TS)
    np.testing.assert_allclose(d.R, [1.0, -1.4602, 0.5457, -0.0855], atol=1e-4)
    np.testing.assert_allclose(d.S, [15.6230, -12.6916], rtol=5e-4)   # 4 significant digits
    np.testing.assert_allclose(d.T, [5.7711, -3.5549, 0.7152], rtol=1.5e-3)  # 3 significant digits
    assert round(d.vector_margin, 2) == 0.80                          # Table 5.3 (text says 0.84)


def test_vector_margin_matches_python_control_stability_margin() -> None:
    """Independent computation: control.stability_margins' 'sm' is min |1 + L|."""
    for A, B, k, Am, Ao, ts in ((CAD_A, CAD_B, CAD_K, CAD_AM, CAD_AO, CAD_TS),
                                (VO2_A, VO2_B, VO2_K, VO2_AM, VO2_AO, VO2_TS)):
        d = design_rst(A, B, k, Am, Ao, ts)
        num = qp.pmul(qp.delay(B, k), d.S)
        den = qp.pmul(A, d.R)
        n = max(num.size, den.size)
        num, den = np.pad(num, (0, n - num.size)), np.pad(den, (0, n - den.size))
        sm = control.stability_margins(control.tf(num, den, ts))[2]
        assert d.vector_margin == pytest.approx(sm, rel=1e-6)


def test_nyquist_data_matches_scipy_freqz() -> None:
    d = design_rst(VO2_A, VO2_B, VO2_K, VO2_AM, VO2_AO, VO2_TS)
    w = np.array(d.nyquist["omega_rad_s"]) * VO2_TS
    _, hn = freqz(qp.pmul(qp.delay(VO2_B, VO2_K), d.S), 1, worN=w)
    _, hd = freqz(qp.pmul(VO2_A, d.R), 1, worN=w)
    np.testing.assert_allclose(np.array(d.nyquist["re"]) + 1j * np.array(d.nyquist["im"]), hn / hd, rtol=1e-9)
    dist = np.abs(1 + hn / hd)
    assert dist.min() >= d.vector_margin - 1e-9


def test_ten_ninety_rise_time_definition() -> None:
    # critically damped: the 10-90 % rise time is 3.3579/wn (closed form: root finding on (1+t)e^-t)
    assert normalized_rise_time(1.0) == pytest.approx(3.357908561477817, rel=1e-9)
    # first-order check of the definition on a simulated step response (python-control)
    spec = RiseTimeSpec(2.0, 0.99)
    wn = natural_frequency(spec)
    t = np.linspace(0, 10, 200001)
    y = control.step_response(control.tf([wn ** 2], [1, 2 * 0.99 * wn, wn ** 2]), T=t).outputs
    t10, t90 = t[np.argmax(y >= 0.1)], t[np.argmax(y >= 0.9)]
    assert t90 - t10 == pytest.approx(2.0, abs=1e-3)


def test_am_from_rise_time_is_zoh_denominator_of_control_c2d() -> None:
    spec = RiseTimeSpec(200.0, 0.9)
    am = second_order_polynomial(spec, 20.0)
    wn = natural_frequency(spec)
    hd = control.c2d(control.tf([wn ** 2], [1, 2 * 0.9 * wn, wn ** 2]), 20.0, "zoh")
    den = np.asarray(hd.den[0][0], dtype=float)
    np.testing.assert_allclose(am, den / den[0], atol=1e-12)


def test_printed_polynomials_vs_rise_time_definitions() -> None:
    """What the thesis's printed Am/Ao imply, against 10-90 % and eq. 2.44 (documented deviation)."""
    vo2_am = implied_second_order(VO2_AM, VO2_TS)
    assert vo2_am["damping"] == pytest.approx(0.90, abs=1e-3)
    assert vo2_am["rise_time_10_90_s"] == pytest.approx(199.1, abs=0.2)   # stated 200 s
    vo2_ao = implied_second_order(VO2_AO, VO2_TS)
    assert vo2_ao["rise_time_10_90_s"] == pytest.approx(49.7, abs=0.1)    # stated 50 s
    cad_am = implied_second_order(CAD_AM, CAD_TS)
    assert cad_am["damping"] == pytest.approx(0.9992, abs=2e-4)           # stated 0.99
    assert cad_am["omega_n_rad_s"] == pytest.approx(1.600, abs=1e-3)
    # eq. 2.44 is far off: wn = 0.50 rad/s for (2 s, 0.99) while the printed (3.2) implies 1.60
    assert natural_frequency(RiseTimeSpec(2.0, 0.99), "eq2.44") == pytest.approx(0.5017, abs=1e-3)
    # our 10-90 % VO2 polynomials are within 0.003 of the printed ones
    d = design_rst(VO2_A, VO2_B, VO2_K, {"rise_time_s": 200, "damping": 0.9},
                   {"rise_time_s": 50, "damping": 0.9}, VO2_TS)
    np.testing.assert_allclose(d.Am, VO2_AM, atol=3e-3)
    np.testing.assert_allclose(d.Ao, VO2_AO, atol=5e-3)
    assert d.rise_time_report["Am"]["poly_eq2.44"][1] == pytest.approx(-1.8203, abs=1e-4)


def test_factor_b_cancels_only_stable_well_damped_zeros() -> None:
    B = qp.pmul([1.0, -0.5], [1.0, 0.95])      # zero at 0.5 (well damped), zero at -0.95 (ringing)
    bp, bm = factor_b(2.0 * B, 1.0)
    np.testing.assert_allclose(bp, [1.0, -0.5], atol=1e-12)
    np.testing.assert_allclose(bm, [2.0, 1.9], atol=1e-12)
    bp2, _ = factor_b([1.0, -1.2], 1.0)          # unstable zero: never cancelled
    np.testing.assert_allclose(bp2, [1.0])


@pytest.mark.parametrize("bad", [
    dict(Am=[1.0, -1.2]),                       # unstable Am
    dict(Am=[2.0, -0.5]),                       # not monic
    dict(delay=0),
    dict(B=[0.0]),
])
def test_invalid_requests_raise_value_error(bad: dict) -> None:
    args = dict(A=VO2_A, B=VO2_B, delay=1, Am=VO2_AM, Ao=VO2_AO, sample_time_s=20.0)
    args.update(bad)
    with pytest.raises(ValueError):
        design_rst(**args)


def test_common_factor_makes_diophantine_singular() -> None:
    with pytest.raises(ValueError, match="common factor"):
        design_rst([1.0, -0.5], [1.0, -0.5], 1, [1.0, -0.5], [1.0, -0.2], 1.0, integral=True, cancel_zeros=False)


def test_prefilter_has_unit_dc_gain() -> None:
    d = design_rst(VO2_A, VO2_B, VO2_K, VO2_AM, VO2_AO, VO2_TS, Af=[1.0, -0.9])
    assert qp.value_at_one(d.prefilter_num) / qp.value_at_one(d.prefilter_den) == pytest.approx(1.0)
    assert d.to_dict()["prefilter"]["den"] == pytest.approx([1.0, -0.9])


def test_to_dict_has_contract_keys() -> None:
    out = design_rst(CAD_A, CAD_B, CAD_K, CAD_AM, CAD_AO, CAD_TS).to_dict()
    for key in ("R", "S", "T", "Am", "Ao", "vector_margin", "nyquist"):
        assert key in out
    assert set(out["nyquist"]) >= {"omega_rad_s", "re", "im"}


stable_root = st.floats(min_value=-0.9, max_value=0.9)


@settings(max_examples=40, deadline=None)
@given(a1=stable_root, a2=stable_root, b0=st.floats(0.05, 5.0), b1=st.floats(-0.8, 0.8),
       k=st.integers(1, 3), am=st.tuples(stable_root, stable_root), ao=st.tuples(stable_root, stable_root),
       integral=st.booleans())
def test_property_closed_loop_poles_are_roots_of_am_ao(
    a1: float, a2: float, b0: float, b1: float, k: int, am: tuple[float, float], ao: tuple[float, float],
    integral: bool,
) -> None:
    """Without cancellation, the roots of A R + q^-k B S are exactly the roots of Am Ao."""
    # keep plant poles and the zero apart (a near-common factor makes the equation ill-posed)
    assume(min(abs(a1 - b1), abs(a2 - b1)) > 0.05 and abs(a1 - 1.0) > 0.05 and abs(a2 - 1.0) > 0.05)
    A = qp.from_roots_z([a1, a2])
    B = qp.pmul([b0], [1.0, -b1])
    Am, Ao = qp.from_roots_z(am), qp.from_roots_z(ao)
    try:
        d = design_rst(A, B, k, Am, Ao, 1.0, integral=integral, cancel_zeros=False)
    except ValueError:
        # near-common factor of A(1-q^-1) and B: the Diophantine equation is ill-posed, as it should be
        return
    char = qp.padd(qp.pmul(A, d.R), qp.pmul(qp.delay(B, k), d.S))
    target = qp.pmul(Am, Ao)
    n = max(char.size, target.size)
    np.testing.assert_allclose(np.pad(char, (0, n - char.size)), np.pad(target, (0, n - target.size)),
                               atol=1e-7 * max(1.0, float(np.max(np.abs(target)))))
    # unit static gain from r to y (2.23 / 2.40)
    gain = qp.value_at_one(qp.pmul(qp.delay(B, k), d.T)) / qp.value_at_one(char)
    assert gain == pytest.approx(1.0, rel=1e-6)
    # Bode's sensitivity integral for a strictly proper stable loop: max |S| >= 1, so VM <= 1
    assert math.isfinite(d.vector_margin) and 0 < d.vector_margin <= 1.0 + 1e-9

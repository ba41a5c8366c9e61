"""H-infinity loop shaping: NDT paper b_opt = 0.2579, its K_inf's margin, central controller, pre-compensator."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.domain.design.loopshaping import (
    closed_loop_stable,
    design_loopshaping,
    ncf_synthesis,
    phase_lead,
    phase_lead_for,
    reduce_controller,
    stability_margin_b,
)
from backend.domain.design.transfer_functions import parse_tf, to_control

G0 = {"num": [-21.39, 339.4], "den": [1, 39.09, 64.89]}          # NDT section IV-A
W = {"num": [4, 0.8], "den": [0.1225, 0.7, 1]}                    # NDT section IV-B
K_PAPER = {"num": [3.746, 171.8, 1131], "den": [1, 84.06, 5588]}  # NDT section IV-B


def _shaped() -> control.TransferFunction:
    return to_control(G0) * to_control(W)


def test_b_opt_reproduces_ndt_0_2579() -> None:
    d = design_loopshaping(G0, W, gamma_factor=1.1)
    assert round(d.b_opt, 4) == 0.2579


def test_b_opt_equals_hankel_norm_formula() -> None:
    """Independent route: b_opt = sqrt(1 - ||[N; M]||_H^2) for the normalised right coprime factors."""
    sys = control.ss(_shaped())
    syn = ncf_synthesis(sys, 1.1)
    F = -sys.B.T @ syn.X
    nm = control.ss(sys.A + sys.B @ F, sys.B, np.vstack([sys.C, F]), np.vstack([sys.D, np.eye(1)]))
    hsv = control.hsvd(nm)
    assert syn.b_opt == pytest.approx(np.sqrt(1 - hsv[0] ** 2), rel=1e-9)


def test_paper_controller_margin_under_negative_feedback() -> None:
    """The paper's K_inf gives 0.2506 with u = -K y; eq. 7 read literally (positive feedback) is unstable."""
    P = parse_tf({"num": np.asarray(_shaped().num[0][0]), "den": np.asarray(_shaped().den[0][0])})
    assert stability_margin_b(P, K_PAPER, "negative") == pytest.approx(0.2506, abs=5e-4)
    assert not closed_loop_stable(P, K_PAPER, "positive")
    assert stability_margin_b(P, K_PAPER, "positive") == 0.0
    assert stability_margin_b(P, K_PAPER) <= 0.2579


def test_b_margin_matches_python_control_hinf_norm() -> None:
    """b = 1/||[K; I](I + P K)^-1 [I, P]||_inf computed on the 2x2 closed loop with control.norm."""
    P, K = control.ss(_shaped()), control.ss(to_control(K_PAPER))
    s_out = control.feedback(control.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[1.0]]), P * K)
    # [K; I] S [I, P] with S = (I + P K)^-1 (output sensitivity)
    big = control.append(K, control.ss([], [], [], [[1.0]])) * control.ss([], [], [], [[1.0], [1.0]]) * s_out \
        * control.ss([], [], [], [[1.0, 1.0]]) * control.append(control.ss([], [], [], [[1.0]]), P)
    expected = 1.0 / control.norm(big, "inf")
    Pt = parse_tf({"num": np.asarray(_shaped().num[0][0]), "den": np.asarray(_shaped().den[0][0])})
    assert stability_margin_b(Pt, K_PAPER) == pytest.approx(expected, rel=1e-4)


def test_central_controller_guarantees_one_over_gamma() -> None:
    for factor in (1.01, 1.1, 1.5):
        d = design_loopshaping(G0, W, gamma_factor=factor)
        assert 1.0 / d.gamma - 1e-6 <= d.b_achieved <= d.b_opt + 1e-9
    d = design_loopshaping(G0, W, gamma_factor=1.01)
    assert d.b_achieved == pytest.approx(d.b_opt, abs=0.005)


def test_order_reduction_and_final_controller() -> None:
    full = design_loopshaping(G0, W, gamma_factor=1.1)
    red = design_loopshaping(G0, W, gamma_factor=1.1, order=3)
    assert full.order == 4 and red.order == 3
    assert red.b_achieved > 0.2 > 0.019427          # still above the paper's family gap
    w = np.logspace(-2, 3, 50)
    fk = np.polyval(red.final_controller.num, 1j * w) / np.polyval(red.final_controller.den, 1j * w)
    wk = (np.polyval(W["num"], 1j * w) / np.polyval(W["den"], 1j * w)) * \
        (np.polyval(red.controller.num, 1j * w) / np.polyval(red.controller.den, 1j * w))
    np.testing.assert_allclose(fk, wk, rtol=1e-6)
    assert set(red.to_dict()) >= {"b_opt", "b_achieved", "controller", "final_controller"}


def test_reduce_controller_methods() -> None:
    syn = ncf_synthesis(control.ss(_shaped()), 1.1)
    for method in ("truncate", "matchdc", "ncf"):
        assert reduce_controller(syn.controller, 2, method).nstates == 2
    with pytest.raises(ValueError):
        reduce_controller(syn.controller, 2, "best")


def test_ndt_precompensator_is_a_46_1_degree_lead_at_16_rad_s() -> None:
    c_pre = phase_lead(0.737, 6.5, 40.0)
    wm = np.sqrt(6.5 * 40.0)
    phase = np.degrees(np.angle(c_pre(1j * wm)))
    assert phase == pytest.approx(np.degrees(np.arcsin((40 / 6.5 - 1) / (40 / 6.5 + 1))), abs=1e-9)
    assert phase == pytest.approx(46.1, abs=0.05)
    again = phase_lead_for(46.1, wm, 0.737)
    assert -np.roots(again.num)[0] == pytest.approx(6.5, rel=2e-3)
    assert -np.roots(again.den)[0] == pytest.approx(40.0, rel=2e-3)
    assert c_pre(0.0) == pytest.approx(0.737)


def test_invalid_requests() -> None:
    with pytest.raises(ValueError, match="improper"):
        design_loopshaping({"num": [1, 0, 0], "den": [1, 1]}, W)
    with pytest.raises(ValueError):
        design_loopshaping(G0, W, gamma_factor=0.9)
    with pytest.raises(ValueError):
        design_loopshaping(G0, {"num": [1], "den": [0]})


coef = st.floats(min_value=-5.0, max_value=5.0).filter(lambda x: abs(x) > 0.05)


@settings(max_examples=30, deadline=None)
@given(b0=coef, a1=coef, a0=coef, factor=st.floats(1.02, 3.0), kgain=st.floats(0.2, 5.0))
def test_property_b_never_exceeds_b_opt(b0: float, a1: float, a0: float, factor: float, kgain: float) -> None:
    """Any stabilising controller, central or perturbed, has b(P, K) <= b_opt (possibly unstable P)."""
    P = parse_tf({"num": [b0], "den": [1.0, a1, a0]})
    syn = ncf_synthesis(to_control(P), factor)
    from backend.domain.design.transfer_functions import from_control

    k_central = from_control(control.tf(syn.controller))
    b_central = stability_margin_b(P, k_central)
    assert 1.0 / syn.gamma - 1e-5 <= b_central <= syn.b_opt + 1e-7
    k_scaled = parse_tf({"num": [c * kgain for c in k_central.num], "den": list(k_central.den)})
    assert stability_margin_b(P, k_scaled) <= syn.b_opt + 1e-7


def test_precompensator_reproduces_ndt_c_pre_at_1_hz() -> None:
    """C_pre T(j 2 pi) = 1 with the paper's pole/zero ratio 40/6.5 gives 0.743 (s/6.64+1)/(s/40.9+1)."""
    from backend.domain.design.loopshaping import precompensator_for
    from backend.domain.design.transfer_functions import from_control

    P = from_control(_shaped())
    c = precompensator_for(P, K_PAPER, 2 * np.pi, 40 / 6.5)
    assert -np.roots(c.num)[0] == pytest.approx(6.5, rel=0.03)
    assert -np.roots(c.den)[0] == pytest.approx(40.0, rel=0.03)
    assert c(0.0) == pytest.approx(0.737, rel=0.01)
    s = 2j * np.pi
    loop = P(s) * parse_tf(K_PAPER)(s)
    assert c(s) * loop / (1 + loop) == pytest.approx(1.0, abs=1e-9)
    # the paper's own C_pre gives |C_pre T| = 1.002 and +0.4 deg at 1 Hz
    paper = phase_lead(0.737, 6.5, 40.0)(s) * loop / (1 + loop)
    assert abs(paper) == pytest.approx(1.002, abs=1e-3)
    assert np.degrees(np.angle(paper)) == pytest.approx(0.42, abs=0.01)


def test_final_controller_stabilises_g0() -> None:
    d = design_loopshaping(G0, W, 1.1)
    assert closed_loop_stable(G0, d.final_controller)

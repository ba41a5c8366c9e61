"""Vinnicombe nu-gap, winding-number condition, nominal of a family (NDT section IV-A)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from backend.domain.design.loopshaping import closed_loop_stable, design_loopshaping, stability_margin_b
from backend.domain.design.nugap import (
    chordal_distance,
    nominal_of_family,
    nu_gap,
    perturbed_family,
    winding_condition,
)
from backend.domain.design.transfer_functions import from_control, parse_tf, to_control

G0 = {"num": [-21.39, 339.4], "den": [1, 39.09, 64.89]}
W = {"num": [4, 0.8], "den": [0.1225, 0.7, 1]}


def test_hand_computed_gap_between_stable_and_unstable_first_order() -> None:
    """10/(s-1) vs 10/(s+1): kappa(w) = 20/(w^2 + 101), largest at w = 0 -> 20/101."""
    g1, g2 = {"num": [10], "den": [1, -1]}, {"num": [10], "den": [1, 1]}
    assert winding_condition(g1, g2)["ok"]
    assert nu_gap(g1, g2) == pytest.approx(20 / 101, rel=1e-9)
    w = np.array([0.0, 1.0, 3.0])
    np.testing.assert_allclose(chordal_distance(g1, g2, w), 20 / (w ** 2 + 101), rtol=1e-12)


def test_winding_failure_gives_one() -> None:
    # 1/(s-1) vs 1/(s+1): 1 + G2~ G1 has a zero at s = 0 on the axis
    assert nu_gap({"num": [1], "den": [1, -1]}, {"num": [1], "den": [1, 1]}) == 1.0
    # 1 vs -1: 1 + G2~ G1 = 0 identically
    assert nu_gap({"num": [1], "den": [1]}, {"num": [-1], "den": [1]}) == 1.0


def test_integrator_plants_near_each_other() -> None:
    """1/s vs 1/(s + 0.1): imaginary-axis pole handled; sup at w = 0 is 0.1/sqrt(1.01)."""
    g = nu_gap({"num": [1], "den": [1, 0]}, {"num": [1], "den": [1, 0.1]})
    assert g == pytest.approx(0.1 / np.sqrt(1.01), rel=1e-6)


def _numeric_condition(g1: dict, g2: dict) -> bool:
    """Independent check: unwrap arg(1 + G2(-jw) G1(jw)) along the imaginary axis (no axis poles)."""
    t1, t2 = parse_tf(g1), parse_tf(g2)
    w = np.concatenate([-np.logspace(6, -4, 20000), np.logspace(-4, 6, 20000)])
    s = 1j * w
    g = 1 + (np.polyval(t2.num, -s) / np.polyval(t2.den, -s)) * (np.polyval(t1.num, s) / np.polyval(t1.den, s))
    darg = np.unwrap(np.angle(g))
    turns = (darg[-1] - darg[0]) / (2 * np.pi)
    eta1 = int(np.sum(np.real(np.roots(t1.den)) > 0))
    eta2 = int(np.sum(np.real(np.roots(t2.den)) > 0))
    # the D-contour is clockwise, so Z - P = -turns; condition: (Z - P) + eta1 - eta2 = 0
    return abs(-turns + eta1 - eta2) < 0.25 and np.min(np.abs(g)) > 1e-9


coef = st.floats(min_value=-4.0, max_value=4.0).filter(lambda x: abs(x) > 0.1)


@settings(max_examples=60, deadline=None)
@given(n1=coef, a11=coef, a10=coef, n2=coef, a21=coef, a20=coef)
def test_property_winding_condition_matches_numeric_winding(
    n1: float, a11: float, a10: float, n2: float, a21: float, a20: float
) -> None:
    g1 = {"num": [n1], "den": [1.0, a11, a10]}
    g2 = {"num": [n2], "den": [1.0, a21, a20]}
    wc = winding_condition(g1, g2)
    # stay away from the non-generic boundary (a zero of 1 + G2~ G1 on or near the imaginary axis, where
    # a sampled phase cannot be unwrapped): numerator d2(-s) d1(s) + n2 n1 checked directly
    d1, d2 = np.array([1.0, a11, a10]), np.array([1.0, -a21, a20])   # d2(-s) for a 2nd-order polynomial
    roots = np.roots(np.polyadd(np.polymul(d2, d1), [n1 * n2]))
    assume(np.min(np.abs(roots.real)) > 1e-2 * max(1.0, np.max(np.abs(roots))))
    assert wc["ok"] == _numeric_condition(g1, g2)


@settings(max_examples=60, deadline=None)
@given(n1=coef, a11=coef, a10=coef, n2=coef, a21=coef, a20=coef)
def test_property_symmetric_bounded_zero_on_equal(
    n1: float, a11: float, a10: float, n2: float, a21: float, a20: float
) -> None:
    g1 = {"num": [n1], "den": [1.0, a11, a10]}
    g2 = {"num": [n2], "den": [1.0, a21, a20]}
    d12, d21 = nu_gap(g1, g2), nu_gap(g2, g1)
    assert 0.0 <= d12 <= 1.0
    assert d12 == pytest.approx(d21, abs=1e-6)
    assert nu_gap(g1, g1) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_family_within_0_02_returns_g0_as_nominal(seed: int) -> None:
    fam = perturbed_family(G0, n_plants=10, max_gap=0.02, seed=seed)
    assert len(fam.plants) == 10
    gaps_to_g0 = [nu_gap(G0, p) for p in fam.plants]
    assert max(gaps_to_g0) <= 0.02 + 1e-9
    assert sorted(gaps_to_g0)[1] >= 0.01 - 1e-9          # all but G0 itself within [0.01, 0.02]
    nom = nominal_of_family([p.to_dict() for p in fam.plants])
    assert nom.nominal_index == fam.nominal_index
    assert nom.max_gap == pytest.approx(max(gaps_to_g0), abs=1e-9)
    np.testing.assert_allclose(nom.gaps, nom.gaps.T)


def test_family_is_robustly_stabilised_by_the_loop_shaping_controller() -> None:
    """Vinnicombe: arcsin b(P1, K) >= arcsin b(P0, K) - arcsin delta_nu(P0, P1) for the shaped plants."""
    d = design_loopshaping(G0, W, 1.1)
    fam = perturbed_family(G0, n_plants=10, max_gap=0.02, seed=5)
    w = to_control(W)
    ps0 = d.shaped_plant
    for g in fam.plants:
        ps = from_control(to_control(g) * w)
        gap = nu_gap(ps0, ps)
        assert gap < d.b_achieved
        assert closed_loop_stable(ps, d.controller)
        assert np.arcsin(stability_margin_b(ps, d.controller)) >= np.arcsin(d.b_achieved) - np.arcsin(gap) - 1e-6


def test_invalid() -> None:
    with pytest.raises(ValueError):
        nominal_of_family([G0])
    with pytest.raises(ValueError):
        perturbed_family(G0, max_gap=1.5)

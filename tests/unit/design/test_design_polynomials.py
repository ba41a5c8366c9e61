"""q^-1 polynomial helpers and the Diophantine solver (thesis eqs. 2.4-2.6, 2.19)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.domain.design import polynomials as qp


def test_roots_and_evaluation() -> None:
    p = qp.pmul([1, -0.5], [1, 0.25])            # roots 0.5 and -0.25 in z
    np.testing.assert_allclose(np.sort(qp.roots_z(p).real), [-0.25, 0.5])
    assert qp.evaluate(p, 2.0) == pytest.approx((1 - 0.25) * (1 + 0.125))
    assert qp.value_at_one(p) == pytest.approx(0.5 * 1.25)
    np.testing.assert_allclose(qp.from_roots_z([0.5, -0.25]), p)
    np.testing.assert_allclose(qp.delay([2.0], 2), [0, 0, 2.0])
    assert qp.roots_z([0, 0, 213.4]).size == 0


def test_diophantine_checks_squareness_and_singularity() -> None:
    with pytest.raises(ValueError, match="not square"):
        qp.solve_diophantine([1, -0.5], [0, 1], [1, -0.3], 2, 2)
    with pytest.raises(ValueError, match="common factor"):
        qp.solve_diophantine([1, -0.5], [0, 1, -0.5], [1, -0.3, 0.02], 1, 0)


coef = st.floats(-0.9, 0.9)


@settings(max_examples=50, deadline=None)
@given(a=st.lists(coef, min_size=1, max_size=3), b=st.lists(coef, min_size=1, max_size=2),
       p=st.lists(coef, min_size=1, max_size=5))
def test_property_diophantine_solution_satisfies_equation(a: list[float], b: list[float], p: list[float]) -> None:
    A = qp.from_roots_z(a)
    B = qp.delay(qp.from_roots_z(b), 1)
    P = qp.from_roots_z(p)
    deg_s = A.size - 2
    deg_r = max(B.size - 2, P.size - A.size)
    try:
        R, S = qp.solve_diophantine(A, B, P, deg_r, deg_s)
    except ValueError:
        return  # (near) common factor
    lhs = qp.padd(qp.pmul(A, R), qp.pmul(B, S))
    n = max(lhs.size, P.size)
    np.testing.assert_allclose(np.pad(lhs, (0, n - lhs.size)), np.pad(P, (0, n - P.size)), atol=1e-8)

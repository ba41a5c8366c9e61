"""Polynomials in the backward shift operator q^-1 (thesis section 2.2.2, eqs. 2.4-2.6).

A polynomial ``P(q^-1) = p0 + p1 q^-1 + ... + pn q^-n`` is stored as the coefficient list
``[p0, p1, ..., pn]`` in *ascending* powers of q^-1, the convention of API_CONTRACT.md
(``[1, -0.7456]`` is ``1 - 0.7456 q^-1``).  Because ``z^n P(z^-1) = p0 z^n + ... + pn``, the same list
read in descending powers of z is the ordinary z-polynomial, so its roots (``numpy.roots``) are the
poles/zeros in the z-plane.

These are thin helpers over ``numpy.convolve`` / ``numpy.roots``; the Diophantine solver below is a
Sylvester-matrix linear solve (thesis eqs. 2.19 and 2.38), written here because neither scipy nor
python-control offers a polynomial Diophantine solver in q^-1.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

# A polynomial in z^-1, lowest power first: a list of floats, or the numpy array the other functions return.
Poly = Sequence[float] | np.ndarray

__all__ = [
    "as_poly",
    "trim",
    "pmul",
    "padd",
    "psub",
    "pscale",
    "delay",
    "value_at_one",
    "evaluate",
    "roots_z",
    "from_roots_z",
    "solve_diophantine",
]


def as_poly(p: Iterable[float]) -> np.ndarray:
    """Coefficient array (float) of a q^-1 polynomial; raises ValueError on an empty or non-finite list."""
    arr = np.atleast_1d(np.asarray(list(p), dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError("a polynomial needs at least one coefficient")
    if not np.all(np.isfinite(arr)):
        raise ValueError("polynomial coefficients must be finite numbers")
    return arr


def trim(p: Poly, tol: float = 0.0) -> np.ndarray:
    """Drop trailing (highest power of q^-1) coefficients whose magnitude is <= tol."""
    arr = as_poly(p)
    n = arr.size
    while n > 1 and abs(arr[n - 1]) <= tol:
        n -= 1
    return arr[:n].copy()


def pmul(*polys: Poly) -> np.ndarray:
    """Product of q^-1 polynomials (coefficient convolution)."""
    out = np.array([1.0])
    for p in polys:
        out = np.convolve(out, as_poly(p))
    return out


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([a, np.zeros(n - a.size)]) if a.size < n else a


def padd(a: Poly, b: Poly) -> np.ndarray:
    """Sum of two q^-1 polynomials."""
    x, y = as_poly(a), as_poly(b)
    n = max(x.size, y.size)
    return _pad(x, n) + _pad(y, n)


def psub(a: Poly, b: Poly) -> np.ndarray:
    """Difference ``a - b`` of two q^-1 polynomials."""
    return padd(a, -as_poly(b))


def pscale(p: Poly, k: float) -> np.ndarray:
    """``k * p``."""
    return as_poly(p) * float(k)


def delay(p: Poly, k: int) -> np.ndarray:
    """``q^-k p`` (k leading zeros)."""
    if k < 0:
        raise ValueError("a delay must be >= 0 samples")
    return np.concatenate([np.zeros(int(k)), as_poly(p)])


def value_at_one(p: Poly) -> float:
    """``P(1)``, the steady-state gain of the polynomial (used in thesis eqs. 2.23, 2.40)."""
    return float(np.sum(as_poly(p)))


def evaluate(p: Poly, z: complex | np.ndarray) -> complex | np.ndarray:
    """``P(z^-1) = sum_i p_i z^-i`` evaluated at (an array of) complex z."""
    arr = as_poly(p)
    zinv = 1.0 / np.asarray(z, dtype=complex)
    # Horner in z^-1, highest power first.
    out = np.zeros_like(zinv) + arr[-1]
    for c in arr[-2::-1]:
        out = out * zinv + c
    return out


def roots_z(p: Poly) -> np.ndarray:
    """Roots in the z-plane of ``z^n P(z^-1)`` (trailing zero coefficients removed first)."""
    arr = trim(p)
    if arr.size == 1:
        return np.array([], dtype=complex)
    # leading zeros of the q^-1 list are pure delays: roots at z = 0 are not zeros of P(z^-1)·z^n
    # once the leading zeros are dropped, so strip them (they are the q^-k factor, not dynamics).
    nz = 0
    while nz < arr.size - 1 and arr[nz] == 0.0:
        nz += 1
    return np.roots(arr[nz:]).astype(complex)


def from_roots_z(roots: Iterable[complex], gain: float = 1.0) -> np.ndarray:
    """Real q^-1 polynomial ``gain * prod(1 - r q^-1)`` from z-plane roots (complex ones in pairs)."""
    rts = list(roots)
    coeffs = np.atleast_1d(np.poly(rts)) if rts else np.array([1.0])
    if np.max(np.abs(np.imag(coeffs))) > 1e-9 * max(1.0, np.max(np.abs(coeffs))):
        raise ValueError("complex roots must come in conjugate pairs")
    return gain * np.real(coeffs)


def solve_diophantine(a: Poly, b: Poly, p: Poly, deg_r: int, deg_s: int) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``a R + b S = p`` for R (degree deg_r) and S (degree deg_s) in q^-1.

    This is the pole-placement equation of thesis eq. 2.19 (``A R + q^-k B S = Ao Am``) and, with
    ``a = A (1 - q^-1)``, eq. 2.38.  Unknowns are all coefficients of R and S; equations are the
    coefficients of q^0 ... q^-n with ``n = max(deg a + deg_r, deg b + deg_s, deg p)``.  The
    Sylvester matrix must be square (caller chooses the degrees) and non-singular, which it is iff
    ``a`` and ``b`` have no common factor; otherwise ValueError.
    """
    av, bv, pv = as_poly(a), as_poly(b), as_poly(p)
    n = max(av.size - 1 + deg_r, bv.size - 1 + deg_s, pv.size - 1)
    n_unknown = deg_r + 1 + deg_s + 1
    if n + 1 != n_unknown:
        raise ValueError(
            f"Diophantine system is not square: {n + 1} equations for {n_unknown} unknowns "
            f"(deg R={deg_r}, deg S={deg_s}); choose other degrees"
        )
    m = np.zeros((n + 1, n_unknown))
    for i in range(deg_r + 1):
        m[i : i + av.size, i] = av
    for j in range(deg_s + 1):
        m[j : j + bv.size, deg_r + 1 + j] = bv
    rhs = _pad(pv, n + 1)
    cond = np.linalg.cond(m)
    if not np.isfinite(cond) or cond > 1e10:
        raise ValueError(
            "the Diophantine equation has no unique solution: A(1-q^-1) and q^-k B share a common factor "
            "(cancel it or change the model)"
        )
    x = np.linalg.solve(m, rhs)
    return x[: deg_r + 1], x[deg_r + 1 :]

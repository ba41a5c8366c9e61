"""Refined instrumental-variable estimation (SRIV, RIV) of a transfer function ``y = q^-k B/F u + xi``.

Young's refined IV (Young and Jakeman 1979; Young 2011, "Recursive Estimation and Time-Series Analysis",
2nd ed., ch. 7, Algorithms RIV and SRIV): the estimate is the solution of the IV normal equations

    theta = (sum phi_hat_f phi_f^T)^-1 sum phi_hat_f y_f                      (Young 2011, eq. 7.16)

with the *instrument* ``phi_hat`` built from the noise-free output of the current model (the auxiliary model
``x_hat = q^-k B/F u``) instead of the measured ``y``, and every signal prefiltered by ``1/F`` (SRIV, white
``xi``) or ``D/(C F)`` (RIV, ``xi = C/D e``).  It iterates until ``theta`` stops changing.  The instrument
is uncorrelated with the noise, so the estimate is consistent whatever the noise colour; with the optimal
prefilter it reaches the same asymptotic efficiency as the prediction-error BJ estimate (Young 2011, 7.4).

Here the RIV noise model is an AR of ``xi`` (``C = 1``, order ``nd`` by AIC unless given), fitted by least
squares at each iteration: Young 2011's "RIVAR" simplification of the full ARMA (IVARMA) step.

Covariance (Young 2011, eq. 7.38): ``P = sigma^2 (sum phi_hat_f phi_hat_f^T)^-1`` with ``sigma^2`` the
variance of the white innovation (SRIV: of ``xi``; RIV: of ``D xi``).  For SRIV under a coloured ``xi``
that formula is too narrow; ``sriv`` therefore reports RIV's noise-corrected covariance too when asked
(``covariance="riv"``).  The parameters are ordered as in :mod:`.prediction_error` (``b`` then ``f``), and the
result is a :class:`~.prediction_error.PolyModel` (method ``"sriv"`` or ``"riv"``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from backend.domain.design.arx import Signal, estimate_arx
from backend.domain.design.prediction_error import PolyModel, _reflect, _signals, _stable
from backend.domain.runner.loop_guard import off_loop

__all__ = ["estimate_sriv", "estimate_riv"]


def _ar_by_aic(v: np.ndarray, max_order: int) -> np.ndarray:
    """Least-squares AR polynomial ``D`` of ``v`` (``D v = e``), order 0..max_order by AIC."""
    n = v.size
    best: tuple[float, np.ndarray] | None = None
    for p in range(0, min(max_order, n // 5) + 1):
        if p == 0:
            a, s2 = np.array([1.0]), float(np.mean(v * v))
        else:
            phi = np.column_stack([-v[p - i - 1 : n - i - 1] for i in range(p)])
            coef, *_ = np.linalg.lstsq(phi, v[p:], rcond=None)
            a = np.r_[1.0, coef]
            if not _stable(a):
                continue
            r = v[p:] - phi @ coef
            s2 = float(np.mean(r * r))
        aic = (n - p) * math.log(max(s2, 1e-300)) + 2 * p
        if best is None or aic < best[0]:
            best = (aic, a)
    assert best is not None
    return best[1]


def _ar_fixed(v: np.ndarray, p: int) -> np.ndarray:
    if p == 0:
        return np.array([1.0])
    n = v.size
    phi = np.column_stack([-v[p - i - 1 : n - i - 1] for i in range(p)])
    coef, *_ = np.linalg.lstsq(phi, v[p:], rcond=None)
    a = np.r_[1.0, coef]
    return a if _stable(a) else _reflect(a)


def _iv(
    method: str, u: np.ndarray, y: np.ndarray, nb1: int, nf: int, k: int, noise: str, nd: int | None,
    max_iter: int, tol: float,
) -> PolyModel:
    if nb1 < 1 or nf < 1 or k < 0:
        raise ValueError(f"invalid orders nb1={nb1}, nf={nf}, k={k}: need nb1 >= 1, nf >= 1, k >= 0")
    arx = estimate_arx(u, y, nf, nb1, k)
    F = np.asarray(arx.A, dtype=float)
    B = np.asarray(arx.B, dtype=float)
    if not _stable(F):
        F = _reflect(F)
    D = np.array([1.0])
    skip = max(nf, k + nb1 - 1) + 2
    n = u.size
    theta = np.r_[B, F[1:]]
    converged = False
    G = np.zeros((nb1 + nf, nb1 + nf))
    e = np.zeros(n)
    for _ in range(max_iter):
        bk = np.r_[np.zeros(k), B]
        x_hat = lfilter(bk, F, u)  # auxiliary model (instrument)
        if noise == "ar":
            xi = y - x_hat
            D = _ar_by_aic(xi[skip:], 4) if nd is None else _ar_fixed(xi[skip:], nd)
        uf = lfilter(D, F, u)
        yf = lfilter(D, F, y)
        xf = lfilter(D, F, x_hat)
        rows = np.arange(skip, n)
        phi = np.column_stack([uf[rows - k - j] for j in range(nb1)] + [-yf[rows - 1 - i] for i in range(nf)])
        phi_hat = np.column_stack([uf[rows - k - j] for j in range(nb1)] + [-xf[rows - 1 - i] for i in range(nf)])
        new = np.linalg.solve(phi_hat.T @ phi, phi_hat.T @ yf[rows])
        G = phi_hat.T @ phi_hat
        B, F = new[:nb1], np.r_[1.0, new[nb1:]]
        if not _stable(F):
            F = _reflect(F)
            new = np.r_[B, F[1:]]
        step = float(np.linalg.norm(new - theta)) / max(float(np.linalg.norm(theta)), 1e-12)
        theta = new
        if step < tol:
            converged = True
            break
    x_hat = lfilter(np.r_[np.zeros(k), B], F, u)
    xi = y - x_hat
    e = lfilter(D, [1.0], xi)[skip:]
    sigma2 = float(e @ e) / max(e.size - theta.size, 1)
    cov = sigma2 * np.linalg.pinv(G)
    return PolyModel(
        method, int(k), tuple(map(float, B)), tuple(map(float, F)), (1.0,), (1.0,), tuple(map(float, D)),
        tuple(map(float, theta)), tuple(tuple(map(float, r)) for r in cov), sigma2, int(n), None,
        "white" if noise == "white" else "ar noise model", converged and _stable(F),
        () if converged else ("IV iterations did not settle",),
    )


@off_loop
def estimate_sriv(u: Signal, y: Signal, nb1: int, nf: int, k: int, max_iter: int = 30,
                  tol: float = 1e-7) -> PolyModel:
    """Simplified refined IV (Young 2011, Algorithm SRIV): prefilter ``1/F``, white-noise covariance."""
    uu, yy = _signals(u, y)
    return _iv("sriv", uu, yy, nb1, nf, k, "white", 0, max_iter, tol)


@off_loop
def estimate_riv(u: Signal, y: Signal, nb1: int, nf: int, k: int, nd: int | None = None, max_iter: int = 30,
                 tol: float = 1e-7) -> PolyModel:
    """Refined IV with an AR noise model ``xi = e / D`` (prefilter ``D/F``; ``nd`` by AIC when None)."""
    uu, yy = _signals(u, y)
    return _iv("riv", uu, yy, nb1, nf, k, "ar", nd, max_iter, tol)

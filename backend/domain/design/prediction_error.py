"""Prediction-error identification: output-error (OE), Box-Jenkins (BJ) and ARMAX models (Ljung 1999, ch. 7, 9).

Why not least squares (``arx.py``): the ARX estimate of thesis eq. 2.14 is consistent only when the disturbance
is white *after* filtering by ``A`` (Ljung 1999, 8.3; Soderstrom and Stoica 1989, 7.3).  VO2's disturbance is a
slow drift (the ``d(t)`` of thesis eq. 5.2) and breath noise, so the least-squares pole is pulled towards zero
and the static gain reads low (issue 15: -6 to -75 % on the simulated subjects).  The prediction-error
method with a model of the right *deterministic* part is consistent whatever the noise colour (OE) or,
with a noise model, also efficient (BJ), Ljung 1999 Theorem 8.2 and 8.3.

The general structure (Ljung 1999 eq. 4.33), with ``u``, ``y`` deviations from the operating point::

    A(q^-1) y(t) = q^-k B(q^-1) / F(q^-1) u(t) + C(q^-1) / D(q^-1) e(t)

    OE:    A = C = D = 1            y = q^-k B/F u + v              (v any stationary noise)
    BJ:    A = 1                    y = q^-k B/F u + C/D e
    ARMAX: F = D = 1                A y = q^-k B u + C e

The prediction error is ``eps(t) = D/C (A y - q^-k B/F u)`` (Ljung eq. 4.35); the estimate minimises
``sum eps^2`` (eq. 7.12 with the quadratic norm) by ``scipy.optimize.least_squares`` (trust-region
reflective, numerical Jacobian), started from the least-squares ARX estimate (ARMAX, OE) or from OE plus an
ARMA fit of its residual (BJ).  The initial state of the ``B/F`` filter is estimated with the parameters
(MATLAB's ``InitialCondition = 'estimate'``): with 45 samples and a 7-sample time constant the transient from
an unknown start is not negligible.

Parameter uncertainty: the asymptotic covariance ``P = lambda (Psi^T Psi)^-1`` (Ljung eq. 9.17-9.18,
``Psi = d eps / d theta``, ``lambda = eps^T eps / (N - p)``) holds when ``eps`` is white (BJ, ARMAX with the
right noise orders).  For OE the residual is the coloured disturbance itself; its covariance is then the
sandwich ``(Psi^T Psi)^-1 Psi^T R_v Psi (Psi^T Psi)^-1`` (Ljung eq. 9.42, ``R_v`` the residual's
covariance), here with ``R_v`` from an AR model of the residual fitted by least squares (order by AIC); a
``covariance="white"`` option gives the plain formula.  Gain and time-constant intervals come from ``P`` by
the delta method (first-order Taylor expansion, Ljung eq. 9.56), as normal intervals of +-1.96 sd.

Validation as in ``arx.py`` and the thesis: the model's deterministic part is *simulated* over the validation
data and scored with eq. 2.15 (``fit_percent``).  Orders are named ``oe<nb1><nf><k>`` (``bj<nb1><nc><nd><nf><k>``,
``armax<na><nb1><nc><k>``) after MATLAB's ``oe(data, [nb nf nk])``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Literal, Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from backend.domain.design.arx import Signal, estimate_arx, fit_percent
from backend.domain.runner.loop_guard import off_loop

__all__ = [
    "PolyModel",
    "CovarianceKind",
    "Z95",
    "estimate_oe",
    "estimate_bj",
    "estimate_armax",
    "simulate_model",
    "validation_fit",
    "static_gain_and_time_constant",
    "gain_tau_ci",
    "ar_spectrum_covariance",
    "OeIdentification",
    "identify_oe",
]

#: two-sided 95 % normal quantile (the intervals are normal, Ljung eq. 9.56)
Z95 = 1.959963984540054
CovarianceKind = Literal["white", "sandwich"]


@dataclass(frozen=True)
class PolyModel:
    """An estimated polynomial model (coefficients in ascending powers of q^-1, ``k`` the input delay).

    ``theta`` stacks ``b`` (``nb1``), ``a`` (``na``), ``f`` (``nf``), ``c`` (``nc``), ``d`` (``nd``) in that order,
    ``covariance`` is theirs (``len(theta)`` square), ``sigma2`` the prediction-error variance.
    """

    method: str
    k: int
    B: tuple[float, ...]
    F: tuple[float, ...] = (1.0,)
    A: tuple[float, ...] = (1.0,)
    C: tuple[float, ...] = (1.0,)
    D: tuple[float, ...] = (1.0,)
    theta: tuple[float, ...] = ()
    covariance: tuple[tuple[float, ...], ...] = ()
    sigma2: float = math.nan
    n_estimation: int = 0
    fit_pct: float | None = None
    covariance_kind: str = "white"
    converged: bool = True
    notes: tuple[str, ...] = field(default=())

    @property
    def nb1(self) -> int:
        return len(self.B)

    @property
    def na(self) -> int:
        return len(self.A) - 1

    @property
    def nf(self) -> int:
        return len(self.F) - 1

    @property
    def nc(self) -> int:
        return len(self.C) - 1

    @property
    def nd(self) -> int:
        return len(self.D) - 1

    @property
    def name(self) -> str:
        if self.method == "armax":
            return f"armax{self.na}{self.nb1}{self.nc}{self.k}"
        if self.method == "bj":
            return f"bj{self.nb1}{self.nc}{self.nd}{self.nf}{self.k}"
        return f"{self.method}{self.nb1}{self.nf}{self.k}"

    @property
    def n_parameters(self) -> int:
        return len(self.theta)

    @property
    def plant_den(self) -> tuple[float, ...]:
        """The deterministic part's denominator ``A F`` (``y = q^-k B / (A F) u`` without noise)."""
        return tuple(float(x) for x in np.convolve(self.A, self.F))

    def cov(self) -> np.ndarray:
        return np.asarray(self.covariance, dtype=float).reshape(len(self.theta), len(self.theta))

    def std(self) -> tuple[float, ...]:
        return tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(self.cov()))

    def with_fit(self, fit: float | None) -> "PolyModel":
        return PolyModel(self.method, self.k, self.B, self.F, self.A, self.C, self.D, self.theta, self.covariance,
                         self.sigma2, self.n_estimation, fit, self.covariance_kind, self.converged, self.notes)

    def to_dict(self) -> dict[str, object]:
        return {
            "method": self.method, "name": self.name, "k": self.k, "B": list(self.B), "F": list(self.F),
            "A": list(self.A), "C": list(self.C), "D": list(self.D), "theta": list(self.theta),
            "theta_std": list(self.std()), "sigma2": self.sigma2, "n_estimation": self.n_estimation,
            "fit_pct": self.fit_pct, "covariance_kind": self.covariance_kind, "converged": self.converged,
        }


# ------------------------------------------------------------------------------------------------ helpers


def _signals(u: Signal, y: Signal) -> tuple[np.ndarray, np.ndarray]:
    uu = np.asarray(u, dtype=float).ravel()
    yy = np.asarray(y, dtype=float).ravel()
    if uu.size != yy.size:
        raise ValueError(f"u and y must have the same length ({uu.size} != {yy.size})")
    if uu.size < 8 or not (np.all(np.isfinite(uu)) and np.all(np.isfinite(yy))):
        raise ValueError("need at least 8 finite samples of u and y")
    return uu, yy


def _stable(p: Signal) -> bool:
    a = np.asarray(p, dtype=float)
    return a.size <= 1 or bool(np.all(np.abs(np.roots(a)) < 1.0))


def _reflect(p: np.ndarray) -> np.ndarray:
    """Monic polynomial with its roots outside the unit circle reflected inside (same magnitude response shape)."""
    if p.size <= 1:
        return p
    r = np.roots(p)
    r = np.where(np.abs(r) >= 1.0, 0.98 / np.conj(r), r)
    return np.real(np.poly(r))


def _bk(B: np.ndarray, k: int) -> np.ndarray:
    return np.concatenate([np.zeros(k), B])


def _filter_state_size(B: np.ndarray, F: np.ndarray, k: int) -> int:
    return max(k + B.size, F.size) - 1


def _filtered(B: np.ndarray, F: np.ndarray, k: int, u: np.ndarray, zi: np.ndarray | None) -> np.ndarray:
    b = _bk(B, k)
    if zi is None or zi.size == 0:
        return lfilter(b, F, u)
    out, _ = lfilter(b, F, u, zi=zi)
    return out


def simulate_model(m: PolyModel, u: Signal, zi: Sequence[float] | None = None) -> np.ndarray:
    """The deterministic part's output ``q^-k B / (A F) u`` from state ``zi`` (zero: the operating point)."""
    uu = np.asarray(u, dtype=float).ravel()
    den = np.asarray(m.plant_den)
    b = _bk(np.asarray(m.B), m.k)
    if zi is None:
        return lfilter(b, den, uu)
    z = np.zeros(max(b.size, den.size) - 1)
    z[: min(len(zi), z.size)] = np.asarray(zi, dtype=float)[: z.size]
    out, _ = lfilter(b, den, uu, zi=z)
    return out


def _split_theta(theta: np.ndarray, nb1: int, na: int, nf: int, nc: int, nd: int) -> tuple[np.ndarray, ...]:
    i = 0
    B = theta[i : i + nb1]
    i += nb1
    A = np.concatenate([[1.0], theta[i : i + na]])
    i += na
    F = np.concatenate([[1.0], theta[i : i + nf]])
    i += nf
    C = np.concatenate([[1.0], theta[i : i + nc]])
    i += nc
    D = np.concatenate([[1.0], theta[i : i + nd]])
    i += nd
    return B, A, F, C, D, theta[i:]


def _residual_fn(
    u: np.ndarray, y: np.ndarray, orders: tuple[int, int, int, int, int], k: int, skip: int, offset_param: bool
) -> Callable[[np.ndarray], np.ndarray]:
    nb1, na, nf, nc, nd = orders

    def eps(x: np.ndarray) -> np.ndarray:
        B, A, F, C, D, rest = _split_theta(x, nb1, na, nf, nc, nd)
        zi, offset = (rest[:-1], rest[-1]) if offset_param else (rest, 0.0)
        w = _filtered(B, F, k, u, zi if zi.size else None)
        v = (lfilter(A, [1.0], y) - w) if na > 0 else (y - w)
        v = v - offset
        v = v[skip:]
        if nc == 0 and nd == 0:
            return v
        return lfilter(D, C, v)

    return eps


def ar_spectrum_covariance(v: np.ndarray, max_order: int = 10) -> np.ndarray:
    """``R_v`` (N x N Toeplitz) of an AR model of ``v`` fitted by least squares, order by AIC (Akaike 1974).

    The AR model's autocovariance is computed from its impulse response (a long MA expansion), which is
    the standard parametric estimate of a residual's covariance for the sandwich of Ljung eq. 9.42.
    """
    n = v.size
    best: tuple[float, np.ndarray, float] | None = None
    for p in range(0, min(max_order, n // 4) + 1):
        if p == 0:
            s2 = float(np.mean(v * v))
            a = np.array([1.0])
        else:
            phi = np.column_stack([-v[p - i - 1 : n - i - 1] for i in range(p)])
            coef, *_ = np.linalg.lstsq(phi, v[p:], rcond=None)
            a = np.concatenate([[1.0], coef])
            if not _stable(a):
                continue
            r = v[p:] - phi @ coef
            s2 = float(np.mean(r * r))
        aic = (n - p) * math.log(max(s2, 1e-300)) + 2 * p
        if best is None or aic < best[0]:
            best = (aic, a, s2)
    assert best is not None
    _, a, s2 = best
    h = lfilter([1.0], a, np.r_[1.0, np.zeros(4 * n - 1)])
    acov = np.array([s2 * float(np.dot(h[: h.size - j], h[j:])) for j in range(n)])
    idx = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    return acov[idx]


def _covariance(res: Any, n_model: int, eps: np.ndarray, kind: CovarianceKind) -> tuple[np.ndarray, float]:
    J: np.ndarray = np.asarray(res.jac, dtype=float)
    n, p_all = J.shape
    dof = max(n - p_all, 1)
    sigma2 = float(eps @ eps) / dof
    jtj_inv = np.linalg.pinv(J.T @ J)
    if kind == "white":
        cov_all = sigma2 * jtj_inv
    else:
        Rv = ar_spectrum_covariance(eps) * n / dof
        cov_all = jtj_inv @ (J.T @ Rv @ J) @ jtj_inv
    return cov_all[:n_model, :n_model], sigma2


#: Huber's tuning constant (95 % efficiency at the normal distribution, Huber 1981)
HUBER_C = 1.345


def _jacobian(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of the residual vector (the raw one, not scipy's loss-weighted ``jac``)."""
    cols = []
    for i in range(x.size):
        h = 1e-6 * max(1.0, abs(float(x[i])))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((fn(xp) - fn(xm)) / (2 * h))
    return np.column_stack(cols)


def _huber_covariance(J: np.ndarray, eps: np.ndarray, c: float, n_model: int,
                      kind: CovarianceKind) -> tuple[np.ndarray, float]:
    """M-estimator covariance (Huber 1981, 7.6): ``(J^T J)^-1 J^T R_psi J (J^T J)^-1 / mean(psi')^2`` with
    ``psi = clip(eps, -c, c)``; ``R_psi = var(psi) I`` for white residuals, the AR-based covariance of ``psi``
    for the sandwich."""
    n, p_all = J.shape
    dof = max(n - p_all, 1)
    psi = np.clip(eps, -c, c)
    dpsi = max(float(np.mean(np.abs(eps) <= c)), 1.0 / n)
    jtj_inv = np.linalg.pinv(J.T @ J)
    if kind == "white":
        cov_all = (float(psi @ psi) / dof) * jtj_inv / dpsi**2
    else:
        Rv = ar_spectrum_covariance(psi) * n / dof
        cov_all = jtj_inv @ (J.T @ Rv @ J) @ jtj_inv / dpsi**2
    return cov_all[:n_model, :n_model], float(eps @ eps) / dof


def _pem(
    method: str, u: np.ndarray, y: np.ndarray, k: int, orders: tuple[int, int, int, int, int], x0_model: np.ndarray,
    covariance: CovarianceKind, estimate_initial: bool = True, robust: bool = False, offset: bool = False,
) -> PolyModel:
    nb1, na, nf, nc, nd = orders
    skip = max(na, k + nb1 - 1) if na > 0 else 0
    n_zi = _filter_state_size(np.ones(nb1), np.ones(nf + 1), k) if (estimate_initial and nf > 0) else 0
    # the extra parameters: the B/F filter's initial state and, with ``offset``, an output offset (the record's
    # mean is not the operating point of a dynamic response: noise-free, mean removal leaves a constant that OE
    # cannot otherwise fit; with a slow drift the offset is nearly collinear with a pole near 1 and makes the
    # estimate erratic, so it is off by default, docs/vo2.md)
    n_off = 1 if offset else 0
    x0 = np.concatenate([x0_model, np.zeros(n_zi + n_off)])
    eps_fn = _residual_fn(u, y, orders, k, skip, offset)
    notes: list[str] = []
    res = least_squares(eps_fn, x0, method="lm", x_scale="jac", max_nfev=40 * x0.size)
    x = res.x
    B, A, F, C, D, _ = _split_theta(x, *orders)
    if not (_stable(F) and _stable(C) and _stable(D)):
        # restart from the reflected polynomials (Ljung 1999, 10.2: keep the predictor stable)
        F, C, D = _reflect(F), _reflect(C), _reflect(D)
        x1 = np.concatenate([B, A[1:], F[1:], C[1:], D[1:], np.zeros(n_zi + n_off)])
        res = least_squares(eps_fn, x1, method="lm", x_scale="jac", max_nfev=40 * x0.size)
        x = res.x
        B, A, F, C, D, _ = _split_theta(x, *orders)
        notes.append("restarted from reflected polynomials")
    n_model = nb1 + na + nf + nc + nd
    if robust:
        # Huber's M-estimate (Huber 1964; Ljung 1999, 15.2): quadratic for |eps| <= 1.345 s, linear beyond, with
        # s the residual's scale (1.4826 MAD) after the quadratic fit; 95 % efficient on Gaussian residuals,
        # a bounded influence for the outliers (hyperventilation episodes, thesis 5.5)
        e0 = eps_fn(x)
        scale = 1.4826 * float(np.median(np.abs(e0 - np.median(e0))))
        if scale > 0.0:
            c = HUBER_C * scale
            res = least_squares(eps_fn, x, method="trf", loss="huber", f_scale=c, x_scale="jac",
                                max_nfev=40 * x0.size)
            x = res.x
            B, A, F, C, D, _ = _split_theta(x, *orders)
            eps = eps_fn(x)
            J = _jacobian(eps_fn, x)
            cov, sigma2 = _huber_covariance(J, eps, c, n_model, covariance)
            notes.append(f"Huber loss, c = {c:.3g}")
        else:
            robust = False
    if not robust:
        eps = eps_fn(x)
        cov, sigma2 = _covariance(res, n_model, eps, covariance)
    ok = bool(res.success) and _stable(F) and _stable(C) and _stable(D)
    if not ok:
        notes.append("not converged to a stable predictor")
    return PolyModel(
        method, int(k), tuple(map(float, B)), tuple(map(float, F)), tuple(map(float, A)), tuple(map(float, C)),
        tuple(map(float, D)), tuple(map(float, x[:n_model])), tuple(tuple(map(float, r)) for r in cov), sigma2,
        int(u.size), None, covariance, ok, tuple(notes),
    )


def _check(nb1: int, nf: int, k: int) -> None:
    if nb1 < 1 or nf < 0 or k < 0:
        raise ValueError(f"invalid orders nb1={nb1}, nf={nf}, k={k}: need nb1 >= 1, nf >= 0, k >= 0")


# ------------------------------------------------------------------------------------------------ estimators


@off_loop
def estimate_oe(u: Signal, y: Signal, nb1: int, nf: int, k: int,
                covariance: CovarianceKind = "sandwich", robust: bool = False, offset: bool = False) -> PolyModel:
    """Output-error model ``y = q^-k B/F u + v`` (Ljung eq. 4.25), started from ARX(nf, nb1, k)'s A and B."""
    _check(nb1, nf, k)
    uu, yy = _signals(u, y)
    arx = estimate_arx(uu, yy, nf, nb1, k)
    f0 = np.asarray(arx.A[1:], dtype=float)
    if not _stable(np.r_[1.0, f0]):
        f0 = _reflect(np.r_[1.0, f0])[1:]
    x0 = np.concatenate([np.asarray(arx.B, dtype=float), f0])
    return _pem("oe", uu, yy, k, (nb1, 0, nf, 0, 0), x0, covariance, robust=robust, offset=offset)


@off_loop
def estimate_bj(u: Signal, y: Signal, nb1: int, nc: int, nd: int, nf: int, k: int,
                robust: bool = False) -> PolyModel:
    """Box-Jenkins ``y = q^-k B/F u + C/D e`` (Ljung eq. 4.31): OE first, then ARMA(nd, nc) of its residual
    (long AR then least squares, Hannan and Rissanen 1982) as the starting point of the joint minimisation."""
    _check(nb1, nf, k)
    uu, yy = _signals(u, y)
    oe = estimate_oe(uu, yy, nb1, nf, k, covariance="white")
    v = yy - simulate_model(oe, uu)
    c0, d0 = _hannan_rissanen(v, nc, nd)
    x0 = np.concatenate([np.asarray(oe.B), np.asarray(oe.F[1:]), c0, d0])
    return _pem("bj", uu, yy, k, (nb1, 0, nf, nc, nd), x0, "white", robust=robust)


@off_loop
def estimate_armax(u: Signal, y: Signal, na: int, nb1: int, nc: int, k: int) -> PolyModel:
    """ARMAX ``A y = q^-k B u + C e`` (Ljung eq. 4.15), started from ARX(na, nb1, k) and C = 1."""
    if na < 1:
        raise ValueError("ARMAX needs na >= 1")
    _check(nb1, 0, k)
    uu, yy = _signals(u, y)
    arx = estimate_arx(uu, yy, na, nb1, k)
    a0 = np.asarray(arx.A[1:], dtype=float)
    x0 = np.concatenate([np.asarray(arx.B, dtype=float), a0, np.zeros(nc)])
    return _pem("armax", uu, yy, k, (nb1, na, 0, nc, 0), x0, "white", estimate_initial=False)


def _hannan_rissanen(v: np.ndarray, nc: int, nd: int) -> tuple[np.ndarray, np.ndarray]:
    """Starting values of ``v = C/D e``: a long AR gives ``e``, then ``D v = C e`` by least squares."""
    if nc == 0 and nd == 0:
        return np.zeros(0), np.zeros(0)
    n = v.size
    p = max(nc + nd + 2, min(10, n // 5))
    phi = np.column_stack([-v[p - i - 1 : n - i - 1] for i in range(p)])
    coef, *_ = np.linalg.lstsq(phi, v[p:], rcond=None)
    e = np.zeros(n)
    e[p:] = v[p:] - phi @ coef
    m = max(nc, nd)
    rows = []
    for t in range(p + m, n):
        rows.append(np.r_[[-v[t - i - 1] for i in range(nd)], [e[t - j - 1] for j in range(nc)]])
    if len(rows) <= nc + nd:
        return np.zeros(nc), np.zeros(nd)
    X = np.asarray(rows)
    th, *_ = np.linalg.lstsq(X, v[p + m :], rcond=None)
    d0, c0 = th[:nd], th[nd:]
    if not _stable(np.r_[1.0, d0]):
        d0 = _reflect(np.r_[1.0, d0])[1:]
    if not _stable(np.r_[1.0, c0]):
        c0 = _reflect(np.r_[1.0, c0])[1:]
    return c0, d0


# ------------------------------------------------------------------------------------------------ validation


def validation_fit(m: PolyModel, u: Signal, y: Signal, start: int) -> float | None:
    """Eq. 2.15 of the deterministic part simulated over the whole record from the operating point, scored on
    ``[start, N)`` (the estimation part carries the state into the validation window); None if the model is
    unstable or its simulation overflows."""
    uu, yy = _signals(u, y)
    if not _stable(m.plant_den):
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        y_hat = simulate_model(m, uu)
        fit = fit_percent(yy[start:], y_hat[start:])
    return float(fit) if np.isfinite(fit) else None


# ------------------------------------------------------------------------------------------------ uncertainty


def static_gain_and_time_constant(B: Signal, den: Signal, ts: float) -> tuple[float, float | None]:
    """``B(1)/den(1)`` and, for a first-order ``den = 1 + f1 q^-1`` with ``0 < -f1 < 1``, ``-Ts / ln(-f1)``;
    for higher orders the time constant of the slowest real pole (``None`` if it is not real and positive)."""
    d = np.asarray(den, dtype=float)
    g = float(np.sum(B) / np.sum(d)) if abs(np.sum(d)) > 1e-12 else math.inf
    if d.size < 2:
        return g, None
    poles = np.roots(d)
    p = poles[np.argmax(np.abs(poles))]
    if abs(p.imag) > 1e-9 or not 0.0 < p.real < 1.0:
        return g, None
    return g, -ts / math.log(float(p.real))


def gain_tau_ci(m: PolyModel, ts: float, z: float = Z95) -> dict[str, object]:
    """Static gain and time constant of the deterministic part with delta-method standard deviations and
    normal intervals (Ljung eq. 9.56: ``var g = grad^T P grad``; numerical gradient, central differences)."""
    theta = np.asarray(m.theta, dtype=float)
    P = m.cov()
    nb1, na, nf = m.nb1, m.na, m.nf

    def fn(th: np.ndarray) -> tuple[float, float]:
        B, A, F, _, _, _ = _split_theta(np.r_[th, np.zeros(m.nc + m.nd)][: theta.size], nb1, na, nf, m.nc, m.nd)
        g, tau = static_gain_and_time_constant(B, np.convolve(A, F), ts)
        return g, (math.nan if tau is None else tau)

    g0, tau0 = fn(theta)
    grad = np.zeros((2, theta.size))
    for i in range(theta.size):
        h = 1e-6 * max(1.0, abs(theta[i]))
        tp, tm = theta.copy(), theta.copy()
        tp[i] += h
        tm[i] -= h
        gp, ap = fn(tp)
        gm, am = fn(tm)
        grad[:, i] = [(gp - gm) / (2 * h), (ap - am) / (2 * h)]
    sd_g = float(math.sqrt(max(grad[0] @ P @ grad[0], 0.0))) if P.size else math.nan
    sd_t = float(math.sqrt(max(grad[1] @ P @ grad[1], 0.0))) if P.size and math.isfinite(tau0) else math.nan
    return {
        "static_gain": g0, "static_gain_sd": sd_g, "gain_ci": [g0 - z * sd_g, g0 + z * sd_g],
        "time_constant_s": tau0 if math.isfinite(tau0) else None,
        "time_constant_sd_s": sd_t if math.isfinite(sd_t) else None,
        "time_constant_ci_s": [tau0 - z * sd_t, tau0 + z * sd_t] if math.isfinite(sd_t) else None,
        "level": 0.95 if abs(z - Z95) < 1e-9 else None,
    }


def _as_tuple_orders(orders: Iterable[Sequence[int]]) -> list[tuple[int, ...]]:
    return [tuple(int(v) for v in o) for o in orders]


# ------------------------------------------------------------------------------------------------ order choice


@dataclass(frozen=True)
class OeIdentification:
    """An OE order table (thesis Table 5.2's orders with ``na`` read as ``nf``), the chosen order and the final
    model: the chosen order re-estimated on the whole record (estimation and validation parts), with its
    uncertainty."""

    models: tuple[PolyModel, ...]
    chosen: PolyModel
    final: PolyModel
    split_index: int
    penalty_pct_per_parameter: float


@off_loop
def identify_oe(
    u: Signal, y: Signal, orders: Iterable[Sequence[int]], split: float = 0.5,
    penalty_pct_per_parameter: float = 4.0, covariance: CovarianceKind = "sandwich",
) -> OeIdentification:
    """Order selection by validation fit (thesis 2.2.3, Table 5.2), for OE models.

    ``u``, ``y``: deviations from the operating point.  ``orders``: ``(nf, nb1, k)`` (the ARX ``(na, nb1, k)``
    of Table 5.2 with the denominator now ``F``).  Each order is estimated on the first ``split`` of the data
    and its simulated output scored on the rest (eq. 2.15); the choice maximises ``fit - penalty x
    parameters`` as ``arx.choose_model`` does.  The chosen order is then re-estimated on all the samples
    (the validation only chose the order; twice the data halves the variance of the design model).
    """
    uu, yy = _signals(u, y)
    start = int(round(split * uu.size))
    if start < 8 or uu.size - start < 4:
        raise ValueError("not enough samples on each side of the estimation/validation split")
    models: list[PolyModel] = []
    for o in _as_tuple_orders(orders):
        if len(o) != 3:
            raise ValueError(f"an order is [nf, nb1, k], got {list(o)}")
        nf, nb1, k = o
        try:
            m = estimate_oe(uu[:start], yy[:start], nb1, max(nf, 1), k, covariance=covariance)
        except (ValueError, np.linalg.LinAlgError):
            continue
        fit = validation_fit(m, uu, yy, start) if m.converged else None
        models.append(m.with_fit(fit))
    scored = [m for m in models if m.fit_pct is not None]
    if not scored:
        raise ValueError("no OE model has a validation fit")
    chosen = max(scored, key=lambda m: (float(m.fit_pct or 0.0) - penalty_pct_per_parameter * m.n_parameters,
                                        -m.n_parameters))
    final = estimate_oe(uu, yy, chosen.nb1, chosen.nf, chosen.k, covariance=covariance).with_fit(chosen.fit_pct)
    return OeIdentification(tuple(models), chosen, final, start, penalty_pct_per_parameter)

"""Static two-variable maps ``y = f(theta_h, theta_k)`` fitted by least squares (thesis sections 4.3.5-4.3.6).

The Lokomat's passive actuator forces are modelled as functions of the hip and knee angles.  The thesis
fits a *sum of two one-variable Fourier series* (eq. 4.25) and compares it with piecewise-linear
interpolation (eq. 4.29, partitions of equal width "method I" or equal point count "method II") and with
polynomials (eq. 4.31), which it describes "in 1-D for simplicity but [...] easily extended to two
dimensional models".  **Our 2-D extension (a deliberate choice):** every family keeps the additive
structure of eq. 4.25, ``f(theta_h, theta_k) = g_h(theta_h) + g_k(theta_k)``, with ``g`` of the family's
form and the order ``n`` applied to each variable.  A tensor-product grid would leave most cells empty,
because the gait data lie on a closed curve in the (theta_h, theta_k) plane.

Orders: Fourier ``n`` harmonics per variable (``1 + 4n`` parameters, regressors exactly as eq. 4.27);
polynomial degree ``n`` per variable (``1 + 2n``); interpolation ``n`` sub-domains per variable, each a
line ``a_j + b_j theta`` (eq. 4.29), ``4n`` parameters of which one is redundant (both variables' pieces
each sum to a constant), which the minimum-norm least-squares solution handles.

Fitting: the thesis solves the normal equations (eq. 2.14).  We call :func:`numpy.linalg.lstsq` (SVD)
instead, because ``Phi^T Phi`` becomes nearly singular at high Fourier orders over the limited angle
range (the thesis's own "Limitations on the Fourier Series Order"); the solution is the same where
the normal equations are well posed.  Quality is the fit criterion of eq. 2.15 (:func:`fit_pct`).  The
model is chosen by the fit on validation data: the first half of the passive data fits, the second
half validates (section 4.3.5), which :func:`select_map` implements.

Every fitted map is a frozen dataclass that evaluates one sample in plain Python (``map(th, tk)``,
a few microseconds, for the control loop), a whole array with numpy (``map.predict``), and round-trips
through a plain JSON-able dict (``to_dict`` / :func:`map_from_dict`) so that a session's passive model
can be stored and reused later (thesis Table 4.2 re-uses models across days).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any, Iterable, Literal, Protocol, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

MapKind = Literal["fourier", "interp_equal_width", "interp_equal_count", "polynomial"]

#: the four model structures of thesis Table 4.3, in its column order
MAP_KINDS: tuple[MapKind, ...] = ("fourier", "interp_equal_width", "interp_equal_count", "polynomial")

#: column titles as printed in thesis Table 4.3
KIND_TITLES: dict[str, str] = {
    "fourier": "Fourier",
    "interp_equal_width": "Interp. I",
    "interp_equal_count": "Interp. II",
    "polynomial": "Polynomial",
}

#: fewest training points a sub-domain of a piecewise-linear map may hold (a line needs 2; one more so
#: that the line is not an exact fit through its points).  Method I fails below this (thesis 4.3.6:
#: equal-width partitions "can lead to sub-domains being created that have no data points").
MIN_POINTS_PER_PARTITION = 3


def fit_pct(y: ArrayLike, y_hat: ArrayLike) -> float:
    """Fit criterion, thesis eq. 2.15: ``100 * (1 - ||y - y_hat|| / ||y - mean(y)||)`` in percent.

    100 is a perfect model, 0 is no better than the mean, negative is worse than the mean (Table 4.2
    has such values).  Raises ``ValueError`` for a constant ``y`` (the criterion is undefined).
    """
    y_arr = np.asarray(y, dtype=float)
    e = y_arr - np.asarray(y_hat, dtype=float)
    d = y_arr - y_arr.mean()
    den = float(np.dot(d, d))
    if den <= 0.0:
        raise ValueError("fit criterion undefined for a constant output")
    return 100.0 * (1.0 - math.sqrt(float(np.dot(e, e)) / den))


class StaticMap(Protocol):
    """What every fitted map offers."""

    kind: str
    order: int

    def __call__(self, theta_h_rad: float, theta_k_rad: float) -> float: ...

    def predict(self, theta_h_rad: ArrayLike, theta_k_rad: ArrayLike) -> NDArray[np.float64]: ...

    def to_dict(self) -> dict[str, Any]: ...

    @property
    def n_params(self) -> int: ...


# ----------------------------------------------------------------------------------------------- Fourier


def fourier_regressors(theta_h_rad: ArrayLike, theta_k_rad: ArrayLike, order: int) -> NDArray[np.float64]:
    """Regressor matrix ``Phi`` of thesis eq. 4.27 (rows ``phi(i)^T``), order ``n`` = ``order``.

    Columns: ``1/2, cos th, sin th, cos tk, sin tk, ..., cos n th, sin n th, cos n tk, sin n tk``.
    """
    th = np.asarray(theta_h_rad, dtype=float)
    tk = np.asarray(theta_k_rad, dtype=float)
    cols = [np.full(th.shape, 0.5)]
    for k in range(1, order + 1):
        cols += [np.cos(k * th), np.sin(k * th), np.cos(k * tk), np.sin(k * tk)]
    return np.column_stack(cols)


@dataclass(frozen=True, slots=True)
class FourierMap:
    """Two-variable Fourier series of order ``n``, thesis eq. 4.25.

    ``coef`` is the parameter vector of eq. 4.27: ``(a0, a1, b1, c1, d1, ..., an, bn, cn, dn)``.
    """

    order: int
    coef: tuple[float, ...]
    kind: str = "fourier"

    @property
    def n_params(self) -> int:
        return len(self.coef)

    def __call__(self, theta_h_rad: float, theta_k_rad: float) -> float:
        # Plain Python; cos(k x), sin(k x) by the angle-addition recurrence: 4 trig calls per sample.
        c = self.coef
        ch1, sh1 = math.cos(theta_h_rad), math.sin(theta_h_rad)
        ck1, sk1 = math.cos(theta_k_rad), math.sin(theta_k_rad)
        ch, sh, ck, sk = ch1, sh1, ck1, sk1
        y = 0.5 * c[0]
        i = 1
        for _ in range(self.order):
            y += c[i] * ch + c[i + 1] * sh + c[i + 2] * ck + c[i + 3] * sk
            i += 4
            ch, sh = ch * ch1 - sh * sh1, sh * ch1 + ch * sh1
            ck, sk = ck * ck1 - sk * sk1, sk * ck1 + ck * sk1
        return y

    def predict(self, theta_h_rad: ArrayLike, theta_k_rad: ArrayLike) -> NDArray[np.float64]:
        return fourier_regressors(theta_h_rad, theta_k_rad, self.order) @ np.asarray(self.coef)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "order": self.order, "coef": list(self.coef)}


def fit_fourier_map(theta_h_rad: ArrayLike, theta_k_rad: ArrayLike, y: ArrayLike, order: int) -> FourierMap:
    """Least-squares Fourier map (eqs. 4.25-4.27, criterion 4.26)."""
    if order < 1:
        raise ValueError("Fourier order must be >= 1")
    phi = fourier_regressors(theta_h_rad, theta_k_rad, order)
    coef = _lstsq(phi, y)
    return FourierMap(order=order, coef=tuple(float(v) for v in coef))


# -------------------------------------------------------------------------------------------- polynomial


@dataclass(frozen=True, slots=True)
class PolynomialMap:
    """Sum of two one-variable polynomials of degree ``n`` (thesis eq. 4.31 per variable).

    Each angle is first scaled to about [-1, 1] over the training range (``(theta - center) / half_range``)
    to keep the least-squares problem well conditioned; ``coef = (c0, p1..pn, q1..qn)`` are the
    coefficients of the scaled hip (p) and knee (q) variables.
    """

    order: int
    center_h: float
    scale_h: float
    center_k: float
    scale_k: float
    coef: tuple[float, ...]
    kind: str = "polynomial"

    @property
    def n_params(self) -> int:
        return len(self.coef)

    def __call__(self, theta_h_rad: float, theta_k_rad: float) -> float:
        n = self.order
        c = self.coef
        u = (theta_h_rad - self.center_h) / self.scale_h
        v = (theta_k_rad - self.center_k) / self.scale_k
        ph = 0.0
        pk = 0.0
        for j in range(n, 0, -1):  # Horner, no constant term in either
            ph = (ph + c[j]) * u
            pk = (pk + c[n + j]) * v
        return c[0] + ph + pk

    def predict(self, theta_h_rad: ArrayLike, theta_k_rad: ArrayLike) -> NDArray[np.float64]:
        return self._regressors(theta_h_rad, theta_k_rad) @ np.asarray(self.coef)

    def _regressors(self, theta_h_rad: ArrayLike, theta_k_rad: ArrayLike) -> NDArray[np.float64]:
        return _polynomial_regressors(
            (np.asarray(theta_h_rad, dtype=float) - self.center_h) / self.scale_h,
            (np.asarray(theta_k_rad, dtype=float) - self.center_k) / self.scale_k,
            self.order,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "order": self.order,
            "center_h": self.center_h,
            "scale_h": self.scale_h,
            "center_k": self.center_k,
            "scale_k": self.scale_k,
            "coef": list(self.coef),
        }


def _polynomial_regressors(u: NDArray[np.float64], v: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    cols = [np.ones(u.shape)]
    cols += [u**j for j in range(1, order + 1)]
    cols += [v**j for j in range(1, order + 1)]
    return np.column_stack(cols)


def _center_scale(x: NDArray[np.float64]) -> tuple[float, float]:
    lo, hi = float(x.min()), float(x.max())
    half = 0.5 * (hi - lo)
    return 0.5 * (hi + lo), (half if half > 0.0 else 1.0)


def fit_polynomial_map(
    theta_h_rad: ArrayLike, theta_k_rad: ArrayLike, y: ArrayLike, order: int
) -> PolynomialMap:
    """Least-squares additive polynomial map (eq. 4.31 per variable, criterion 4.26)."""
    if order < 1:
        raise ValueError("polynomial order must be >= 1")
    th = np.asarray(theta_h_rad, dtype=float)
    tk = np.asarray(theta_k_rad, dtype=float)
    ch, sh = _center_scale(th)
    ck, sk = _center_scale(tk)
    phi = _polynomial_regressors((th - ch) / sh, (tk - ck) / sk, order)
    coef = _lstsq(phi, y)
    return PolynomialMap(order, ch, sh, ck, sk, tuple(float(v) for v in coef))


# ------------------------------------------------------------------------------- piecewise-linear (4.29)

PartitionMethod = Literal["equal_width", "equal_count"]


class EmptyPartitionError(ValueError):
    """A sub-domain of a piecewise-linear map holds too few training points to fit its line."""


@dataclass(frozen=True, slots=True)
class PiecewiseLinearMap:
    """Sum of two piecewise-linear functions of ``n`` sub-domains each (thesis eq. 4.29 per variable).

    ``method="equal_width"`` is interpolation method I (equal-width sub-domains; the sub-domain is found
    in O(1) by eq. 4.30), ``"equal_count"`` method II (equal number of training points per sub-domain;
    found by binary search, O(log n), rather than the linear "search" the thesis calls sluggish).
    ``edges_*`` are the ``n + 1`` sub-domain boundaries (training minimum and maximum at the ends);
    angles beyond them use the first or last line (linear extrapolation).  ``a_*``/``b_*`` are the
    intercept and slope of each sub-domain's line.  The map is discontinuous at the boundaries, as
    the thesis notes.
    """

    method: str
    order: int
    edges_h: tuple[float, ...]
    edges_k: tuple[float, ...]
    a_h: tuple[float, ...]
    b_h: tuple[float, ...]
    a_k: tuple[float, ...]
    b_k: tuple[float, ...]

    @property
    def kind(self) -> str:
        return "interp_" + self.method

    @property
    def n_params(self) -> int:
        return 4 * self.order

    def _index(self, theta: float, edges: tuple[float, ...]) -> int:
        n = self.order
        if self.method == "equal_width":
            # eq. 4.30, ceil(theta / width) with 1-based partitions; the thesis's form assumes the range
            # starts at 0, so we subtract the lower edge first (the evident intent).
            width = (edges[-1] - edges[0]) / n
            j = math.ceil((theta - edges[0]) / width) - 1
        else:
            j = bisect.bisect_right(edges, theta, 1, n) - 1
        return 0 if j < 0 else (n - 1 if j >= n else j)

    def __call__(self, theta_h_rad: float, theta_k_rad: float) -> float:
        i = self._index(theta_h_rad, self.edges_h)
        j = self._index(theta_k_rad, self.edges_k)
        return self.a_h[i] + self.b_h[i] * theta_h_rad + self.a_k[j] + self.b_k[j] * theta_k_rad

    def predict(self, theta_h_rad: ArrayLike, theta_k_rad: ArrayLike) -> NDArray[np.float64]:
        th = np.asarray(theta_h_rad, dtype=float)
        tk = np.asarray(theta_k_rad, dtype=float)
        ih = _partition_index(th, self.edges_h, self.method)
        ik = _partition_index(tk, self.edges_k, self.method)
        a_h, b_h = np.asarray(self.a_h), np.asarray(self.b_h)
        a_k, b_k = np.asarray(self.a_k), np.asarray(self.b_k)
        return a_h[ih] + b_h[ih] * th + a_k[ik] + b_k[ik] * tk

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "order": self.order,
            "edges_h": list(self.edges_h),
            "edges_k": list(self.edges_k),
            "a_h": list(self.a_h),
            "b_h": list(self.b_h),
            "a_k": list(self.a_k),
            "b_k": list(self.b_k),
        }


def _partition_edges(x: NDArray[np.float64], n: int, method: str) -> NDArray[np.float64]:
    if method == "equal_width":
        return np.linspace(float(x.min()), float(x.max()), n + 1)
    if method == "equal_count":
        return np.quantile(x, np.linspace(0.0, 1.0, n + 1))
    raise ValueError(f"unknown partition method {method!r}")


def _partition_index(x: NDArray[np.float64], edges: Sequence[float], method: str) -> NDArray[np.intp]:
    n = len(edges) - 1
    e = np.asarray(edges, dtype=float)
    if method == "equal_width":
        width = (e[-1] - e[0]) / n
        j = np.ceil((x - e[0]) / width).astype(np.intp) - 1
    else:
        j = np.searchsorted(e[1:n], x, side="right").astype(np.intp)
    return np.clip(j, 0, n - 1)


def fit_piecewise_linear_map(
    theta_h_rad: ArrayLike,
    theta_k_rad: ArrayLike,
    y: ArrayLike,
    order: int,
    method: PartitionMethod,
    min_points: int = MIN_POINTS_PER_PARTITION,
) -> PiecewiseLinearMap:
    """Least-squares additive piecewise-linear map (eq. 4.29 per variable, criterion 4.26).

    All sub-domains of both variables are fitted jointly (one least-squares problem), because the two
    variables' contributions add.  Raises :class:`EmptyPartitionError` when a sub-domain has fewer than
    ``min_points`` training points (typical of method I at high ``order``).
    """
    if order < 1:
        raise ValueError("number of partitions must be >= 1")
    th = np.asarray(theta_h_rad, dtype=float)
    tk = np.asarray(theta_k_rad, dtype=float)
    eh = _partition_edges(th, order, method)
    ek = _partition_edges(tk, order, method)
    if eh[-1] <= eh[0] or ek[-1] <= ek[0]:
        raise ValueError("an input variable is constant: no partitions possible")
    ih = _partition_index(th, eh, method)
    ik = _partition_index(tk, ek, method)
    for name, idx in (("hip", ih), ("knee", ik)):
        counts = np.bincount(idx, minlength=order)
        if counts.min() < min_points:
            raise EmptyPartitionError(
                f"{method} partition of the {name} angle into {order}: a sub-domain holds "
                f"{int(counts.min())} points (< {min_points})"
            )
    n_rows = th.size
    phi = np.zeros((n_rows, 4 * order))
    rows = np.arange(n_rows)
    phi[rows, ih] = 1.0
    phi[rows, order + ih] = th
    phi[rows, 2 * order + ik] = 1.0
    phi[rows, 3 * order + ik] = tk
    coef = _lstsq(phi, y)
    n = order
    return PiecewiseLinearMap(
        method=method,
        order=order,
        edges_h=tuple(float(v) for v in eh),
        edges_k=tuple(float(v) for v in ek),
        a_h=tuple(float(v) for v in coef[0:n]),
        b_h=tuple(float(v) for v in coef[n : 2 * n]),
        a_k=tuple(float(v) for v in coef[2 * n : 3 * n]),
        b_k=tuple(float(v) for v in coef[3 * n : 4 * n]),
    )


# ------------------------------------------------------------------------------------ common / selection

AnyMap = Union[FourierMap, PolynomialMap, PiecewiseLinearMap]


def _lstsq(phi: NDArray[np.float64], y: ArrayLike) -> NDArray[np.float64]:
    y_arr = np.asarray(y, dtype=float)
    if phi.shape[0] < phi.shape[1]:
        raise ValueError(f"{phi.shape[0]} samples cannot fit {phi.shape[1]} parameters")
    coef, *_ = np.linalg.lstsq(phi, y_arr, rcond=None)
    return coef


def fit_map(kind: str, order: int, theta_h_rad: ArrayLike, theta_k_rad: ArrayLike, y: ArrayLike) -> AnyMap:
    """Fit a map of the given ``kind`` (one of :data:`MAP_KINDS`) and ``order`` by least squares."""
    if kind == "fourier":
        return fit_fourier_map(theta_h_rad, theta_k_rad, y, order)
    if kind == "polynomial":
        return fit_polynomial_map(theta_h_rad, theta_k_rad, y, order)
    if kind == "interp_equal_width":
        return fit_piecewise_linear_map(theta_h_rad, theta_k_rad, y, order, "equal_width")
    if kind == "interp_equal_count":
        return fit_piecewise_linear_map(theta_h_rad, theta_k_rad, y, order, "equal_count")
    raise ValueError(f"unknown map kind {kind!r}")


def map_from_dict(d: dict[str, Any]) -> AnyMap:
    """Rebuild a map from :meth:`to_dict` output (e.g. a passive model stored as JSON)."""
    kind = d["kind"]
    if kind == "fourier":
        return FourierMap(order=int(d["order"]), coef=tuple(float(v) for v in d["coef"]))
    if kind == "polynomial":
        return PolynomialMap(
            int(d["order"]),
            float(d["center_h"]),
            float(d["scale_h"]),
            float(d["center_k"]),
            float(d["scale_k"]),
            tuple(float(v) for v in d["coef"]),
        )
    if kind in ("interp_equal_width", "interp_equal_count"):
        return PiecewiseLinearMap(
            method=kind.removeprefix("interp_"),
            order=int(d["order"]),
            edges_h=tuple(float(v) for v in d["edges_h"]),
            edges_k=tuple(float(v) for v in d["edges_k"]),
            a_h=tuple(float(v) for v in d["a_h"]),
            b_h=tuple(float(v) for v in d["b_h"]),
            a_k=tuple(float(v) for v in d["a_k"]),
            b_k=tuple(float(v) for v in d["b_k"]),
        )
    raise ValueError(f"unknown map kind {kind!r}")


@dataclass(frozen=True, slots=True)
class Candidate:
    """A model structure to try: ``kind`` and ``order``."""

    kind: str
    order: int


def default_candidates(
    fourier_orders: Iterable[int] = range(1, 9),
    interp_orders: Iterable[int] = range(2, 17),
    polynomial_orders: Iterable[int] = range(1, 9),
) -> tuple[Candidate, ...]:
    """The structures compared in thesis Table 4.3 over a range of orders (Fig. 4.12 shows Fourier 1-8)."""
    interp = tuple(interp_orders)
    return (
        tuple(Candidate("fourier", n) for n in fourier_orders)
        + tuple(Candidate("interp_equal_width", n) for n in interp)
        + tuple(Candidate("interp_equal_count", n) for n in interp)
        + tuple(Candidate("polynomial", n) for n in polynomial_orders)
    )


@dataclass(frozen=True, slots=True)
class CandidateResult:
    """A candidate's fitted map (on the training part) and its validation fit (eq. 2.15), or why it failed."""

    kind: str
    order: int
    fit_pct: float | None
    model: AnyMap | None
    error: str | None = None


def split_index(n_samples: int, split: float = 0.5) -> int:
    """Index where training ends and validation starts (thesis 4.3.5: "two portions of equal size")."""
    if not 0.0 < split < 1.0:
        raise ValueError("split must be in (0, 1)")
    k = int(round(n_samples * split))
    if k < 1 or k >= n_samples:
        raise ValueError("too few samples to split into training and validation parts")
    return k


def evaluate_candidates(
    theta_h_rad: ArrayLike,
    theta_k_rad: ArrayLike,
    y: ArrayLike,
    candidates: Sequence[Candidate] | None = None,
    split: float = 0.5,
) -> list[CandidateResult]:
    """Fit each candidate on the first ``split`` of the data and score it on the rest (eq. 2.15)."""
    th = np.asarray(theta_h_rad, dtype=float)
    tk = np.asarray(theta_k_rad, dtype=float)
    y_arr = np.asarray(y, dtype=float)
    if not (th.shape == tk.shape == y_arr.shape) or th.ndim != 1:
        raise ValueError("theta_h, theta_k and y must be 1-D arrays of equal length")
    k = split_index(th.size, split)
    out: list[CandidateResult] = []
    for c in candidates if candidates is not None else default_candidates():
        try:
            m = fit_map(c.kind, c.order, th[:k], tk[:k], y_arr[:k])
        except ValueError as exc:  # includes EmptyPartitionError and too few samples
            out.append(CandidateResult(c.kind, c.order, None, None, str(exc)))
            continue
        fit = fit_pct(y_arr[k:], m.predict(th[k:], tk[k:]))
        out.append(CandidateResult(c.kind, c.order, fit if math.isfinite(fit) else None, m))
    return out


@dataclass(frozen=True, slots=True)
class MapSelection:
    """Result of :func:`select_map`: the best map by validation fit, and every candidate's result."""

    best: AnyMap
    fit_pct: float
    results: tuple[CandidateResult, ...]

    def best_by_kind(self) -> dict[str, tuple[int, float]]:
        """Per structure, its best ``(order, validation fit %)``: one row of thesis Table 4.3."""
        return best_by_kind(self.results)


def best_by_kind(results: Iterable[CandidateResult]) -> dict[str, tuple[int, float]]:
    """Per model kind, the order with the highest validation fit and that fit (Table 4.3's entries)."""
    best: dict[str, tuple[int, float]] = {}
    for r in results:
        if r.fit_pct is None:
            continue
        if r.kind not in best or r.fit_pct > best[r.kind][1]:
            best[r.kind] = (r.order, r.fit_pct)
    return best


def select_map(
    theta_h_rad: ArrayLike,
    theta_k_rad: ArrayLike,
    y: ArrayLike,
    candidates: Sequence[Candidate] | None = None,
    split: float = 0.5,
) -> MapSelection:
    """Choose structure and order by validation fit (thesis 4.5: "the model yielding the best result")."""
    results = evaluate_candidates(theta_h_rad, theta_k_rad, y, candidates, split)
    ok = [r for r in results if r.fit_pct is not None and r.model is not None]
    if not ok:
        raise ValueError("no candidate model could be fitted")
    top = max(ok, key=lambda r: r.fit_pct)  # type: ignore[arg-type, return-value]
    assert top.model is not None and top.fit_pct is not None
    return MapSelection(best=top.model, fit_pct=top.fit_pct, results=tuple(results))

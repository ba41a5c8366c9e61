"""Static two-variable maps ``y = f(theta_h, theta_k)`` fitted by least squares (thesis sections 4.3.5-4.3.6).

The Lokomat's passive actuator forces are modelled as functions of the hip and knee angles.  The thesis
fits a *sum of two one-variable Fourier series* (eq. 4.25) and compares it with piecewise-linear
interpolation (eq. 4.29, sub-domains of equal width "method I" or equal point count "method II") and
with polynomials (eq. 4.31), which it describes "in 1-D for simplicity but [...] easily extended to two
dimensional models".  **Our 2-D extensions (deliberate choices):**

* Fourier: exactly eq. 4.25, ``g_h(theta_h) + g_k(theta_k)``, ``n`` harmonics each (``1 + 4n``
  parameters, regressors as eq. 4.27).
* Polynomial: the same additive structure, degree ``n`` per variable (``1 + 2n`` parameters).  Table
  4.3 has polynomial fits within a point or so of the Fourier fits for every subject, which is what an
  additive structure of similar flexibility gives.
* Interpolation: ``n x n`` cells of the (theta_h, theta_k) plane, each with its own plane
  ``a + b theta_h + c theta_k`` fitted on its own points, as the thesis says the sub-domains are
  ("must be done for each sub-domain separately").  This is not additive, and on gait data (a closed
  curve in the plane, where an additive sum cannot tell swing from stance at equal angles) method II
  fits best, as in Table 4.3 for S1 and S2.  See :class:`PiecewiseLinearMap` for the partitions.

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

from backend.domain.runner.loop_guard import off_loop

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

#: fewest training points a cell of a piecewise-linear map may hold (a plane needs 3; one more so that
#: the plane is not an exact fit through its points).  Method I fails below this (thesis 4.3.6:
#: equal-width partitions "can lead to sub-domains being created that have no data points").
MIN_POINTS_PER_PARTITION = 4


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


@off_loop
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


@off_loop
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
    """A sub-domain of a piecewise-linear map holds too few training points to fit its plane."""


@dataclass(frozen=True, slots=True)
class PiecewiseLinearMap:
    """Piecewise-linear map over ``n x n`` cells of the (theta_h, theta_k) plane (thesis eq. 4.29 in 2-D).

    Each cell (sub-domain) has its own plane ``a + b theta_h + c theta_k``, the 2-D form of eq. 4.29's
    ``a_j + b_j theta``, fitted by least squares on that cell's points alone ("must be done for each
    sub-domain separately", thesis 4.3.6).  The map is discontinuous at cell boundaries, as the thesis
    notes.

    * ``method="equal_width"`` (interpolation method I): an equal-width grid, ``edges_h`` and
      ``edges_k[0]`` (``n + 1`` boundaries each); the cell is found in O(1) by eq. 4.30.  The gait data
      lie on a closed curve, so many cells are empty: a cell with fewer than ``min_points`` training
      points uses the plane of the nearest populated cell (``planes`` holds a plane for every cell).
      This is the method's weakness the thesis names (sub-domains "that have no data points").
    * ``method="equal_count"`` (method II): ``n`` hip-angle bands holding equal numbers of points, each
      split into ``n`` knee-angle cells holding equal numbers of points (``edges_k[i]`` per band), so
      every cell has the same count; the cell is found by two binary searches, O(log n), instead of
      the "searching through the data" the thesis calls sluggish.

    Angles beyond the outer boundaries use the outermost cell's plane.  ``planes[i * n + j]`` is the
    ``(a, b, c)`` of hip band ``i``, knee cell ``j``.
    """

    method: str
    order: int
    edges_h: tuple[float, ...]
    edges_k: tuple[tuple[float, ...], ...]
    planes: tuple[tuple[float, float, float], ...]

    @property
    def kind(self) -> str:
        return "interp_" + self.method

    @property
    def n_params(self) -> int:
        return 3 * self.order * self.order

    def _cell(self, theta_h: float, theta_k: float) -> int:
        n = self.order
        eh = self.edges_h
        if self.method == "equal_width":
            # eq. 4.30, ceil(theta / width) with 1-based partitions; the thesis's form assumes the range
            # starts at 0, so we subtract the lower edge first (the evident intent).
            ek = self.edges_k[0]
            i = math.ceil((theta_h - eh[0]) / ((eh[-1] - eh[0]) / n)) - 1
            j = math.ceil((theta_k - ek[0]) / ((ek[-1] - ek[0]) / n)) - 1
        else:
            i = bisect.bisect_right(eh, theta_h, 1, n) - 1
            i = 0 if i < 0 else (n - 1 if i >= n else i)
            j = bisect.bisect_right(self.edges_k[i], theta_k, 1, n) - 1
        i = 0 if i < 0 else (n - 1 if i >= n else i)
        j = 0 if j < 0 else (n - 1 if j >= n else j)
        return i * n + j

    def __call__(self, theta_h_rad: float, theta_k_rad: float) -> float:
        a, b, c = self.planes[self._cell(theta_h_rad, theta_k_rad)]
        return a + b * theta_h_rad + c * theta_k_rad

    def cells(self, theta_h_rad: ArrayLike, theta_k_rad: ArrayLike) -> NDArray[np.intp]:
        """Cell index of each sample (vectorised :meth:`_cell`)."""
        th = np.asarray(theta_h_rad, dtype=float)
        tk = np.asarray(theta_k_rad, dtype=float)
        n = self.order
        eh = np.asarray(self.edges_h)
        if self.method == "equal_width":
            ek = np.asarray(self.edges_k[0])
            i = np.ceil((th - eh[0]) / ((eh[-1] - eh[0]) / n)).astype(np.intp) - 1
            j = np.ceil((tk - ek[0]) / ((ek[-1] - ek[0]) / n)).astype(np.intp) - 1
            i = np.clip(i, 0, n - 1)
        else:
            i = np.clip(np.searchsorted(eh[1:n], th, side="right"), 0, n - 1)
            ek_all = np.asarray(self.edges_k)  # (n, n + 1)
            inner = ek_all[i][:, 1:n]
            j = (inner <= tk[:, None]).sum(axis=1)
        j = np.clip(j, 0, n - 1)
        return (i * n + j).astype(np.intp)

    def predict(self, theta_h_rad: ArrayLike, theta_k_rad: ArrayLike) -> NDArray[np.float64]:
        th = np.asarray(theta_h_rad, dtype=float)
        tk = np.asarray(theta_k_rad, dtype=float)
        p = np.asarray(self.planes, dtype=float)[self.cells(th, tk)]
        return p[:, 0] + p[:, 1] * th + p[:, 2] * tk

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "order": self.order,
            "edges_h": list(self.edges_h),
            "edges_k": [list(e) for e in self.edges_k],
            "planes": [list(p) for p in self.planes],
        }


def _cell_planes(
    cell: NDArray[np.intp],
    th: NDArray[np.float64],
    tk: NDArray[np.float64],
    y: NDArray[np.float64],
    n_cells: int,
    min_points: int,
) -> list[tuple[float, float, float] | None]:
    """Least-squares plane of each cell (None for cells with fewer than ``min_points`` points).

    The 3x3 normal equations of all cells are built at once from per-cell sums (``bincount``) and solved
    as one stacked system, centred on each cell's mean for conditioning; cells whose system is
    singular fall back to ``lstsq``.  (One ``lstsq`` per cell was the slow part of model selection.)
    """
    cnt = np.bincount(cell, minlength=n_cells).astype(float)
    safe = np.maximum(cnt, 1.0)
    mh = np.bincount(cell, th, n_cells) / safe
    mk = np.bincount(cell, tk, n_cells) / safe
    my = np.bincount(cell, y, n_cells) / safe
    u, v, w = th - mh[cell], tk - mk[cell], y - my[cell]
    suu = np.bincount(cell, u * u, n_cells)
    suv = np.bincount(cell, u * v, n_cells)
    svv = np.bincount(cell, v * v, n_cells)
    suw = np.bincount(cell, u * w, n_cells)
    svw = np.bincount(cell, v * w, n_cells)
    det = suu * svv - suv * suv
    out: list[tuple[float, float, float] | None] = [None] * n_cells
    scale = np.maximum(suu * svv, 1e-300)
    for c in range(n_cells):
        if cnt[c] < min_points:
            continue
        if det[c] > 1e-12 * scale[c]:
            b = (svv[c] * suw[c] - suv[c] * svw[c]) / det[c]
            k = (suu[c] * svw[c] - suv[c] * suw[c]) / det[c]
        else:
            sel = cell == c
            coef, *_ = np.linalg.lstsq(np.column_stack([u[sel], v[sel]]), w[sel], rcond=None)
            b, k = float(coef[0]), float(coef[1])
        out[c] = (float(my[c] - b * mh[c] - k * mk[c]), float(b), float(k))
    return out


@off_loop
def fit_piecewise_linear_map(
    theta_h_rad: ArrayLike,
    theta_k_rad: ArrayLike,
    y: ArrayLike,
    order: int,
    method: PartitionMethod,
    min_points: int = MIN_POINTS_PER_PARTITION,
) -> PiecewiseLinearMap:
    """Least-squares piecewise-linear map on ``order x order`` cells (eq. 4.29 in 2-D, criterion 4.26).

    Raises :class:`EmptyPartitionError` when method II's cells would hold fewer than ``min_points``
    points, or when method I has no populated cell at all.
    """
    if order < 1:
        raise ValueError("number of partitions must be >= 1")
    th = np.asarray(theta_h_rad, dtype=float)
    tk = np.asarray(theta_k_rad, dtype=float)
    y_arr = np.asarray(y, dtype=float)
    n = order
    if np.ptp(th) <= 0.0 or np.ptp(tk) <= 0.0:
        raise ValueError("an input variable is constant: no partitions possible")
    if method == "equal_width":
        eh = np.linspace(th.min(), th.max(), n + 1)
        ek_rows = [np.linspace(tk.min(), tk.max(), n + 1)]
    elif method == "equal_count":
        if th.size < min_points * n * n:
            raise EmptyPartitionError(
                f"{th.size} points cannot fill {n}x{n} equal-count cells with {min_points} points each"
            )
        eh = np.quantile(th, np.linspace(0.0, 1.0, n + 1))
        band = np.clip(np.searchsorted(eh[1:n], th, side="right"), 0, n - 1)
        ek_rows = []
        for i in range(n):
            sel = tk[band == i]
            if sel.size < min_points * n:
                raise EmptyPartitionError(f"hip band {i} holds {sel.size} points, fewer than {min_points * n}")
            ek_rows.append(np.quantile(sel, np.linspace(0.0, 1.0, n + 1)))
    else:
        raise ValueError(f"unknown partition method {method!r}")
    shell = PiecewiseLinearMap(
        method=method,
        order=n,
        edges_h=tuple(float(v) for v in eh),
        edges_k=tuple(tuple(float(v) for v in row) for row in ek_rows),
        planes=((0.0, 0.0, 0.0),) * (n * n),
    )
    cell = shell.cells(th, tk)
    planes = _cell_planes(cell, th, tk, y_arr, n * n, min_points)
    if method == "equal_count":
        short = [c for c in range(n * n) if planes[c] is None]
        if short:
            raise EmptyPartitionError(f"cells {short} hold fewer than {min_points} points")
    populated = [c for c in range(n * n) if planes[c] is not None]
    if not populated:
        raise EmptyPartitionError("no cell holds enough points")
    filled: list[tuple[float, float, float]] = []
    for c in range(n * n):
        p = planes[c]
        if p is None:  # method I: borrow the nearest populated cell's plane
            ci, cj = divmod(c, n)
            near = min(populated, key=lambda d: ((d // n - ci) ** 2 + (d % n - cj) ** 2, d))
            p = planes[near]
        filled.append(p)  # type: ignore[arg-type]
    return PiecewiseLinearMap(method, n, shell.edges_h, shell.edges_k, tuple(filled))


# ------------------------------------------------------------------------------------ common / selection

AnyMap = Union[FourierMap, PolynomialMap, PiecewiseLinearMap]


def _lstsq(phi: NDArray[np.float64], y: ArrayLike) -> NDArray[np.float64]:
    y_arr = np.asarray(y, dtype=float)
    if phi.shape[0] < phi.shape[1]:
        raise ValueError(f"{phi.shape[0]} samples cannot fit {phi.shape[1]} parameters")
    coef, *_ = np.linalg.lstsq(phi, y_arr, rcond=None)
    return coef


@off_loop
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
            edges_k=tuple(tuple(float(v) for v in row) for row in d["edges_k"]),
            planes=tuple((float(p[0]), float(p[1]), float(p[2])) for p in d["planes"]),
        )
    raise ValueError(f"unknown map kind {kind!r}")


@dataclass(frozen=True, slots=True)
class Candidate:
    """A model structure to try: ``kind`` and ``order``."""

    kind: str
    order: int


def default_candidates(
    fourier_orders: Iterable[int] = range(1, 9),
    interp_orders: Iterable[int] = range(2, 13),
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


@off_loop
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


@off_loop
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

"""ARX identification by least squares, the fit criterion and model-order choice (thesis 2.2).

Model (thesis eqs. 2.3-2.5), with u, y deviations from the operating point (eqs. 2.1-2.2)::

    A(q^-1) y(t) = q^-k B(q^-1) u(t) + d(t)
    A = 1 + a1 q^-1 + ... + a_na q^-na,   B = b0 + b1 q^-1 + ... + b_nb q^-nb

Orders are named as in thesis Tables 3.1 and 5.2: ``arxABC`` is ``(na, nb+1, k) = (A, B, C)``.
The parameters minimise the one-step prediction error (eqs. 2.7-2.14).  The thesis writes the
solution as the normal equations ``theta = (Phi^T Phi)^-1 Phi^T Y`` (2.14); we solve the same least
squares problem with ``numpy.linalg.lstsq`` (an SVD), which gives the same minimiser without squaring
the condition number of Phi.

Validation follows MATLAB's ``compare`` as the thesis did: the model is *simulated* (its own past
outputs fed back, eq. 2.8 written with y-hat) over the validation data, with initial conditions taken
from the measured samples just before the validation window, and scored with the fit of eq. 2.15.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np
from scipy.signal import lfilter, lfiltic

from backend.domain.runner.loop_guard import off_loop

#: a sampled signal: a list of floats or a numpy array (each function takes ``np.asarray`` of it)
Signal = Sequence[float] | np.ndarray

__all__ = [
    "ArxModel",
    "ArxIdentification",
    "remove_operating_point",
    "estimate_arx",
    "simulate_arx",
    "fit_percent",
    "arx_order_table",
    "choose_model",
    "identify_arx",
]


@dataclass(frozen=True)
class ArxModel:
    """An estimated ARX model; ``A``/``B`` in ascending powers of q^-1, ``k`` the delay in samples."""

    na: int
    nb1: int
    k: int
    A: tuple[float, ...]
    B: tuple[float, ...]
    fit_pct: float | None = None
    n_estimation: int = 0

    @property
    def name(self) -> str:
        return f"arx{self.na}{self.nb1}{self.k}"

    @property
    def n_parameters(self) -> int:
        return self.na + self.nb1

    def to_dict(self) -> dict[str, object]:
        return {
            "na": self.na,
            "nb1": self.nb1,
            "k": self.k,
            "A": list(self.A),
            "B": list(self.B),
            "fit_pct": self.fit_pct,
        }


@dataclass(frozen=True)
class ArxIdentification:
    """An order table (thesis Tables 3.1/5.2) and the chosen model."""

    models: tuple[ArxModel, ...]
    best: ArxModel
    u0: float
    y0: float
    split_index: int
    penalty_pct_per_parameter: float = field(default=4.0)

    def to_dict(self) -> dict[str, object]:
        return {
            "models": [m.to_dict() for m in self.models],
            "best": self.best.to_dict(),
            "u0": self.u0,
            "y0": self.y0,
            "split_index": self.split_index,
            "penalty_pct_per_parameter": self.penalty_pct_per_parameter,
        }


def _as_signal(name: str, x: Iterable[float]) -> np.ndarray:
    arr = np.asarray(list(x) if not isinstance(x, np.ndarray) else x, dtype=float).ravel()
    if arr.size == 0:
        raise ValueError(f"{name} is empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite samples")
    return arr


def remove_operating_point(
    u: Signal, y: Signal, u0: float | None = None, y0: float | None = None
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Deviations from the operating point, thesis eqs. 2.1-2.2.

    ``u0``/``y0`` default to the means of the record (the steady state about which a PRBS test varies).
    """
    uu, yy = _as_signal("u", u), _as_signal("y", y)
    if uu.size != yy.size:
        raise ValueError(f"u and y must have the same length ({uu.size} != {yy.size})")
    u0v = float(np.mean(uu)) if u0 is None else float(u0)
    y0v = float(np.mean(yy)) if y0 is None else float(y0)
    return uu - u0v, yy - y0v, u0v, y0v


def _check_orders(na: int, nb1: int, k: int) -> None:
    if na < 0 or nb1 < 1 or k < 0:
        raise ValueError(f"invalid ARX orders (na={na}, nb1={nb1}, k={k}): need na>=0, nb1>=1, k>=0")


def _regressors(u: np.ndarray, y: np.ndarray, na: int, nb1: int, k: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Phi and Y of thesis eqs. 2.7, 2.10-2.11 (rows t = t0..N-1, t0 = first sample with full history)."""
    t0 = max(na, k + nb1 - 1)
    n = u.size
    if n - t0 <= na + nb1:
        raise ValueError(f"too few samples ({n}) to estimate {na + nb1} ARX parameters")
    rows = n - t0
    phi = np.empty((rows, nb1 + na))
    for j in range(nb1):
        phi[:, j] = u[t0 - k - j : n - k - j]
    for i in range(na):
        phi[:, nb1 + i] = -y[t0 - 1 - i : n - 1 - i]
    return phi, y[t0:], t0


@off_loop
def estimate_arx(u: Signal, y: Signal, na: int, nb1: int, k: int) -> ArxModel:
    """Least-squares ARX estimate (thesis eq. 2.14) on deviation data ``u``, ``y``."""
    _check_orders(na, nb1, k)
    uu, yy = _as_signal("u", u), _as_signal("y", y)
    if uu.size != yy.size:
        raise ValueError("u and y must have the same length")
    phi, target, _ = _regressors(uu, yy, na, nb1, k)
    theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
    b = tuple(float(v) for v in theta[:nb1])
    a = (1.0,) + tuple(float(v) for v in theta[nb1:])
    return ArxModel(na, nb1, k, a, b, None, int(uu.size))


def simulate_arx(
    model: ArxModel,
    u: Signal,
    u_past: Signal = (),
    y_past: Signal = (),
) -> np.ndarray:
    """Simulated output ``y-hat = q^-k B / A u`` (thesis eq. 2.8 with y-hat fed back).

    ``u_past``/``y_past`` are the measured samples just before ``u[0]`` (oldest first); they set the
    filter's initial conditions (zero when empty, i.e. the system at its operating point).
    """
    uu = _as_signal("u", u)
    b = np.concatenate([np.zeros(model.k), np.asarray(model.B, dtype=float)])
    a = np.asarray(model.A, dtype=float)
    up = np.asarray(u_past, dtype=float)[::-1]
    yp = np.asarray(y_past, dtype=float)[::-1]
    if up.size == 0 and yp.size == 0:
        return lfilter(b, a, uu)
    zi = lfiltic(b, a, yp, up)
    out, _ = lfilter(b, a, uu, zi=zi)
    return out


def fit_percent(y: Signal, y_hat: Signal) -> float:
    """Thesis eq. 2.15: ``100 (1 - sqrt(sum (y - y_hat)^2 / sum (y - mean y)^2))`` (can be negative)."""
    yy, yh = np.asarray(y, dtype=float), np.asarray(y_hat, dtype=float)
    if yy.shape != yh.shape or yy.size < 2:
        raise ValueError("y and y_hat need the same length (>= 2)")
    den = float(np.sum((yy - yy.mean()) ** 2))
    if den <= 0.0:
        raise ValueError("the measured output is constant: the fit criterion is undefined")
    return 100.0 * (1.0 - np.sqrt(float(np.sum((yy - yh) ** 2)) / den))


def _validation_fit(model: ArxModel, u: np.ndarray, y: np.ndarray, start: int) -> float:
    hist = max(model.na, model.k + model.nb1 - 1)
    lo = max(0, start - hist)
    y_hat = simulate_arx(model, u[start:], u_past=u[lo:start], y_past=y[lo:start])
    return fit_percent(y[start:], y_hat)


@off_loop
def arx_order_table(
    u: Signal,
    y: Signal,
    orders: Iterable[Sequence[int]],
    split: float = 0.5,
) -> tuple[list[ArxModel], int]:
    """Estimate each ``(na, nb1, k)`` on the first ``split`` of the data, score it on the rest (2.2.3).

    ``u``/``y`` must already be deviations from the operating point.  Returns the models (with
    ``fit_pct`` on the validation data) and the index where validation starts.
    """
    uu, yy = _as_signal("u", u), _as_signal("y", y)
    if uu.size != yy.size:
        raise ValueError("u and y must have the same length")
    if not 0.05 <= split <= 0.95:
        raise ValueError("split must be in [0.05, 0.95] (fraction of samples used for estimation)")
    start = int(round(split * uu.size))
    if start < 4 or uu.size - start < 4:
        raise ValueError("not enough samples on each side of the estimation/validation split")
    models: list[ArxModel] = []
    order_list = [tuple(int(v) for v in o) for o in orders]
    if not order_list:
        raise ValueError("give at least one (na, nb1, k) order")
    for o in order_list:
        if len(o) != 3:
            raise ValueError(f"an order is [na, nb1, k], got {list(o)}")
        na, nb1, k = o
        m = estimate_arx(uu[:start], yy[:start], na, nb1, k)
        with np.errstate(over="ignore", invalid="ignore"):
            fit = _validation_fit(m, uu, yy, start)
        # an unstable estimate can overflow in simulation: no fit (the thesis's "-" entries)
        models.append(ArxModel(na, nb1, k, m.A, m.B, float(fit) if np.isfinite(fit) else None, start))
    return models, start


def choose_model(models: Sequence[ArxModel], penalty_pct_per_parameter: float = 4.0) -> ArxModel:
    """Trade fit against order: maximise ``fit_pct - penalty * (na + nb1)``; ties go to fewer parameters.

    The thesis chose arx112 from Table 3.1 ("a compromise between the fit achieved and model order")
    and arx111 from Table 5.2 ("the increase in fit from higher orders was small").  A penalty of
    4 percentage points per parameter reproduces both choices (any value above 10/3 does: arx411
    beats arx111 in Table 5.2 below that; see tests/unit/design/test_design_arx.py); it is a stated rule of
    thumb, not a statistical criterion.
    """
    scored = [(m, fit) for m in models if (fit := m.fit_pct) is not None and np.isfinite(fit)]
    if not scored:
        raise ValueError("no model has a validation fit")
    best, _ = max(
        scored, key=lambda mf: (mf[1] - penalty_pct_per_parameter * mf[0].n_parameters, -mf[0].n_parameters)
    )
    return best


@off_loop
def identify_arx(
    u: Signal,
    y: Signal,
    orders: Iterable[Sequence[int]],
    split: float = 0.5,
    u0: float | None = None,
    y0: float | None = None,
    penalty_pct_per_parameter: float = 4.0,
) -> ArxIdentification:
    """Operating-point removal (2.1-2.2), order table (Tables 3.1/5.2) and model choice in one call."""
    du, dy, u0v, y0v = remove_operating_point(u, y, u0, y0)
    models, start = arx_order_table(du, dy, orders, split)
    best = choose_model(models, penalty_pct_per_parameter)
    return ArxIdentification(tuple(models), best, u0v, y0v, start, penalty_pct_per_parameter)

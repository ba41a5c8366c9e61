"""Continuous-time SISO transfer functions as plain JSON data, and their python-control twins.

API_CONTRACT.md: a continuous transfer function is ``{"num": [...], "den": [...]}`` in *descending*
powers of s.  This module validates such a dict (finite, non-zero denominator, proper) and converts it
to/from ``control.TransferFunction`` so that the design modules can use python-control for algebra,
state-space realisation and frequency responses.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import control
import numpy as np

__all__ = ["TF", "parse_tf", "tf_to_dict", "to_control", "from_control", "poles", "is_stable"]


@dataclass(frozen=True)
class TF:
    """A SISO continuous transfer function ``num(s)/den(s)``, coefficients in descending powers of s."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    def to_dict(self) -> dict[str, list[float]]:
        return {"num": [float(c) for c in self.num], "den": [float(c) for c in self.den]}

    def __call__(self, s: complex | np.ndarray) -> complex | np.ndarray:
        return np.polyval(self.num, s) / np.polyval(self.den, s)


def _coeffs(name: str, values: Any) -> np.ndarray:
    try:
        arr = np.atleast_1d(np.asarray(values, dtype=float))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a list of numbers") from exc
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty list of numbers")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains a non-finite coefficient")
    nz = np.flatnonzero(arr != 0.0)
    if nz.size == 0:
        return np.array([0.0])
    return arr[nz[0] :]


def parse_tf(data: Mapping[str, Any] | TF | control.TransferFunction, *, name: str = "tf",
             require_proper: bool = True) -> TF:
    """Validate ``{"num", "den"}`` (descending powers of s) and return a normalised :class:`TF`.

    Leading zeros are dropped and the denominator is made monic.  Raises ValueError with a reason for
    a missing key, a zero denominator, or (``require_proper``) more zeros than poles.
    """
    if isinstance(data, TF):
        return data
    if isinstance(data, control.TransferFunction):
        return from_control(data)
    if not isinstance(data, Mapping) or "num" not in data or "den" not in data:
        raise ValueError(f"{name} must be an object with 'num' and 'den' coefficient lists")
    num = _coeffs(f"{name}.num", data["num"])
    den = _coeffs(f"{name}.den", data["den"])
    if den.size == 1 and den[0] == 0.0:
        raise ValueError(f"{name}.den is identically zero")
    if require_proper and num.size > den.size and not (num.size == 1 and num[0] == 0.0):
        raise ValueError(f"{name} is improper (numerator degree {num.size - 1} > denominator degree "
                         f"{den.size - 1}); a causal controller/plant must be proper")
    lead = den[0]
    return TF(tuple(float(c) for c in num / lead), tuple(float(c) for c in den / lead))


def tf_to_dict(tf: TF | control.TransferFunction) -> dict[str, list[float]]:
    return (tf if isinstance(tf, TF) else from_control(tf)).to_dict()


def to_control(tf: TF | Mapping[str, Any]) -> control.TransferFunction:
    t = parse_tf(tf)
    return control.tf(list(t.num), list(t.den))


def from_control(sys: control.TransferFunction | control.StateSpace) -> TF:
    """SISO python-control system -> :class:`TF` (state space converted with ``control.tf``)."""
    if isinstance(sys, control.StateSpace):
        sys = control.tf(sys)
    num = np.atleast_1d(np.squeeze(np.asarray(sys.num[0][0], dtype=float)))
    den = np.atleast_1d(np.squeeze(np.asarray(sys.den[0][0], dtype=float)))
    # python-control may leave tiny leading coefficients from ss->tf round-off; drop them relative
    # to the largest coefficient so the degree is honest.
    scale = max(np.max(np.abs(num)), 1e-300)
    k = 0
    while k < num.size - 1 and abs(num[k]) <= 1e-12 * scale:
        k += 1
    num = num[k:]
    return parse_tf({"num": num, "den": den}, require_proper=False)


def poles(tf: TF | Mapping[str, Any]) -> np.ndarray:
    t = parse_tf(tf)
    return np.roots(t.den) if len(t.den) > 1 else np.array([], dtype=complex)


def is_stable(tf: TF | Mapping[str, Any], margin: float = 0.0) -> bool:
    """All poles strictly in the open left half plane (Re p < -margin)."""
    return bool(np.all(np.real(poles(tf)) < -margin))


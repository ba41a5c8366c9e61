"""Small helpers shared by protocol modules: JSON-safe values, rounding, running statistics, results fields.

Plain Python on purpose: the running statistics are fed one sample at a time on the loop thread (live) and by
the protocols' ``compute(record)`` replaying the recorded rows in the same order, so that both add the same
floats in the same order and give the same bits.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from pydantic import Field


def json_safe(obj: Any) -> Any:
    """Results are stored and served as JSON: non-finite floats become ``None``, numpy scalars and tuples plain
    Python (a NaN in a response would make the API fail)."""
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if obj is None or isinstance(obj, (str, bool)):
        return obj
    kind = getattr(getattr(obj, "dtype", None), "kind", None)  # numpy scalars
    if kind == "b":
        return bool(obj)
    if kind in ("i", "u") or (kind is None and isinstance(obj, int)):
        return int(obj)
    try:
        f = float(obj)
    except (TypeError, ValueError):
        return str(obj)
    return f if math.isfinite(f) else None


def rounded(x: float | None, digits: int = 3) -> float | None:
    """``x`` rounded to ``digits``; ``None`` for ``None``, NaN and infinities (not JSON)."""
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), digits)


def _is_none(v: Any) -> bool:
    return v is None


def omitted_if_none(**kwargs: Any) -> Any:
    """A results field that defaults to ``None`` and is left out of the JSON while it is ``None`` (a block that
    does not apply, e.g. no passive calibration on a station that estimates the work rate itself), so that
    results keep the keys they had before they became models."""
    return Field(None, exclude_if=_is_none, **kwargs)


class RunningMean:
    """Mean of the finite values added (``None`` and NaN are skipped), summed in the order they come."""

    __slots__ = ("n", "total")

    def __init__(self) -> None:
        self.n = 0
        self.total = 0.0

    def add(self, x: float | None) -> None:
        if x is not None and math.isfinite(x):
            self.n += 1
            self.total += x

    @property
    def mean(self) -> float | None:
        return self.total / self.n if self.n else None


class TrackingStats:
    """RMSE and fraction within +-``band`` of the target, sample by sample (plain Python)."""

    __slots__ = ("band", "n", "sse", "se", "inside", "sum_value", "sum_target")

    def __init__(self, band: float = 0.1) -> None:
        self.band = band
        self.n = 0
        self.sse = 0.0
        self.se = 0.0
        self.inside = 0
        self.sum_value = 0.0
        self.sum_target = 0.0

    def add(self, target: float, value: float) -> None:
        if not (math.isfinite(target) and math.isfinite(value)):
            return
        e = value - target
        self.n += 1
        self.sse += e * e
        self.se += e
        self.sum_value += value
        self.sum_target += target
        if abs(e) <= self.band * abs(target):
            self.inside += 1

    def to_dict(self, digits: int = 3) -> dict[str, float | int | None]:
        if self.n == 0:
            return {
                "rmse_w": None,
                "within_10pct_fraction": None,
                "mean_error_w": None,
                "mean_w": None,
                "mean_target_w": None,
                "n": 0,
            }
        return {
            "rmse_w": round(math.sqrt(self.sse / self.n), digits),
            "within_10pct_fraction": round(self.inside / self.n, digits),
            "mean_error_w": round(self.se / self.n, digits),
            "mean_w": round(self.sum_value / self.n, digits),
            "mean_target_w": round(self.sum_target / self.n, digits),
            "n": self.n,
        }

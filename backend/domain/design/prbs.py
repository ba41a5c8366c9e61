"""Pseudo-random binary sequences for identification experiments (thesis 2.2.2, 3.3.2, 5.3.4).

The thesis drives each plant with a PRBS "that varies between two levels and switches between them at
'random' time instants", with "the longest time between a change in work rate levels approximately
equal to the expected rise time" (5.3.4).  Two generators, both seeded and both honouring a minimum and
a maximum hold time (in samples):

* ``method="mls"``: a maximum-length shift-register sequence (``scipy.signal.max_len_seq``) clocked
  every ``min_hold`` samples with ``nbits = max_hold // min_hold`` bits.  Its runs are 1..nbits clock
  periods long, so the shortest hold is ``min_hold`` and the longest is ``nbits * min_hold <= max_hold``;
  its periodic autocorrelation is two-valued (white-like spectrum up to the clock frequency).  The seed
  picks the initial register state (a cyclic shift of the sequence).
* ``method="random"``: hold lengths drawn uniformly from ``[min_hold, max_hold]`` by a
  ``numpy.random.Generator``; the level alternates at each hold.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.signal import max_len_seq

__all__ = ["PRBS", "prbs", "prbs_for_rise_time", "hold_lengths"]


@dataclass(frozen=True)
class PRBS:
    """A generated sequence with what produced it (values are at the sample rate)."""

    values: np.ndarray
    low: float
    high: float
    min_hold: int
    max_hold: int
    method: str
    sample_time_s: float
    nbits: int | None = None

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(self.values.size) * self.sample_time_s

    def to_dict(self) -> dict[str, object]:
        return {
            "values": self.values.tolist(),
            "low": self.low,
            "high": self.high,
            "min_hold": self.min_hold,
            "max_hold": self.max_hold,
            "method": self.method,
            "sample_time_s": self.sample_time_s,
            "nbits": self.nbits,
        }


def hold_lengths(values: np.ndarray) -> np.ndarray:
    """Lengths (samples) of the runs of equal value in ``values`` (first and last run included)."""
    v = np.asarray(values)
    if v.size == 0:
        return np.array([], dtype=int)
    edges = np.flatnonzero(np.diff(v) != 0) + 1
    bounds = np.concatenate([[0], edges, [v.size]])
    return np.diff(bounds)


def prbs(
    n_samples: int,
    *,
    low: float = -1.0,
    high: float = 1.0,
    min_hold: int = 1,
    max_hold: int = 8,
    seed: int = 0,
    method: Literal["mls", "random"] = "mls",
    sample_time_s: float = 1.0,
) -> PRBS:
    """A two-level PRBS of ``n_samples`` samples; see the module docstring for the two methods.

    Interior holds are within ``[min_hold, max_hold]`` samples; the first and last holds may be cut
    short by the start/end of the record.
    """
    if n_samples < 1:
        raise ValueError("n_samples must be >= 1")
    if min_hold < 1 or max_hold < min_hold:
        raise ValueError("need 1 <= min_hold <= max_hold (samples)")
    if not high > low:
        raise ValueError("need high > low")
    rng = np.random.default_rng(seed)
    nbits: int | None = None
    if method == "mls":
        nbits = max_hold // min_hold
        if nbits < 2:
            raise ValueError("an MLS needs max_hold >= 2 * min_hold (at least 2 register bits)")
        nbits = min(nbits, 32)
        state = rng.integers(0, 2, size=nbits)
        if not state.any():
            state[0] = 1
        chips_needed = -(-n_samples // min_hold)
        period = 2 ** nbits - 1
        # generate only what is needed (a 32-bit register has a period of 4e9 chips)
        seq, _ = max_len_seq(nbits, state=state.astype(np.int8), length=min(period, chips_needed))
        reps = -(-chips_needed // seq.size)
        chips = np.tile(seq, reps)[:chips_needed]
        bits = np.repeat(chips, min_hold)[:n_samples]
    elif method == "random":
        bits = np.empty(n_samples, dtype=np.int8)
        level = int(rng.integers(0, 2))
        i = 0
        while i < n_samples:
            h = int(rng.integers(min_hold, max_hold + 1))
            bits[i : i + h] = level
            level ^= 1
            i += h
    else:
        raise ValueError(f"unknown PRBS method {method!r} (use 'mls' or 'random')")
    values = np.where(bits > 0, float(high), float(low))
    return PRBS(values, float(low), float(high), int(min_hold), int(max_hold), method, float(sample_time_s), nbits)


def prbs_for_rise_time(
    duration_s: float,
    sample_time_s: float,
    rise_time_s: float,
    *,
    low: float,
    high: float,
    seed: int = 0,
    min_hold_s: float | None = None,
    method: Literal["mls", "random"] = "mls",
) -> PRBS:
    """PRBS whose longest hold is about the expected rise time of the plant (thesis 5.3.4).

    ``min_hold_s`` defaults to a quarter of the rise time (at least one sample), so the sequence also
    excites frequencies a few times above the closed-loop bandwidth.
    """
    if sample_time_s <= 0 or rise_time_s <= 0 or duration_s <= 0:
        raise ValueError("duration, sample time and rise time must be > 0")
    max_hold = max(2, int(round(rise_time_s / sample_time_s)))
    min_hold = max(1, int(round((min_hold_s if min_hold_s is not None else rise_time_s / 4) / sample_time_s)))
    min_hold = min(min_hold, max_hold // 2) if method == "mls" else min(min_hold, max_hold)
    n = int(round(duration_s / sample_time_s))
    return prbs(n, low=low, high=high, min_hold=max(1, min_hold), max_hold=max_hold, seed=seed,
                method=method, sample_time_s=sample_time_s)

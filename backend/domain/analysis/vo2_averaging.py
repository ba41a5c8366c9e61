"""Real-time averaging of breath-by-breath VO2 into regular samples (thesis 5.3.3, Fig. 5.2); ideal response.

Averaging (thesis 5.3.3, Fig. 5.2)
----------------------------------
Breath-by-breath values arrive at the end of each breath, at irregular times.  Fig. 5.2 realises the 20 s
average in real time with an integrator ``1/s``, a delay and a zero-order hold.  We read it as follows, and
implement it exactly (not by numerical integration):

1. the breath signal ``v(t)`` is the latest breath value, held from the breath's arrival until the next one
   arrives (that is what a real-time block diagram sees between breath events);
2. ``I(t) = integral of v`` (the ``1/s`` block); ``I(t) - I(t - T)`` (the delay of one period ``T``) is the
   integral over the last period;
3. the zero-order hold samples it every ``T`` (at ``t_k = t0 + k T``) and holds
   ``y_k = (I(t_k) - I(t_k - T)) / T`` until the next sample: "a particular sample of the averaged data set
   consisted of the mean of the VO2 samples of the previous 20 s" (5.3.3), here the *time-weighted* mean
   (each breath value weighted by how long it was the latest).  ``mode="breath_mean"`` gives the plain
   arithmetic mean of the breaths that arrived within the period, the other reading of the sentence.

The period ``T`` is adjustable (20 s in the thesis: "the sampling time is set by the averaging period",
5.3.5).

Two deliberate additions, both off by default in the thesis reading (``max_hold_s=None``) and stated here:
``max_hold_s`` stops holding a breath value longer than that after its arrival (a silent analyser must not
look like a constant VO2), and a sample is reported as missing (``value=None``/NaN) when less than
``min_coverage`` of its period had a held value; the mean is then over the covered time,
``(I(t_k) - I(t_k - T)) / covered``.

``BreathAverager`` is the step object (fed breath by breath, plain Python); ``average_breaths`` the batch
function (numpy, vectorised with cumulative sums: an independent implementation used to check the step
object).

Ideal response (thesis 5.4.4, eq. 2.22)
---------------------------------------
"The ideal response is that specified in terms of rise time and damping factor in the pole placement
routine": the nominal closed loop from reference to output, ``q^-k B^- lambda / A_m`` with
``lambda = A_m(1) / B^-(1)`` (eqs. 2.22-2.23), unit static gain.  ``IdealResponse`` (step) and
``ideal_response`` (batch, ``scipy.signal.lfilter``) filter a reference through it, starting from a steady
state ``y0`` (e.g. the passive VO2 at which the controller is armed, thesis 5.3.6).  Polynomials are
coefficient lists in ascending powers of q^-1.

Sample convention for identification and control: ``u(k)`` is the reference held over ``[kT, kT + T)`` and
``y(k)`` the average over ``[(k-1)T, kT)`` (the ZOH output at ``kT``), so the averaging is the one sample of
delay of thesis eq. 5.2.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

AVERAGING_MODES = ("integral", "breath_mean")


@dataclass(frozen=True, slots=True)
class AveragedSample:
    """One averaged sample: the mean over ``[t_s - period_s, t_s)``, available (and held) from ``t_s`` on.

    ``n_breaths`` counts the breaths that arrived in that period (a breath exactly at a period's end belongs
    to
    the next one); ``coverage_s`` is how long a breath value was held during it.
    """

    t_s: float
    value: float | None
    coverage_s: float
    n_breaths: int


class BreathAverager:
    """Fig. 5.2 in real time: feed breaths with :meth:`add_breath`, advance the clock with :meth:`update`.

    Breaths must come in time order; a breath stamped before the time already integrated (a late arrival) is
    taken as arriving now (the past cannot be re-averaged in real time), and counted in ``late_breaths``.
    """

    def __init__(
        self,
        period_s: float = 20.0,
        t0_s: float = 0.0,
        *,
        max_hold_s: float | None = None,
        min_coverage: float = 0.5,
        mode: str = "integral",
    ) -> None:
        if period_s <= 0:
            raise ValueError("period_s must be > 0")
        if mode not in AVERAGING_MODES:
            raise ValueError(f"mode must be one of {AVERAGING_MODES}")
        if max_hold_s is not None and max_hold_s <= 0:
            raise ValueError("max_hold_s must be > 0 or None")
        self.period_s = float(period_s)
        self.max_hold_s = max_hold_s
        self.min_coverage = min_coverage
        self.mode = mode
        self.late_breaths = 0
        self.reset(t0_s)

    def reset(self, t0_s: float) -> None:
        """Start the first period at ``t0_s``, with nothing held."""
        self._t = float(t0_s)
        self._window_end = float(t0_s) + self.period_s
        self._k = 1
        self._t0 = float(t0_s)
        self._held: float | None = None
        self._held_until = -math.inf
        self._integral = 0.0
        self._covered = 0.0
        self._sum = 0.0
        self._n = 0
        self.last: AveragedSample | None = None

    @property
    def held_value(self) -> float | None:
        """The zero-order-hold output: the latest averaged value (``None`` before the first or if missing)."""
        return None if self.last is None else self.last.value

    def _integrate_to(self, t_s: float) -> None:
        a, b = self._t, t_s
        if self._held is not None and b > a:
            hi = min(b, self._held_until)
            if hi > a:
                self._integral += self._held * (hi - a)
                self._covered += hi - a
        self._t = t_s

    def update(self, t_s: float) -> list[AveragedSample]:
        """Advance to ``t_s``: every period that ended by then is closed and returned (oldest first)."""
        out: list[AveragedSample] = []
        while self._window_end <= t_s:
            self._integrate_to(self._window_end)
            out.append(self._close())
        if t_s > self._t:
            self._integrate_to(t_s)
        return out

    def _close(self) -> AveragedSample:
        t_end = self._window_end
        if self.mode == "integral":
            ok = self._covered >= self.min_coverage * self.period_s and self._covered > 0.0
            value = self._integral / self._covered if ok else None
        else:
            value = self._sum / self._n if self._n > 0 else None
        smp = AveragedSample(t_end, value, self._covered, self._n)
        self.last = smp
        self._integral = self._covered = self._sum = 0.0
        self._n = 0
        self._k += 1
        # window ends computed from t0 (no accumulation of rounding over a long session)
        self._window_end = self._t0 + self._k * self.period_s
        return smp

    def add_breath(self, t_s: float, value: float | None) -> list[AveragedSample]:
        """A breath value arriving at ``t_s``; returns the periods this closes (ending at or before it)."""
        if t_s < self._t:
            self.late_breaths += 1
            t_s = self._t
        out = self.update(t_s)
        if value is None or not math.isfinite(value):
            return out  # a gap: the previous value keeps being held (up to max_hold_s)
        self._held = float(value)
        self._held_until = math.inf if self.max_hold_s is None else t_s + self.max_hold_s
        self._sum += float(value)
        self._n += 1
        return out

    def add_breaths(self, breaths: Iterable[tuple[float, float]]) -> list[AveragedSample]:
        out: list[AveragedSample] = []
        for t_s, v in breaths:
            out.extend(self.add_breath(t_s, v))
        return out


def average_breaths(
    t_s: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    *,
    period_s: float = 20.0,
    t0_s: float = 0.0,
    t_end_s: float | None = None,
    max_hold_s: float | None = None,
    min_coverage: float = 0.5,
    mode: str = "integral",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batch Fig. 5.2: averages over ``[t0 + (k-1) T, t0 + k T)`` for every period ending by ``t_end_s``.

    Returns ``(t_end_s, value, n_breaths)`` arrays; a missing sample is NaN.  ``t_end_s`` defaults to the last
    breath time.  Vectorised: the held signal's integral and coverage at every window edge from cumulative
    sums.
    """
    if mode not in AVERAGING_MODES:
        raise ValueError(f"mode must be one of {AVERAGING_MODES}")
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.shape != v.shape or t.ndim != 1:
        raise ValueError("t_s and values must be 1-D arrays of the same length")
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise ValueError("breath times must be non-decreasing")
    keep = np.isfinite(v)
    t_all, t, v = t, t[keep], v[keep]
    if t_end_s is not None:
        end = float(t_end_s)
    else:
        end = float(t_all[-1]) if t_all.size else float(t0_s)
    n_win = math.floor((end - t0_s) / period_s + 1e-9)
    edges = t0_s + period_s * np.arange(n_win + 1)
    if n_win <= 0:
        empty = np.zeros(0)
        return empty, empty, np.zeros(0, dtype=int)
    # breaths arriving in [edge_{k-1}, edge_k) (a breath exactly at an edge belongs to the period it opens)
    idx = np.searchsorted(t, edges, side="left")
    n_breaths = np.diff(idx)
    if mode == "breath_mean":
        csum = np.concatenate([[0.0], np.cumsum(v)])
        sums = np.diff(csum[idx])
        with np.errstate(invalid="ignore", divide="ignore"):
            vals = np.where(n_breaths > 0, sums / np.maximum(n_breaths, 1), np.nan)
        return edges[1:], vals, n_breaths
    # each breath held over [t_i, min(t_{i+1}, t_i + max_hold)]
    nxt = np.append(t[1:], np.inf)
    stop = nxt if max_hold_s is None else np.minimum(nxt, t + max_hold_s)
    length = stop - t
    finite_len = np.where(np.isfinite(length), length, 0.0)
    cum_int = np.concatenate([[0.0], np.cumsum(v * finite_len)])
    cum_cov = np.concatenate([[0.0], np.cumsum(finite_len)])

    def at(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.searchsorted(t, e, side="right") - 1  # latest breath at or before e
        valid = i >= 0
        ii = np.clip(i, 0, None)
        part = np.where(valid, np.clip(e - t[ii], 0.0, length[ii]), 0.0) if t.size else np.zeros_like(e)
        integ = np.where(valid, cum_int[ii] + v[ii] * part, 0.0) if t.size else np.zeros_like(e)
        cov = np.where(valid, cum_cov[ii] + part, 0.0) if t.size else np.zeros_like(e)
        return integ, cov

    integ, cov = at(edges)
    d_int = np.diff(integ)
    d_cov = np.diff(cov)
    ok = (d_cov >= min_coverage * period_s) & (d_cov > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        vals = np.where(ok, d_int / np.where(d_cov > 0, d_cov, 1.0), np.nan)
    return edges[1:], vals, n_breaths


def _ideal_filter(
    am: Sequence[float], b_minus: Sequence[float], delay_samples: int
) -> tuple[list[float], list[float]]:
    am = [float(a) for a in am]
    if not am or abs(am[0] - 1.0) > 1e-12:
        raise ValueError("A_m must be monic (first coefficient 1) in ascending powers of q^-1")
    if delay_samples < 0:
        raise ValueError("delay_samples must be >= 0")
    bm = [float(b) for b in b_minus]
    bm1 = sum(bm)
    if abs(bm1) < 1e-15:
        raise ValueError("B^-(1) = 0: no unit-gain ideal response exists")
    lam = sum(am) / bm1  # eq. 2.23
    num = [0.0] * delay_samples + [lam * b for b in bm]
    return num, am


def ideal_response(
    reference: Sequence[float] | np.ndarray,
    am: Sequence[float],
    *,
    delay_samples: int = 1,
    b_minus: Sequence[float] = (1.0,),
    y0: float | None = None,
) -> np.ndarray:
    """The reference filtered by ``q^-k lambda B^- / A_m`` (thesis eqs. 2.22-2.23), from the steady state
    ``y0``.

    ``y0`` defaults to the first reference value (the loop at rest on its reference).  One output per
    reference sample, at the same sample times.
    """
    r = np.asarray(reference, dtype=float)
    if r.size == 0:
        return r.copy()
    num, den = _ideal_filter(am, b_minus, delay_samples)
    base = float(r[0]) if y0 is None else float(y0)
    return lfilter(num, den, r - base) + base


class IdealResponse:
    """Step object of :func:`ideal_response`: ``step(r_k)`` once per sample period returns ``y_k``."""

    def __init__(
        self,
        am: Sequence[float],
        *,
        delay_samples: int = 1,
        b_minus: Sequence[float] = (1.0,),
        y0: float = 0.0,
    ) -> None:
        self._num, self._den = _ideal_filter(am, b_minus, delay_samples)
        self.reset(y0)

    def reset(self, y0: float) -> None:
        """Steady state at ``y0`` (all past references and outputs equal to ``y0``)."""
        self.y0 = float(y0)
        self._r = [0.0] * len(self._num)  # deviations r(k), r(k-1), ...
        self._y = [0.0] * (len(self._den) - 1)  # deviations y(k-1), y(k-2), ...
        self.value = self.y0

    def step(self, reference: float) -> float:
        self._r.insert(0, float(reference) - self.y0)
        self._r.pop()
        acc = 0.0
        for b, r in zip(self._num, self._r):
            acc += b * r
        for a, y in zip(self._den[1:], self._y):
            acc -= a * y
        if self._y:
            self._y.insert(0, acc)
            self._y.pop()
        self.value = acc + self.y0
        return self.value

"""Ventilatory threshold from breath-by-breath gas exchange: the V-slope method, with ventilatory equivalents.

V-slope (Beaver, Wasserman & Whipp 1986, "A new method for detecting anaerobic threshold by gas exchange",
J Appl Physiol 60:2020-2027).  Below the threshold CO2 output rises with O2 uptake along a line of slope S1
close to 1; above it the bicarbonate buffering of lactic acid adds CO2 (HCO3- + H+ -> H2O + CO2), so VCO2
rises faster, slope S2 > S1.  The method plots VCO2 against VO2 and fits two regression lines

    VCO2 = a1 + S1 VO2   (VO2 below the split),     VCO2 = a2 + S2 VO2   (VO2 above the split),

choosing the split that minimises the pooled residual sum of squares RSS1 + RSS2; the threshold is the VO2 at
the intersection of the two lines, ``VO2_VT = (a2 - a1) / (S1 - S2)``.  Beaver et al. accept a breakpoint only
when the slope increases by more than 0.1 (``S2 - S1 > 0.1``), and exclude the data that do not follow the
buffering model: the first minute of the incremental phase (the CO2 stores lag the rise of VO2, so VCO2 is
still catching up) and the data above the respiratory-compensation point, where hyperventilation washes CO2
out of the stores (VE rises faster than VCO2).  We find that point the same way (two-line fit of VE on VCO2,
slope increase by more than 10 % of the lower slope), and, like them, remove outlying breaths first (here:
more than 3 local SDs from a 9-breath running median; Lamarra et al. 1987 found breath noise white, so the
SD is estimated from the residuals).

Breaths of acute hyperventilation (discomfort, talking: the 9-breath running median of VE/VCO2 more than
10 % above the phase's median) are left out for the same reason as the data above the respiratory
compensation point: the extra CO2 comes from the stores, not from buffering (our rule, in Beaver et al.'s
spirit).

Ventilatory equivalents (Wasserman et al., Principles of Exercise Testing and Interpretation; Reinhard et al.
1979): at the threshold VE/VO2 starts to rise while VE/VCO2 does not (VE follows VCO2, and VCO2 rises faster
than VO2).  :func:`equivalents_threshold` finds where VE/VO2 turns up as the two-line split of VE against the
running-mean VO2 (the same pooled-RSS split) and checks that VE/VCO2 does not rise above it; it is a cross-check only:
agreement within 10 % of
the V-slope VO2 raises the confidence.

Everything is numpy; the split search uses cumulative sums (all splits in O(n)), and the tests compare it
with a brute-force ``numpy.polyfit`` on every split.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Beaver et al. 1986: a breakpoint counts only when the slope rises by more than this (S2 - S1)
MIN_SLOPE_INCREASE = 0.1
#: breaths at the start of the incremental phase left out (Beaver et al.: VCO2 lags while the CO2 stores fill)
EXCLUDE_START_S = 60.0
#: fewest breaths on each side of the split (ours: a regression line on fewer breaths is not worth a slope)
MIN_BREATHS_EACH_SIDE = 20
#: outlier rule: more than this many local SDs from the running median of ``MEDIAN_BREATHS`` breaths
OUTLIER_SD = 3.0
MEDIAN_BREATHS = 9
#: breaths whose 9-breath running median of VE/VCO2 is this much above the phase's median are left out
HYPERVENTILATION_RATIO = 1.10
#: cross-check agreement: equivalents VO2 within this fraction of the V-slope VO2
AGREEMENT_FRACTION = 0.10


@dataclass(frozen=True, slots=True)
class TwoLineFit:
    """The best two-line regression of ``y`` on ``x`` (x sorted): split index, lines, pooled RSS."""

    split: int  #: the first point of the upper segment (points ``[:split]`` and ``[split:]``)
    a1: float
    s1: float
    a2: float
    s2: float
    rss: float  #: pooled RSS1 + RSS2 at the split
    rss_one_line: float  #: RSS of a single line through all points (the F test's null model)
    n: int

    @property
    def intersection_x(self) -> float:
        """x where the two lines cross, ``(a2 - a1) / (s1 - s2)`` (NaN for parallel lines)."""
        d = self.s1 - self.s2
        return float((self.a2 - self.a1) / d) if d != 0.0 else float("nan")

    @property
    def f_statistic(self) -> float:
        """F for two lines (4 parameters) against one (2): ``((RSS0 - RSS) / 2) / (RSS / (n - 4))``."""
        if self.rss <= 0.0 or self.n <= 4:
            return float("inf")
        return float(((self.rss_one_line - self.rss) / 2.0) / (self.rss / (self.n - 4)))


def _segment_rss(sums: list[NDArray[np.float64]], n: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares line (intercept, slope) and RSS of segments from their sums ``[Sx, Sy, Sxx, Sxy, Syy]``
    (vectorised over segments)."""
    sx, sy, sxx, sxy, syy = sums
    vxx = sxx - sx * sx / n
    vxy = sxy - sx * sy / n
    vyy = syy - sy * sy / n
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(vxx > 0, vxy / vxx, np.nan)
    intercept = (sy - slope * sx) / n
    rss = np.maximum(vyy - slope * vxy, 0.0)
    return intercept, slope, rss


def two_line_fit(x: ArrayLike, y: ArrayLike, min_each: int = MIN_BREATHS_EACH_SIDE) -> TwoLineFit | None:
    """Two independent least-squares lines on ``x[:k]`` and ``x[k:]`` (x sorted ascending) with the ``k`` that
    minimises RSS1 + RSS2 (Beaver et al. 1986's two-line regression); ``None`` with fewer than ``2 min_each``
    points.  Centred sums keep the cumulative-sum formulas accurate for VO2 in the thousands.
    """
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    n = xa.size
    if n < 2 * min_each or n < 4:
        return None
    x0, y0 = float(xa.mean()), float(ya.mean())
    xc, yc = xa - x0, ya - y0
    c = [np.concatenate(([0.0], np.cumsum(v))) for v in (xc, yc, xc * xc, xc * yc, yc * yc)]
    ks = np.arange(min_each, n - min_each + 1)
    lo = [v[ks] for v in c]
    hi = [v[-1] - v[ks] for v in c]
    a1, s1, r1 = _segment_rss(lo, ks.astype(float))
    a2, s2, r2 = _segment_rss(hi, (n - ks).astype(float))
    total = r1 + r2
    if not np.any(np.isfinite(total)):
        return None
    i = int(np.nanargmin(total))
    _, _, r0 = _segment_rss([np.array([v[-1]]) for v in c], np.array([float(n)]))
    # back from centred coordinates: y - y0 = a + s (x - x0)  ->  y = (y0 + a - s x0) + s x
    return TwoLineFit(
        split=int(ks[i]),
        a1=float(y0 + a1[i] - s1[i] * x0),
        s1=float(s1[i]),
        a2=float(y0 + a2[i] - s2[i] * x0),
        s2=float(s2[i]),
        rss=float(total[i]),
        rss_one_line=float(r0[0]),
        n=n,
    )


def reject_outliers(values: NDArray[np.float64], window: int = MEDIAN_BREATHS,
                    n_sd: float = OUTLIER_SD) -> NDArray[np.bool_]:
    """Breaths to keep: within ``n_sd`` robust SDs (1.4826 MAD of the residuals) of a running median."""
    n = values.size
    if n < window:
        return np.ones(n, dtype=bool)
    half = window // 2
    padded = np.pad(values, half, mode="edge")
    med = np.median(np.lib.stride_tricks.sliding_window_view(padded, window), axis=1)
    res = values - med
    sd = 1.4826 * float(np.median(np.abs(res - np.median(res))))
    if sd <= 0.0:
        return np.ones(n, dtype=bool)
    return np.asarray(np.abs(res) <= n_sd * sd)


@dataclass(frozen=True, slots=True)
class EquivalentsCheck:
    """The ventilatory-equivalents cross-check: VO2 where VE/VO2 starts to rise, and whether VE/VCO2 stays."""

    vo2_ml_min: float | None
    ve_slope_increase_l_per_l: float | None  #: rise of dVE/dVO2 at the break (l/min of VE per l/min of VO2)
    ve_vco2_rises: bool | None  #: VE/VCO2 rises above the break too (then it is not the threshold)
    agrees: bool | None
    reason: str | None = None


def equivalents_threshold(t: NDArray[np.float64], vo2: NDArray[np.float64], vco2: NDArray[np.float64],
                          ve: NDArray[np.float64], min_each: int = MIN_BREATHS_EACH_SIDE
                          ) -> tuple[float | None, float | None, bool | None]:
    """(VO2 where VE/VO2 turns up, its slope increase per minute, VE/VCO2 rises above it), breaths in time order.

    VE/VO2 turns up where VE starts to rise faster than VO2, so the break is the two-line split of the
    breath-by-breath VE against the 9-breath running mean of VO2 (the ratio divides two noisy channels and
    curves with RER below the threshold; sorting by the raw VO2 flattens both ends, the noise being in the
    abscissa; against time, a plateau of the load at the end would be the strongest break); it counts when
    the slope rises by more than 10 %.  VE/VCO2 "rises" when, from the break to the highest VO2, its
    regression line climbs by more than 5 % of its mean (it should stay flat: the criterion of the method).
    """
    eq_co2 = ve / vco2 * 1000.0
    k = min(MEDIAN_BREATHS, t.size)
    vo2_mean = np.convolve(np.pad(vo2, (k // 2, k - 1 - k // 2), mode="edge"), np.ones(k) / k, mode="valid")
    order = np.argsort(vo2_mean, kind="stable")
    xs, ys = vo2_mean[order], ve[order]
    fit = two_line_fit(xs, ys, min_each)
    if fit is None or not (fit.s1 > 0.0 and fit.s2 - fit.s1 > 0.1 * fit.s1):
        return None, None, None
    x = fit.intersection_x
    if not (xs[0] <= x <= xs[-1]):
        return None, None, None
    up = xs >= x
    if int(up.sum()) < 3:
        return None, None, None
    eq_up = eq_co2[order][up]
    slope = float(np.polyfit(xs[up], eq_up, 1)[0])
    climb = slope * float(xs[up][-1] - xs[up][0])
    return x, fit.s2 - fit.s1, bool(climb > 0.05 * float(eq_up.mean()))


@dataclass(slots=True)
class VentilatoryThreshold:
    """The result of :func:`detect`: the threshold, or ``vo2_ml_min = None`` and a refusal ``reason``."""

    method: str = "V-slope (Beaver, Wasserman & Whipp 1986)"
    vo2_ml_min: float | None = None
    vo2_pct_peak: float | None = None
    vo2_peak_ml_min: float | None = None
    vco2_ml_min: float | None = None
    t_s: float | None = None
    work_rate_w: float | None = None
    s1: float | None = None
    s2: float | None = None
    f_statistic: float | None = None
    breaths_used: int = 0
    breaths_below: int = 0
    breaths_above: int = 0
    excluded: dict[str, int] = field(default_factory=dict)
    equivalents: dict[str, Any] | None = None
    confidence: str | None = None  #: "high", "moderate" or "low" when determined
    reason: str | None = None  #: why not determined, or what lowers the confidence

    def to_dict(self, digits: int = 3) -> dict[str, Any]:
        """JSON-ready, floats rounded (results are stored and compared exactly on re-analysis)."""

        def r(v: Any) -> Any:
            if isinstance(v, float):
                return round(v, digits) if np.isfinite(v) else None
            if isinstance(v, dict):
                return {k: r(x) for k, x in v.items()}
            return v

        return {k: r(v) for k, v in asdict(self).items()}


def detect(
    t_s: ArrayLike,
    vo2_ml_min: ArrayLike,
    vco2_ml_min: ArrayLike,
    ve_l_min: ArrayLike | None = None,
    *,
    work_rate: tuple[ArrayLike, ArrayLike] | None = None,
    t_start_s: float | None = None,
    vo2_peak_ml_min: float | None = None,
    exclude_start_s: float = EXCLUDE_START_S,
    min_each: int = MIN_BREATHS_EACH_SIDE,
) -> VentilatoryThreshold:
    """The V-slope threshold of the breaths of an incremental phase that starts at ``t_start_s``.

    ``work_rate`` is ``(t_s, W)`` of the load (interpolated at the threshold's time, the first time the
    9-breath running mean of VO2 reaches the threshold VO2).  ``vo2_peak_ml_min`` (the session's, else the
    highest 9-breath mean here) gives the % of peak.  Refusals and the confidence are in the module docstring:
    "high" needs an F test of two lines against one above 10, S2 - S1 >= 0.2 and an agreeing equivalents
    check; "low" when the equivalents disagree or the fit is weak (F < 4).
    """
    out = VentilatoryThreshold()
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(vo2_ml_min, dtype=float)
    c = np.asarray(vco2_ml_min, dtype=float)
    e = np.asarray(ve_l_min, dtype=float) if ve_l_min is not None else np.full(t.shape, np.nan)
    ok = np.isfinite(t) & np.isfinite(v) & np.isfinite(c) & (v > 0) & (c > 0)
    have_ve = ve_l_min is not None and bool(np.any(np.isfinite(e[ok])))
    if have_ve:
        ok &= np.isfinite(e) & (e > 0)
    t0 = float(t[ok][0]) if t_start_s is None and ok.any() else (t_start_s or 0.0)
    ok &= t >= t0
    t, v, c, e = t[ok], v[ok], c[ok], e[ok]
    if t.size < 2 * min_each:
        out.reason = f"too few breaths in the incremental phase ({t.size}, need {2 * min_each})"
        return out
    # running mean of VO2 for the time at the threshold and the peak
    k = min(MEDIAN_BREATHS, t.size)
    vo2_mean = np.convolve(v, np.ones(k) / k, mode="valid")
    t_mean = t[k - 1:]
    peak = float(vo2_peak_ml_min) if vo2_peak_ml_min else float(vo2_mean.max())
    out.vo2_peak_ml_min = peak
    keep = reject_outliers(v) & reject_outliers(c)
    out.excluded["outliers"] = int((~keep).sum())
    early = t < t0 + exclude_start_s
    out.excluded["first_%d_s" % int(exclude_start_s)] = int((early & keep).sum())
    keep &= ~early
    if have_ve:  # acute hyperventilation: CO2 washed out of the stores, not produced (VE/VCO2 runs high)
        ratio = e / c
        k9 = min(MEDIAN_BREATHS, ratio.size)
        padded = np.pad(ratio, k9 // 2, mode="edge")
        local = np.median(np.lib.stride_tricks.sliding_window_view(padded, k9), axis=1)[: ratio.size]
        hyper = local > HYPERVENTILATION_RATIO * float(np.median(ratio[keep]))
        out.excluded["hyperventilation"] = int((hyper & keep).sum())
        keep &= ~hyper
    order = np.argsort(v[keep], kind="stable")
    tv, vv, cv, ev = (a[keep][order] for a in (t, v, c, e))
    if have_ve and vv.size >= 2 * min_each:  # above the respiratory compensation point: VE outruns VCO2
        rc = two_line_fit(np.sort(cv), ev[np.argsort(cv, kind="stable")], min_each)
        if rc is not None and rc.s1 > 0 and rc.s2 - rc.s1 > 0.1 * rc.s1 and rc.f_statistic > 10.0:
            above = cv > rc.intersection_x
            out.excluded["above_respiratory_compensation"] = int(above.sum())
            tv, vv, cv, ev = tv[~above], vv[~above], cv[~above], ev[~above]
    out.breaths_used = int(vv.size)
    fit = two_line_fit(vv, cv, min_each)
    if fit is None:
        out.reason = f"too few breaths for two regression lines ({vv.size}, need {2 * min_each})"
        return out
    out.s1, out.s2, out.f_statistic = fit.s1, fit.s2, fit.f_statistic
    if fit.s2 - fit.s1 <= MIN_SLOPE_INCREASE:
        out.reason = f"no breakpoint: slopes differ by < {MIN_SLOPE_INCREASE} (S1 {fit.s1:.2f}, S2 {fit.s2:.2f})"
        return out
    x = fit.intersection_x
    if not (vv[0] <= x <= vv[-1]):
        out.reason = "no breakpoint: the two lines cross outside the measured VO2"
        return out
    below, above_n = int((vv < x).sum()), int((vv >= x).sum())
    out.breaths_below, out.breaths_above = below, above_n
    if above_n < min_each:
        out.reason = f"too few breaths above the threshold ({above_n}, need {min_each})"
        return out
    if below < min_each:
        out.reason = f"too few breaths below the threshold ({below}, need {min_each})"
        return out
    out.vo2_ml_min = x
    out.vco2_ml_min = fit.a1 + fit.s1 * x
    out.vo2_pct_peak = 100.0 * x / peak if peak > 0 else None
    cross = np.nonzero(vo2_mean >= x)[0]
    if cross.size:
        out.t_s = float(t_mean[cross[0]])
        if work_rate is not None:
            wt = np.asarray(work_rate[0], dtype=float)
            ww = np.asarray(work_rate[1], dtype=float)
            good = np.isfinite(wt) & np.isfinite(ww)
            if good.any():
                out.work_rate_w = float(np.interp(out.t_s, wt[good], ww[good]))
    notes: list[str] = []
    agrees: bool | None = None
    if have_ve:
        by_time = np.argsort(tv, kind="stable")
        ex, inc, co2_rises = equivalents_threshold(tv[by_time], vv[by_time], cv[by_time], ev[by_time], min_each)
        agrees = None if ex is None else bool(abs(ex - x) <= AGREEMENT_FRACTION * x and not co2_rises)
        out.equivalents = asdict(EquivalentsCheck(
            ex, inc, co2_rises, agrees,
            None if ex is not None else "VE/VO2 does not turn up"))
        if not agrees:
            notes.append("the ventilatory equivalents do not confirm it")
    else:
        notes.append("no VE: no ventilatory-equivalents cross-check")
    f = fit.f_statistic
    if f < 4.0:
        notes.append(f"weak two-line fit (F {f:.1f})")
    if agrees and f > 10.0 and fit.s2 - fit.s1 >= 0.2:
        out.confidence = "high"
    elif agrees is False or f < 4.0:
        out.confidence = "low"
    else:
        out.confidence = "moderate"
    out.reason = "; ".join(notes) or None
    return out

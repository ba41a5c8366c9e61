"""The V-slope detector (backend/domain/analysis/ventilatory_threshold.py) on synthetic breaths with a known
breakpoint, against a brute-force numpy.polyfit on every split, and its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.analysis import ventilatory_threshold as vt


def ramp_breaths(seed: int, *, vt_ml_min: float = 1500.0, s1: float = 0.95, s2: float = 1.35,
                 noise: float = 40.0, n: int = 240, duration_s: float = 600.0, start_s: float = 100.0
                 ) -> dict[str, np.ndarray]:
    """Breaths of a ramp: VO2 linear in time from 500 to 2500 ml/min, VCO2 two lines meeting at ``vt_ml_min``,
    VE proportional to VCO2; Gaussian breath noise; the work rate 0 -> 200 W over the ramp."""
    rng = np.random.default_rng(seed)
    t = start_s + np.sort(rng.uniform(0.0, duration_s, n))
    vo2_true = 500.0 + 2000.0 * (t - start_s) / duration_s
    vco2_true = 0.85 * 500.0 + s1 * (vo2_true - 500.0) + (s2 - s1) * np.maximum(0.0, vo2_true - vt_ml_min)
    vo2 = vo2_true + noise * rng.standard_normal(n)
    vco2 = vco2_true + noise * rng.standard_normal(n)
    ve = 0.03 * vco2_true * (1.0 + 0.04 * rng.standard_normal(n))
    wt = np.array([start_s, start_s + duration_s])
    return {"t": t, "vo2": vo2, "vco2": vco2, "ve": ve, "wt": wt, "ww": np.array([0.0, 200.0])}


def brute_force(x: np.ndarray, y: np.ndarray, min_each: int) -> tuple[int, float]:
    """The split and pooled RSS by numpy.polyfit on every split (an independent computation)."""
    best = (0, np.inf)
    for k in range(min_each, x.size - min_each + 1):
        rss = 0.0
        for xs, ys in ((x[:k], y[:k]), (x[k:], y[k:])):
            p = np.polyfit(xs, ys, 1)
            rss += float(np.sum((ys - np.polyval(p, xs)) ** 2))
        if rss < best[1]:
            best = (k, rss)
    return best


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_two_line_fit_matches_polyfit_on_every_split(seed: int) -> None:
    d = ramp_breaths(seed, n=120)
    order = np.argsort(d["vo2"])
    x, y = d["vo2"][order], d["vco2"][order]
    fit = vt.two_line_fit(x, y, 10)
    assert fit is not None
    k, rss = brute_force(x, y, 10)
    assert fit.split == k
    assert fit.rss == pytest.approx(rss, rel=1e-9)
    p1, p2 = np.polyfit(x[:k], y[:k], 1), np.polyfit(x[k:], y[k:], 1)
    assert (fit.s1, fit.a1, fit.s2, fit.a2) == pytest.approx((p1[0], p1[1], p2[0], p2[1]), rel=1e-8)
    assert fit.intersection_x == pytest.approx((p2[1] - p1[1]) / (p1[0] - p2[0]), rel=1e-8)


@pytest.mark.parametrize("seed", range(5))
def test_known_breakpoint_is_found_within_11_percent(seed: int) -> None:
    """40 ml/min breath noise on VO2 and VCO2 (Lamarra et al. 1987's order): over 30 seeds the estimate is
    1463 +- 55 ml/min (mean +- SD) for a true 1500, worst 1343 (10.5 %): 11 % per session."""
    d = ramp_breaths(seed)
    r = vt.detect(d["t"], d["vo2"], d["vco2"], d["ve"], work_rate=(d["wt"], d["ww"]), t_start_s=100.0,
                  vo2_peak_ml_min=2500.0)
    assert r.vo2_ml_min == pytest.approx(1500.0, rel=0.11), r
    assert r.vo2_pct_peak == pytest.approx(100.0 * r.vo2_ml_min / 2500.0)
    assert r.s1 == pytest.approx(0.95, abs=0.1) and r.s2 == pytest.approx(1.35, abs=0.15)
    # VO2 reaches 1500 at 300 s into the ramp, at 100 W (the running mean lags a few breaths)
    assert r.t_s == pytest.approx(400.0, abs=40.0)
    assert r.work_rate_w == pytest.approx(100.0, abs=15.0)
    assert r.equivalents is not None and r.equivalents["agrees"] is True
    assert r.confidence == "high" and r.reason is None
    assert r.excluded["first_60_s"] > 0


def test_the_mean_over_seeds_is_within_4_percent() -> None:
    found = [vt.detect(d["t"], d["vo2"], d["vco2"], d["ve"], t_start_s=100.0).vo2_ml_min
             for d in (ramp_breaths(s) for s in range(10, 20))]
    assert all(f is not None for f in found)
    assert float(np.mean([f for f in found if f is not None])) == pytest.approx(1500.0, rel=0.04)


def test_no_breakpoint_is_refused() -> None:
    d = ramp_breaths(1, s2=0.95)  # one line
    r = vt.detect(d["t"], d["vo2"], d["vco2"], d["ve"], t_start_s=100.0)
    assert r.vo2_ml_min is None
    assert r.reason is not None and r.reason.startswith("no breakpoint")


def test_too_few_breaths_above_the_threshold_is_refused() -> None:
    d = ramp_breaths(1, vt_ml_min=2420.0, noise=5.0)  # the break near the end: a handful of breaths above it
    r = vt.detect(d["t"], d["vo2"], d["vco2"], None, t_start_s=100.0, min_each=20)
    assert r.vo2_ml_min is None
    assert r.reason is not None and ("too few breaths above" in r.reason or "no breakpoint" in r.reason)


def test_too_few_breaths_in_all() -> None:
    d = ramp_breaths(1, n=30)
    r = vt.detect(d["t"], d["vo2"], d["vco2"], d["ve"], t_start_s=100.0)
    assert r.vo2_ml_min is None and "too few breaths" in (r.reason or "")


def test_outlier_breaths_do_not_move_the_threshold() -> None:
    d = ramp_breaths(2)
    clean = vt.detect(d["t"], d["vo2"], d["vco2"], d["ve"], t_start_s=100.0)
    vo2, vco2 = d["vo2"].copy(), d["vco2"].copy()
    for i in (150, 170, 200):  # coughs: half the gas, late in the ramp
        vo2[i] *= 0.5
        vco2[i] *= 0.5
    dirty = vt.detect(d["t"], vo2, vco2, d["ve"], t_start_s=100.0)
    assert dirty.excluded["outliers"] >= 3
    assert dirty.vo2_ml_min == pytest.approx(clean.vo2_ml_min, rel=0.02)


def test_without_ve_the_confidence_is_not_high_and_says_why() -> None:
    d = ramp_breaths(3)
    r = vt.detect(d["t"], d["vo2"], d["vco2"], None, t_start_s=100.0)
    assert r.vo2_ml_min == pytest.approx(1500.0, rel=0.05)
    assert r.confidence == "moderate" and "no VE" in (r.reason or "")
    assert r.to_dict()["vo2_ml_min"] == round(r.vo2_ml_min, 3)

"""The breath-by-breath (causal) estimate of the hyperventilation episodes' VO2 (design/vo2_episode_tracker.py)
against the offline one the results use (``vo2_control_results.episode_vo2``), and against the VO2 an episode
really added on synthetic breaths."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.design.vo2_episode_tracker import EpisodeVo2Tracker, has_episode_model
from backend.domain.design.vo2_kinetics_fit import PARAM_NAMES
from backend.domain.protocols.vo2_control_results import episode_vo2

THETA = dict(zip(PARAM_NAMES, (450.0, 5.7, 132.0, 10.0, 0.2, 8.0, 0.0)))
RER = 0.85
MODEL = {"continuous": {"theta": THETA, "measured_disturbance": {
    "used": True, "rer": RER, "gain_ml_min_per_ml_min": [0.4], "tau_z_s": 15.0, "tau_co2_lag_s": 30.0}}}


def breaths(episode: tuple[float, float, float] | None, seed: int = 0) -> tuple[np.ndarray, ...]:
    """Breaths every ~3 s over 900 s at a constant metabolic VO2 of 800 ml/min and RER; an episode ``(start,
    end, excess VCO2)`` adds that VCO2 and the VO2 the model's gain ``g`` reads in a steady episode: ``d = g
    (x - R d)``, so ``d = g x / (1 + g R)``."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(2.5, 3.5, 300))
    vo2 = np.full(t.size, 800.0)
    vco2 = RER * vo2
    added = np.zeros(t.size)
    if episode is not None:
        a, b, x = episode
        on = (t >= a) & (t < b)
        vco2 = vco2 + np.where(on, x, 0.0)
        added = np.where(on, 0.4 * x / (1.0 + 0.4 * RER), 0.0)
        vo2 = vo2 + added
    return t, vo2, vco2, added


def test_equals_the_offline_estimate_when_the_median_is_settled() -> None:
    # a late episode, shorter than half the record: the running median of ExCO2 is the record's from the start
    t, vo2, vco2, _ = breaths((600.0, 660.0, 300.0))
    sw, lev = np.array([100.0, 400.0]), np.array([20.0, 40.0])
    tr = EpisodeVo2Tracker(MODEL)
    online = []
    k = 0
    for ti, y, c in zip(t, vo2, vco2):
        while k < sw.size and sw[k] <= ti:
            tr.work_rate(float(sw[k]), float(lev[k]))
            k += 1
        online.append(tr.breath(float(ti), float(y), float(c)))
    ve = 0.03 * vco2
    t_off, d_off, rer = episode_vo2(t, vo2, vco2, ve, MODEL["continuous"]["measured_disturbance"], THETA, sw, lev)
    assert rer == pytest.approx(RER, rel=1e-6)  # the record's RER outside the episode is the model's
    np.testing.assert_allclose(np.array(online), d_off, rtol=1e-6, atol=1e-6)


def test_tracks_the_vo2_an_episode_added_and_reads_zero_without() -> None:
    t, vo2, vco2, added = breaths((300.0, 360.0, 250.0), seed=2)
    tr = EpisodeVo2Tracker(MODEL)
    d = np.zeros(t.size)
    for i, (a, b, c) in enumerate(zip(t, vo2, vco2)):
        d[i] = tr.breath(float(a), float(b), float(c)) or 0.0
        if a < 360.0 <= t[i + 1]:
            window = tr.window_mean(360.0, 20.0)  # the window closing at the episode's end
    assert np.max(np.abs(d[t < 300.0])) < 1e-9  # nothing before the episode
    # the 15 s lag: within 2 % of the added VO2 (74.6 ml/min) by the episode's end (60 s = 4 lags), gone later
    x = added.max()
    assert x == pytest.approx(74.6, abs=0.1)
    assert d[(t > 350.0) & (t < 360.0)].max() == pytest.approx(x, rel=0.02)
    assert np.max(np.abs(d[t > 480.0])) < 0.02 * x
    held = [(a, v) for a, v in zip(t, d) if 330.0 < a < 360.0]
    assert 0.8 * x < window < x and window == pytest.approx(np.mean([v for _, v in held]), rel=0.05)
    quiet = EpisodeVo2Tracker(MODEL)
    t2, y2, c2, _ = breaths(None, seed=3)
    assert max(abs(quiet.breath(float(a), float(b), float(c)) or 0.0) for a, b, c in zip(t2, y2, c2)) < 1e-9


def test_refuses_a_model_without_the_disturbance() -> None:
    assert has_episode_model(MODEL)
    bare = {"continuous": {"theta": THETA, "measured_disturbance": {"used": False}}}
    assert not has_episode_model(bare) and not has_episode_model({})
    with pytest.raises(ValueError, match="no excess-CO2"):
        EpisodeVo2Tracker(bare)
    assert EpisodeVo2Tracker(MODEL).breath(1.0, float("nan"), 700.0) is None

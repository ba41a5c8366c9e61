"""The simulator's truth for the VO2 design model's static gain (issue 15): the inner loop's static gain is read
on the settled periods, not on every period (a switch's first period is a transient)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.domain.protocols.vo2_identification import identification_truth


def test_inner_loop_gain_is_the_settled_ratio_not_the_same_period_slope() -> None:
    rng = np.random.default_rng(3)
    levels, level = [], 0
    while len(levels) < 90:  # a PRBS of 20 s periods, holds of 2-10 periods
        levels += [level] * int(rng.integers(2, 11))
        level = 1 - level
    us = [49.0 if x else 24.5 for x in levels[:90]]
    gain, tau_s, T = 1.04, 6.0, 20.0  # the patient reaches 1.04 x the target, with a 6 s lag
    trues, w = [], us[0] * gain
    for u in us:  # the mean of a first-order response over each 20 s period
        target = gain * u
        mean = target + (w - target) * tau_s / T * (1.0 - math.exp(-T / tau_s))
        w = target + (w - target) * math.exp(-T / tau_s)
        trues.append(mean)
    st = identification_truth({"vo2_gain_ml_min_per_w": 5.8, "tau2_s": 140.0}, us, trues, [0.0] * 90, 0.5, T)
    assert st["inner_loop_gain_true_w_per_reference_w"] == pytest.approx(gain, rel=1e-3)
    assert st["inner_loop_gain_all_periods_w_per_reference_w"] < 0.97 * gain  # the transients read it low
    assert st["expected_model_static_gain_ml_min_per_w"] == pytest.approx(gain * 5.8, rel=1e-3)

"""Issue 15's bounds on a small subset, with the bench's own session driver (bench/bench_work_rate_bias.py):
the median bias of the displayed (active) estimate over seeds is within +-5 % of the true active power in the
active phase and within +-0.5 W in the final passive phase; and the independent error-model check
(bench/bench_work_rate_error_models.py): a change of the passive forces after the calibration biases the estimate
by its own cycle-mean power (docs/work_rate.md eq. WR.9), zero for a conservative one.  The whole table (S1-S3, SET
and IET, 5 and 100 Hz, 5 seeds) is the bench's, quoted in docs/work_rate.md."""

from __future__ import annotations

import statistics

import numpy as np
import pytest

from bench.bench_work_rate_bias import run_session
from bench.bench_work_rate_error_models import base_error, draw_error, record_session, run_estimates

pytestmark = pytest.mark.slow


def test_median_bias_of_the_displayed_estimate_within_the_stated_bounds() -> None:
    runs = [run_session("lokomat_s2", "set", seed, 5.0) for seed in (1, 2, 3)]
    active = statistics.median(r.active_pct["active"] for r in runs)
    passive = statistics.median(r.passive_w["active"] for r in runs)
    assert abs(active) <= 5.0 and abs(passive) <= 0.5
    # the thesis's estimate, kept as the reproduction, reads far low where the active one does not
    assert statistics.median(r.active_pct["thesis"] for r in runs) < -30.0


def test_a_change_since_the_calibration_biases_by_its_cycle_mean_power() -> None:
    data = record_session(1)
    base = base_error(data)
    rng = np.random.default_rng(7)
    for kind in ("conservative_change", "viscous_change", "locked"):
        err, predicted = draw_error(kind, rng, data)
        r = run_estimates(data, err)
        assert r["active"] - base["active"] == pytest.approx(predicted, abs=0.2), kind


def test_spastic_subject_within_the_bounds_against_the_signed_truth() -> None:
    """S3's spasms put power of both signs into the cycle: the signed truth (the estimand, WR.8) stays about 0 in
    passive walking and the displayed estimate meets the bounds against it; the thesis's rectified measure of the
    same true powers reads about 1 W there (docs/work_rate.md, "Which truth judges the bound")."""
    # seeds 1-5, the table's (issue 15 asks for 5): over seeds 1-3 alone the active median is -5.03 %, S3 is close
    # to the bound (the -2 to -3 % of the simulator's 50 Hz deflection residual is in every cell)
    runs = [run_session("lokomat_s3", "set", seed, 5.0) for seed in range(1, 6)]
    assert abs(statistics.median(r.active_pct_net["active"] for r in runs)) <= 5.0
    assert abs(statistics.median(r.passive_w_net["active"] for r in runs)) <= 0.5
    # the two truths differ in passive walking by the spasms' rectified power
    assert statistics.median(r.passive_w["active"] - r.passive_w_net["active"] for r in runs) < -0.3

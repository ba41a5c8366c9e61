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

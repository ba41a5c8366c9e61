"""PRBS generator: two levels, seeded, hold-time bounds (thesis 2.2.2, 5.3.4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.domain.design.prbs import hold_lengths, prbs, prbs_for_rise_time


@settings(max_examples=40, deadline=None)
@given(min_hold=st.integers(1, 6), extra=st.integers(1, 30), seed=st.integers(0, 10_000),
       method=st.sampled_from(["mls", "random"]))
def test_levels_and_hold_bounds(min_hold: int, extra: int, seed: int, method: str) -> None:
    max_hold = 2 * min_hold + extra
    p = prbs(3000, low=25.0, high=50.0, min_hold=min_hold, max_hold=max_hold, seed=seed, method=method)
    assert set(np.unique(p.values)) == {25.0, 50.0}
    holds = hold_lengths(p.values)[1:-1]          # first/last runs may be cut by the record ends
    assert holds.min() >= min_hold
    assert holds.max() <= max_hold


def test_seeded_reproducible_and_seed_dependent() -> None:
    a = prbs(500, seed=1, method="random").values
    b = prbs(500, seed=1, method="random").values
    c = prbs(500, seed=2, method="random").values
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_mls_longest_run_and_two_valued_autocorrelation() -> None:
    p = prbs(31 * 3, min_hold=3, max_hold=15, seed=0, method="mls")   # nbits = 5, period 31 chips
    assert p.nbits == 5
    chips = p.values[::3][:31]
    assert hold_lengths(np.tile(chips, 3)).max() == 5                 # longest run = nbits chips
    x = np.where(chips > 0, 1.0, -1.0)
    acf = np.array([np.dot(x, np.roll(x, k)) for k in range(31)])
    assert acf[0] == 31
    np.testing.assert_array_equal(acf[1:], -1.0)                      # m-sequence property


def test_for_rise_time_longest_hold_matches_rise_time() -> None:
    """Thesis 5.3.4: longest hold ~ rise time (200 s at the 20 s VO2 sample time -> 10 samples)."""
    p = prbs_for_rise_time(3600.0, 20.0, 200.0, low=0.25, high=0.5, seed=4)
    assert p.max_hold == 10
    assert hold_lengths(p.values)[1:-1].max() * 20.0 <= 200.0
    assert p.values.size == 180


def test_invalid() -> None:
    with pytest.raises(ValueError):
        prbs(10, min_hold=4, max_hold=5, method="mls")
    with pytest.raises(ValueError):
        prbs(10, low=1.0, high=1.0)
    with pytest.raises(ValueError):
        prbs(10, method="lfsr")  # type: ignore[arg-type]

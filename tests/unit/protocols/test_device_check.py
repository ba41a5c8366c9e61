"""device_check's pass/fail: the dropout allowance in whole samples, and a slow stream over a short window."""

from __future__ import annotations

import pytest

from backend.domain.protocols.device_check import allowed_dropouts
from sim_devices import presets
from tests.unit.protocols.helpers import run


@pytest.mark.parametrize(
    ("fraction", "expected", "allowed"),
    [(0.03, 10, 1), (0.03, 600, 18), (0.03, 601, 19), (0.02, 50, 1), (0.02, 51, 2), (0.35, 4, 2), (0.0, 600, 0)],
)
def test_allowed_dropouts_is_the_fraction_in_whole_samples_at_least_one(
    fraction: float, expected: int, allowed: int
) -> None:
    assert allowed_dropouts(fraction, expected) == allowed


def test_one_heart_rate_dropout_in_a_default_check_passes_and_a_silent_stream_fails() -> None:
    """The 1 Hz heart-rate stream over the default 10 s: seed 9's simulated analyser drops one sample (10 % of 10),
    within what 3 % of 10 samples allows (one); before, this failed the whole check."""
    st = presets.get("vo2_sa").make_station(9, {})
    r, _ = run("device_check", st, {"tare_s": 1.0, "duration_s": 10.0}, {}, seed=9, live_fps=0)
    (hr,) = [c for c in r.results_data["channels"] if c["stream"] == "heart_rate"]
    assert hr["gaps"] + hr["dropouts"] == 1 and hr["allowed_dropouts"] == 1
    assert hr["pass"] and not hr["reasons"]
    assert r.results_data["pass"]

    # a stream that stops: the watchdog faults the session (actuators safe), whatever the allowance
    st = presets.get("vo2_sa").make_station(9, {})
    r, _ = make_and_silence(st)
    assert r.state.value == "faulted" and "heart_rate" in (r.reason or "")


def make_and_silence(st):  # noqa: ANN001, ANN201
    from tests.unit.protocols.helpers import make_runner

    r, cap = make_runner("device_check", st, {"tare_s": 1.0, "duration_s": 10.0}, {}, seed=9, live_fps=0)
    st.inject_fault("heart_rate", "silent")
    r.run_blocking()
    return r, cap

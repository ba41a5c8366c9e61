"""device_check's pass/fail: the dropout allowance in whole samples, and a slow stream over a short window."""

from __future__ import annotations

from typing import Any

import math

import numpy as np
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


def _ndt_check(seconds: float, attached: bool, fault: tuple[str, str] | None = None) -> dict[str, Any]:
    from tests.unit.protocols.helpers import make_runner

    p = presets.get("ndt_patient_2")
    st = p.make_station(3, p.patient)
    r, _ = make_runner("device_check", st, {"tare_s": 1.0, "duration_s": seconds, "patient_attached": attached},
                       p.patient, seed=3, live_fps=0)
    if fault:
        st.inject_fault(*fault)
    r.run_blocking()
    assert r.results_data is not None
    return r.results_data


def test_a_walking_patient_fails_the_rest_check_and_passes_the_patient_attached_one() -> None:
    """Issue 18, found 11: with a walker in the NDT trainer the rest criteria failed 48 of 52 marker channels on
    "noise" (their spread is the walking).  Attached: the third-difference estimate recovers the tracker's
    simulated noise (0.5 mm RMS in 3-D, sim_devices/ndt/station.py: 0.289 mm per axis) and every channel passes."""
    from sim_devices.ndt.station import MOCAP_NOISE_RMS_MM

    rest = _ndt_check(6.0, attached=False)
    marker_fails = [c for c in rest["channels"] if c["stream"] == "mocap" and not c["pass"]]
    assert len(marker_fails) >= 40 and all("noise SD" in c["reasons"][0] for c in marker_fails)
    assert rest["mode"] == "at_rest" and not rest["pass"]

    att = _ndt_check(6.0, attached=True)
    assert att["mode"] == "patient_attached"
    noise = sorted(c["noise_sd"] for c in att["channels"] if c["stream"] == "mocap")
    truth = MOCAP_NOISE_RMS_MM / math.sqrt(3.0)
    assert noise[len(noise) // 2] == pytest.approx(truth, rel=0.2), noise
    assert noise[-1] < 1.0  # every marker axis within its 1 mm specification
    assert not [c for c in att["channels"] if c["stream"] == "mocap" and any("noise" in x for x in c["reasons"])]


def test_patient_attached_still_fails_a_stuck_sensor() -> None:
    """A moving person's signals always change: a stuck tracker fails, even though its "noise" is zero."""
    res = _ndt_check(3.0, attached=True, fault=("mocap", "stuck"))
    stuck = [c for c in res["channels"] if "no change over the whole stream (stuck)" in c["reasons"]]
    assert stuck and all(c["stream"] == "mocap" for c in stuck) and not res["pass"]


def test_difference_noise_sd_ignores_a_smooth_movement_and_jumps() -> None:
    """The estimator on a known signal: a 300 mm, 1 Hz movement at 100 Hz plus white noise of SD 0.3 mm and a few
    marker jumps; the plain SD is the movement's (~212 mm), the estimate the noise's."""
    from backend.domain.protocols.device_check import difference_noise_sd

    rng = np.random.default_rng(4)
    t = np.arange(0, 20, 0.01)
    x = 300 * np.sin(2 * np.pi * t) + rng.normal(0, 0.3, t.size)
    x[[200, 900, 1500]] += 40.0
    assert float(np.std(x)) > 200
    assert difference_noise_sd(x) == pytest.approx(0.3, rel=0.1)
    assert difference_noise_sd(np.full(100, 5.0)) == 0.0
    assert math.isnan(difference_noise_sd(np.ones(5)))

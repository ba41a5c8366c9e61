"""The virtual hemiparetic walker: Table II's A columns as measured, and its response to rope pulls."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.analysis.asymmetry import cycles_from_events, summarize
from backend.domain.analysis.gait_events import detect_gait_events
from sim_devices.ndt.presets import TABLE_II_A
from sim_devices.ndt.recording import markers_from_samples
from sim_devices.presets import get

RATE = 100.0


def _session(preset: str, seed: int, a1: float, b: float, a2: float, setup=None):  # noqa: ANN001, ANN202
    """Run A1 (no pulls), B (therapist engaged), A2; return the station and its samples."""
    st = get(preset).make_station(seed, {})
    if setup:
        setup(st)
    st.start(0.0)
    samples = []
    for k in range(1, int((a1 + b + a2) * RATE) + 1):
        t = k / RATE
        if k == int(a1 * RATE) and b > 0:
            st.therapist.engage(t)
        if k == int((a1 + b) * RATE):
            st.therapist.release()
        samples += st.read(t, 1 / RATE)
    return st, samples


def _true_phase_mean(st, lo: float, hi: float, key: str = "asym_sp_pct") -> float:  # noqa: ANN001
    vals = [s[key] for s in st.truth()["strides"] if lo <= s["t_start_s"] and s["t_end_s"] <= hi]
    return float(np.mean(vals))


def test_presets_registered() -> None:
    for pid in ("ndt_patient_1", "ndt_patient_2"):
        p = get(pid)
        assert p.protocols == ("aba_gait", "device_check") and p.station == "ndt"


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["ndt_patient_1", "ndt_patient_2"])
def test_measured_a1_matches_table_ii(preset: str) -> None:
    """Over three seeds of a 3-minute A1, the asymmetry our analysis measures matches Table II's A_th column."""
    means = {"asym_sp_pct": [], "asym_sl_pct": []}
    sds = {"asym_sp_pct": [], "asym_sl_pct": []}
    for seed in (1, 2, 3):
        st, samples = _session(preset, seed, 180.0, 0.0, 0.0)
        t, markers = markers_from_samples(samples)
        cycles, _ = cycles_from_events(detect_gait_events(t, markers), st.walker.paretic)
        assert len(cycles) > 80
        for key in means:
            s = summarize(getattr(c, key) for c in cycles)
            means[key].append(s["mean"])
            sds[key].append(s["sd"])
    target = TABLE_II_A[preset]
    tol_mean = {"asym_sp_pct": 0.25 * target["asym_sp_pct"][1] + 2.0, "asym_sl_pct": 4.0}
    for key, (m, sd) in target.items():
        assert np.mean(means[key]) == pytest.approx(m, abs=tol_mean[key]), key
        assert np.mean(sds[key]) == pytest.approx(sd, rel=0.3), key


def test_well_timed_pulls_reduce_asymmetry_with_partial_carry_over() -> None:
    st, _ = _session("ndt_patient_1", 7, 120.0, 240.0, 120.0)
    a1 = _true_phase_mean(st, 0.0, 120.0)
    b_late = _true_phase_mean(st, 240.0, 360.0)
    a2 = _true_phase_mean(st, 370.0, 480.0)
    assert b_late < 0.8 * a1  # lower during B
    assert b_late < a2 < 0.95 * a1  # A' keeps part of it
    sl_a1, sl_b = _true_phase_mean(st, 0, 120, "asym_sl_pct"), _true_phase_mean(st, 240, 360, "asym_sl_pct")
    assert abs(sl_b) < 0.8 * abs(sl_a1)
    learning = [s["learning"] for s in st.truth()["strides"]]
    assert learning[-1] > 0.1 and max(learning) > learning[-1]  # learnt, then partly forgotten
    scores = np.array(st.truth()["pull_scores"]["left"])
    in_b = scores[(scores[:, 0] > 130) & (scores[:, 0] < 360)]
    assert np.median(in_b[:, 3]) > 0.5  # the therapist's pulls score as good


def _mistimed(st) -> None:  # noqa: ANN001
    st.therapist.bias_s = 0.5 * st.walker.stride_s  # pulls in anti-phase


def _too_strong(st) -> None:  # noqa: ANN001
    st.therapist.peak_lb = 30.0


@pytest.mark.parametrize("setup", [_mistimed, _too_strong], ids=["mistimed", "too_strong"])
def test_bad_pulls_do_not_help(setup) -> None:  # noqa: ANN001
    st, _ = _session("ndt_patient_1", 8, 120.0, 240.0, 0.0, setup=setup)
    a1 = _true_phase_mean(st, 0.0, 120.0)
    b = _true_phase_mean(st, 150.0, 360.0)
    assert b >= 0.97 * a1
    assert st.truth()["learning"] < 0.02


def test_rest_forgets_part_of_what_was_learnt() -> None:
    st, _ = _session("ndt_patient_1", 9, 10.0, 200.0, 10.0)
    before = st.walker.learning
    st.rest(1800.0)  # the paper's 30 min
    assert st.walker.learning == pytest.approx(before * np.exp(-1800.0 / st.params.walker.rest_time_constant_s))
    assert st.walker.guidance == 0.0

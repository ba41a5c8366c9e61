"""The simulated breath-by-breath gas analyser: breath timing, noise, hyperventilation, heart rate, faults."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace

import numpy as np
import pytest

from backend.domain.analysis.vo2_averaging import average_breaths
from backend.domain.devices.base import Sample, Station
from sim_devices.vo2.gas_analyser import BREATH_STREAM, HR_STREAM, GasAnalyserStation
from sim_devices.vo2.subjects import SUBJECTS


def drive(station: GasAnalyserStation, t_end: float, dt: float = 0.1, t0: float = 0.0) -> list[Sample]:
    station.start(t0)
    out: list[Sample] = []
    n = round((t_end - t0) / dt)
    for i in range(1, n + 1):
        out.extend(station.read(t0 + i * dt, dt))
    return out


def breaths_of(samples: Iterable[Sample], key: str = "vo2_ml_min") -> tuple[np.ndarray, np.ndarray]:
    b = [(s.t_s, s.values[key]) for s in samples if s.stream == BREATH_STREAM]
    return np.array([x[0] for x in b]), np.array([x[1] for x in b])


def test_is_a_station_with_breath_and_heart_rate_streams() -> None:
    st = GasAnalyserStation(SUBJECTS["vo2_sa"], 1)
    assert isinstance(st, Station)
    assert [s.name for s in st.info.streams] == [BREATH_STREAM, HR_STREAM]
    assert [c.name for c in st.info.stream(BREATH_STREAM).channels] == [
        "vo2_ml_min",
        "vco2_ml_min",
        "ve_l_min",
    ]
    assert st.info.stream(HR_STREAM).rate_hz == 1.0
    assert st.info.actuators == ()
    with pytest.raises(ValueError):
        st.write(0.0, 0.1, {"x": 1.0})
    st.safe()
    st.safe()  # callable repeatedly


def test_breaths_are_irregular_with_the_stated_variability() -> None:
    st = GasAnalyserStation(SUBJECTS["vo2_sa"], 2, lambda t: 0.0, lambda t: t >= 600.0)
    samples = drive(st, 1800.0)
    t, _ = breaths_of(samples)
    # every breath is reported at its end, only new samples, in time order
    assert np.all(np.diff(t) > 0)
    rest = np.diff(t[(t > 60) & (t < 590)])
    walk = np.diff(t[t > 700])
    p = SUBJECTS["vo2_sa"].breathing
    # dropped breaths (1 %) merge two intervals: use the median for the period and a robust CV
    assert np.median(rest) == pytest.approx(p.breath_period_rest_s, rel=0.1)
    assert np.median(walk) == pytest.approx(p.breath_period_walk_s, rel=0.1)
    iqr = np.subtract(*np.percentile(walk, [75, 25]))
    cv_robust = iqr / 1.349 / np.median(walk)
    assert cv_robust == pytest.approx(p.breath_period_cv, abs=0.06)
    assert walk.min() >= p.breath_period_min_s - 1e-9


def test_breath_noise_is_white_with_the_stated_sd() -> None:
    subj = SUBJECTS["vo2_se"]
    st = GasAnalyserStation(subj, 3, lambda t: 30.0, None)
    drive(st, 3600.0, dt=0.25)
    b = [x for x in st.breaths if not x.artefact and x.t_s > 200.0]
    resid = np.array([x.vo2_ml_min - x.vo2_true_ml_min for x in b])
    true = np.array([x.vo2_true_ml_min for x in b])
    expect_sd = subj.breathing.vo2_noise_sd_ml_min + subj.breathing.vo2_noise_cv * true.mean()
    assert resid.std() == pytest.approx(expect_sd, rel=0.1)
    assert abs(resid.mean()) < 0.15 * expect_sd
    r1 = np.corrcoef(resid[:-1], resid[1:])[0, 1]
    assert abs(r1) < 0.1  # breath-to-breath noise is uncorrelated (Lamarra 1987)


def test_noiseless_breaths_average_to_the_true_uptake() -> None:
    subj = SUBJECTS["vo2_sa"]
    quiet = replace(subj, kinetics=subj.kinetics.noiseless(), breathing=subj.breathing.noiseless())
    step_w = 40.0
    st = GasAnalyserStation(quiet, 4, lambda t: step_w if t >= 300.0 else 0.0, None)
    samples = drive(st, 1500.0, dt=0.1)
    t, v = breaths_of(samples)
    # each breath is the true VO2 averaged over that breath
    for br in st.breaths[5:50]:
        assert br.vo2_ml_min == pytest.approx(br.vo2_true_ml_min, rel=1e-12)
    # after phase III is reached the 20 s averages sit on the steady state: rest + walking + gain * W
    _te, y, _ = average_breaths(t, v, period_s=20.0, t0_s=0.0)
    k = quiet.kinetics
    expect = k.vo2_rest_ml_min + k.walking_vo2_ml_min + k.gain_ml_min_per_w * step_w
    assert y[-1] == pytest.approx(expect, rel=0.002)
    assert y[10] == pytest.approx(k.vo2_rest_ml_min + k.walking_vo2_ml_min, rel=0.002)


def test_hyperventilation_episodes_only_for_s_b_and_s_d_and_visible_in_ventilation() -> None:
    counts = {}
    for sid in ("vo2_sa", "vo2_sb", "vo2_sd", "vo2_se"):
        st = GasAnalyserStation(SUBJECTS[sid], 5, lambda t: 30.0, None)
        drive(st, 2400.0, dt=0.5)
        counts[sid] = st.truth()["hyperventilation_episodes"]
    assert counts["vo2_sa"] == 0 and counts["vo2_se"] == 0
    # rate 0.2/min growing by 10 %/min of walking: expected 0.2 * (40 + 0.1 * 40^2 / 2) = 24 episodes
    assert 12 <= counts["vo2_sb"] <= 40 and 12 <= counts["vo2_sd"] <= 40

    st = GasAnalyserStation(SUBJECTS["vo2_sb"], 6, lambda t: 30.0, None)
    drive(st, 2400.0, dt=0.5)
    hyper = [b for b in st.breaths if b.hyperventilation_vo2_ml_min > 50.0]
    calm = [b for b in st.breaths if abs(b.hyperventilation_vo2_ml_min) < 1.0 and b.t_s > 300]
    assert len(hyper) > 20 and len(calm) > 20
    ve_ratio = np.median([b.ve_l_min for b in hyper]) / np.median([b.ve_l_min for b in calm])
    assert ve_ratio > 1.4
    # hyperventilation raises the measured VO2 well above the true uptake, and breathing speeds up
    assert np.median([b.vo2_ml_min - b.vo2_true_ml_min for b in hyper]) > 100.0
    assert np.median([b.duration_s for b in hyper]) < 0.85 * np.median([b.duration_s for b in calm])


def test_heart_rate_stream_at_1_hz_between_rest_and_max() -> None:
    subj = SUBJECTS["vo2_sa"]
    st = GasAnalyserStation(subj, 7, lambda t: 50.0 if t > 600 else 0.0, lambda t: t > 300)
    samples = drive(st, 1800.0)
    hr = [(s.t_s, s.values["hr_bpm"]) for s in samples if s.stream == HR_STREAM]
    t = np.array([h[0] for h in hr])
    v = np.array([h[1] for h in hr])
    assert len(hr) == pytest.approx(1800, rel=0.015)  # 1 Hz with rare dropouts
    assert np.all(np.diff(t) > 0.5)
    k = st.subject.kinetics
    assert np.mean(v[(t > 100) & (t < 300)]) == pytest.approx(k.hr_rest_bpm, abs=2.5)
    late = np.mean(v[t > 1500])
    assert k.hr_rest_bpm + 10 < late < k.hr_max_bpm


@pytest.mark.parametrize("stream", [BREATH_STREAM, HR_STREAM])
def test_fault_injection(stream: str) -> None:
    st = GasAnalyserStation(SUBJECTS["vo2_sa"], 8, lambda t: 20.0, None)
    st.start(0.0)
    for i in range(1, 601):
        st.read(i * 0.1, 0.1)
    st.inject_fault(stream, "silent")
    got = [s for i in range(601, 1201) for s in st.read(i * 0.1, 0.1) if s.stream == stream]
    assert got == []
    st.inject_fault(stream, "stuck")
    got = [s for i in range(1201, 1801) for s in st.read(i * 0.1, 0.1) if s.stream == stream]
    assert len(got) >= 5 and all(s.values == got[0].values for s in got)
    st.inject_fault(stream, "out_of_range")
    got = [s for i in range(1801, 2101) for s in st.read(i * 0.1, 0.1) if s.stream == stream]
    spec = st.info.stream(stream)
    assert got and all(s.values[c.name] > c.high for s in got for c in spec.channels)
    st.clear_fault(stream)
    got = [s for i in range(2101, 2701) for s in st.read(i * 0.1, 0.1) if s.stream == stream]
    assert len({tuple(s.values.values()) for s in got}) == len(got) > 3
    with pytest.raises(ValueError):
        st.inject_fault(stream, "melted")
    with pytest.raises(KeyError):
        st.inject_fault("nope", "silent")


def test_seeded_and_read_rate_independent_in_distribution() -> None:
    a = drive(GasAnalyserStation(SUBJECTS["vo2_sc"], 9, lambda t: 25.0, None), 600.0)
    b = drive(GasAnalyserStation(SUBJECTS["vo2_sc"], 9, lambda t: 25.0, None), 600.0)
    c = drive(GasAnalyserStation(SUBJECTS["vo2_sc"], 10, lambda t: 25.0, None), 600.0)
    assert a == b and a != c
    # the same physics read at 2 Hz or 50 Hz: steady mean VO2 within noise
    slow = breaths_of(
        drive(GasAnalyserStation(SUBJECTS["vo2_se"], 11, lambda t: 25.0, None), 1800.0, dt=0.5)
    )[1]
    fast = breaths_of(
        drive(GasAnalyserStation(SUBJECTS["vo2_se"], 11, lambda t: 25.0, None), 1800.0, dt=0.02)
    )[1]
    assert np.mean(slow[100:]) == pytest.approx(np.mean(fast[100:]), abs=25.0)


def test_truth_reports_parameters_and_state_not_as_channels() -> None:
    st = GasAnalyserStation(SUBJECTS["vo2_sa"], 12, lambda t: 10.0, None)
    drive(st, 60.0)
    tr = st.truth()
    assert tr["vo2_gain_ml_min_per_w"] == pytest.approx(SUBJECTS["vo2_sa"].kinetics.gain_ml_min_per_w)
    assert tr["work_rate_w"] == 10.0 and tr["walking"] is True
    channel_names = {c.name for s in st.info.streams for c in s.channels}
    assert "vo2_model_ml_min" not in channel_names

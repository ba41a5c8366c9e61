"""Expert database (NDT section III): a known sinusoid is recovered; the generated references stay in [Fmin, Fmax]."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.analysis.force_profile import (
    ForceProfile,
    PhaseLockedProfile,
    SinusoidProfile,
    build_expert_profiles,
    dominant_frequency_hz,
    eq1_as_printed,
    extract_profile,
)


def _known_record(seed: int = 0):  # noqa: ANN202
    """60 Hz load-cell-like samples (jitter, dropouts, 0.02 lb noise) of a pull that peaks 0.10 s after each
    opposite heel strike; strides of 1.6 s +-3 %; F between 2 and 8 lb."""
    rng = np.random.default_rng(seed)
    hs = np.cumsum(1.6 * (1 + 0.03 * rng.standard_normal(60)))
    t = np.arange(hs[0], hs[-1], 1 / 60.0)
    t = np.sort(t + rng.normal(0, 0.0005, size=len(t)))  # timestamp jitter
    t = t[(rng.random(len(t)) > 0.01) & (t >= hs[0]) & (t < hs[-1])]  # 1 % dropouts
    k = np.searchsorted(hs, t, side="right") - 1
    phase = (t - hs[k]) / (hs[k + 1] - hs[k])
    f = 2.0 + 6.0 * 0.5 * (1 + np.cos(2 * np.pi * (phase - 0.10 / 1.6)))
    return t, f + rng.normal(0, 0.02, len(t)), hs


def test_known_sinusoid_is_recovered() -> None:
    t, f, hs = _known_record()
    p = extract_profile(t, f, hs, "left")
    assert p.frequency_hz == pytest.approx(1 / 1.6, abs=0.01)
    assert p.f_max_lb == pytest.approx(8.0, abs=0.1)
    assert p.f_min_lb == pytest.approx(2.0, abs=0.1)
    assert p.pull_delay_s == pytest.approx(0.10, abs=0.02)
    assert p.pull_phase_pct == pytest.approx(100 * 0.10 / 1.6, abs=1.5)
    assert p.n_cycles >= 55


def test_dominant_frequency_of_a_pure_tone() -> None:
    t = np.arange(0, 120, 1 / 60.0)
    assert dominant_frequency_hz(t, 3 + np.sin(2 * np.pi * 0.7317 * t)) == pytest.approx(0.7317, abs=0.002)


def test_eq1_as_printed_leaves_the_rope_band_but_the_generator_does_not() -> None:
    fmin, fmax, f = 2.0, 8.0, 0.6
    printed = [eq1_as_printed(x, fmax, fmin, f) for x in np.arange(0, 5, 0.001)]
    assert min(printed) == pytest.approx(2 * fmin - fmax, abs=1e-3)  # -4 lb: a rope cannot push
    gen = SinusoidProfile(fmin, fmax, f)
    vals = np.array([gen(x) for x in np.arange(0, 5, 0.001)])
    assert vals.min() >= fmin - 1e-9 and vals.max() <= fmax + 1e-9
    assert vals.max() - vals.min() == pytest.approx(fmax - fmin, abs=1e-3)
    assert gen(0.0) == pytest.approx(fmin)  # starts at F_min: no step at loop start
    # dominant frequency kept
    assert dominant_frequency_hz(np.arange(0, 60, 0.005), [gen(x) for x in np.arange(0, 60, 0.005)]) == \
        pytest.approx(f, abs=0.005)


def test_rope_limit_and_floor() -> None:
    prof = ForceProfile(side="left", f_max_lb=30.0, f_min_lb=-1.0, frequency_hz=0.6, pull_delay_s=0.0,
                        pull_phase_pct=0.0)
    gen = SinusoidProfile.from_profile(prof, min_force_lb=0.5, max_force_lb=20.0)
    vals = [gen(x) for x in np.arange(0, 3, 0.01)]
    assert min(vals) >= 0.5 - 1e-9 and max(vals) <= 20.0 + 1e-9


def test_phase_locked_profile_peaks_after_each_heel_strike() -> None:
    gen = PhaseLockedProfile(f_min_lb=1.0, f_max_lb=7.0, pull_delay_s=0.12, initial_period_s=1.0)
    assert gen(0.5) == 1.0  # nothing detected yet
    strikes = [1.0, 2.5, 4.0, 5.5]
    peaks = []
    dt = 0.005
    for a in strikes:
        gen.heel_strike(a)
        ts = np.arange(a, a + 1.5, dt)
        vals = [gen(x) for x in ts]
        peaks.append(ts[int(np.argmax(vals))] - a)
        assert min(vals) >= 1.0 - 1e-9 and max(vals) <= 7.0 + 1e-9
    assert gen.period_s == pytest.approx(1.5)
    assert peaks[-1] == pytest.approx(0.12, abs=dt)
    gen.heel_strike(5.6)  # a duplicate detection 0.1 s later is ignored
    assert gen.last_hs_t_s == 5.5
    # no strike for long: fades to F_min
    assert gen(5.5 + 3.0 * 1.5) == pytest.approx(1.0)


def test_build_expert_profiles_from_a_simulated_therapist_session() -> None:
    from sim_devices.ndt.recording import forces_from_samples
    from sim_devices.presets import get

    st = get("ndt_patient_1").make_station(5, {})
    st.start(0.0)
    samples = []
    rate = 100.0
    for k in range(1, int(150 * rate) + 1):
        t = k / rate
        if k == int(10 * rate):
            st.therapist.engage(t)
        samples += st.read(t, 1 / rate)
    truth = st.truth()
    t, fl, fr = forces_from_samples(samples)
    m = t > 20.0
    ev = truth["events"]
    prof = build_expert_profiles(t[m], fl[m], fr[m], [x for x in ev["left_hs"] if x > 20],
                                 [x for x in ev["right_hs"] if x > 20])
    stride = np.median(np.diff(ev["left_hs"]))
    for side in ("left", "right"):
        assert prof[side].frequency_hz == pytest.approx(1 / stride, rel=0.05)
        assert 1.0 < prof[side].f_min_lb < 3.0 < 5.0 < prof[side].f_max_lb < 12.0
        # the virtual therapist aims at the opposite heel strike (+ her bias, jitter and the hand's lag)
        assert abs(prof[side].pull_delay_s - truth["therapist"]["bias_s"]) < 0.15

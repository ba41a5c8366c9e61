"""The simulated Lokomat station: Station protocol, sampling, faults, truth, subject behaviour, presets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from backend.domain.analysis.work_rate import ANGLE_CHANNELS, FORCE_CHANNELS, ORTHOSIS_STREAM
from backend.domain.devices.base import Station
from sim_devices import presets as registry
from sim_devices.lokomat.presets import SUBJECTS, make_lokomat_station, subject_params
from sim_devices.lokomat.station import LokomatStation
from sim_devices.lokomat.subject import SubjectParams


def walk(st: LokomatStation, t0: float, t1: float, dt: float = 0.2, speed: float | None = 0.5) -> list:
    if speed is not None:
        st.write(t0, dt, {"gait_speed_m_s": speed})
    out = []
    t = t0
    while t < t1 - 1e-9:
        t += dt
        out += st.read(t, dt)
    return out


def quiet(pid: str = "lokomat_s1", **changes: float) -> SubjectParams:
    return dataclasses.replace(subject_params(pid), spasm_rate_per_min=0.0, **changes)


def test_is_a_station_with_the_documented_interface() -> None:
    st = make_lokomat_station("lokomat_s1", 0)
    assert isinstance(st, Station)
    spec = st.info.stream(ORTHOSIS_STREAM)
    assert spec.rate_hz == 5.0  # thesis 4.3.1
    assert {c.name for c in spec.channels} == set(ANGLE_CHANNELS + FORCE_CHANNELS)
    assert {a.name for a in st.info.actuators} == {
        "gait_speed_m_s",
        "target_work_rate_w",
        "estimate_work_rate_w",
        "estimate_visible",
    }
    with pytest.raises(RuntimeError):
        st.read(1.0, 0.2)
    with pytest.raises(ValueError):
        LokomatStation(quiet(), 0, sample_rate_hz=200.0)


def test_samples_at_stream_rate_with_jitter_and_few_dropouts() -> None:
    st = make_lokomat_station("lokomat_s1", 1)
    st.start(0.0)
    samples = walk(st, 0.0, 120.0, dt=0.1)
    n = len(samples)
    assert 0.98 * 600 <= n <= 600
    t = np.array([s.t_s for s in samples])
    assert np.all(np.diff(t) > 0)
    period_err = t - np.round(t / 0.2) * 0.2
    assert 0.0 < np.std(period_err) < 0.01
    st100 = make_lokomat_station("lokomat_s1", 1, sample_rate_hz=100.0)
    st100.start(0.0)
    assert 0.98 * 1000 <= len(walk(st100, 0.0, 10.0)) <= 1000


def test_deterministic_per_seed() -> None:
    a, b, c = (make_lokomat_station("lokomat_s2", s) for s in (5, 5, 6))
    for st in (a, b, c):
        st.start(0.0)
    sa, sb, sc = (walk(st, 0.0, 20.0) for st in (a, b, c))
    assert [s.values for s in sa] == [s.values for s in sb]
    assert [s.values for s in sa] != [s.values for s in sc]


def test_joint_ranges_are_the_thesis_ranges() -> None:
    st = LokomatStation(quiet(), 2, angle_noise_sd_rad=0.0, sample_rate_hz=50.0)
    st.start(0.0)
    samples = walk(st, 0.0, 30.0)[250:]
    th = np.array([s.values["left_hip_angle_rad"] for s in samples])
    tk = np.array([s.values["left_knee_angle_rad"] for s in samples])
    assert np.ptp(th) == pytest.approx(0.68, abs=0.03)  # thesis 4.3.5: 0.68 rad
    assert np.ptp(tk) == pytest.approx(1.07, abs=0.03)  # and 1.07 rad


def test_safe_stops_walking_and_blanks_display() -> None:
    st = make_lokomat_station("lokomat_s1", 3)
    st.start(0.0)
    walk(st, 0.0, 20.0)
    st.write(20.0, 0.2, {"target_work_rate_w": 10.0, "estimate_visible": 1.0})
    st.safe()
    st.safe()  # repeatable
    after = walk(st, 20.0, 30.0, speed=None)
    th = np.array([s.values["left_hip_angle_rad"] for s in after])
    assert th.std() < 0.01
    tr = st.truth()
    assert tr["gait_speed_m_s"] == 0.0 and tr["display"]["target_w"] == 0.0
    assert tr["active_work_rate_raw_w"] == 0.0  # no motion, no work


def test_rest_noise_within_device_check_limits() -> None:
    for pid in SUBJECTS:
        st = make_lokomat_station(pid, 12)
        st.start(0.0)
        rest = walk(st, 0.0, 60.0, speed=0.0)
        for c in st.info.stream(ORTHOSIS_STREAM).channels:
            x = np.array([s.values[c.name] for s in rest])
            assert c.low < x.min() and x.max() < c.high
            assert 0.0 < x.std() < c.noise_sd_max, (pid, c.name)


@pytest.mark.parametrize("kind", ["silent", "stuck", "out_of_range"])
def test_fault_injection(kind: str) -> None:
    st = make_lokomat_station("lokomat_s1", 4)
    st.start(0.0)
    walk(st, 0.0, 5.0)
    st.inject_fault(ORTHOSIS_STREAM, kind)
    faulty = walk(st, 5.0, 10.0)
    spec = st.info.stream(ORTHOSIS_STREAM)
    if kind == "silent":
        assert faulty == []
    elif kind == "stuck":
        assert len(faulty) > 20 and all(s.values == faulty[0].values for s in faulty)
    else:
        assert faulty and all(s.values[c.name] > c.high for s in faulty for c in spec.channels)
    st.clear_fault(ORTHOSIS_STREAM)
    healthy = walk(st, 10.0, 15.0)
    assert len(healthy) > 20 and healthy[0].values != healthy[-1].values
    assert all(c.low <= healthy[-1].values[c.name] <= c.high for c in spec.channels)
    with pytest.raises(ValueError):
        st.inject_fault(ORTHOSIS_STREAM, "melted")


def test_machine_passive_power_in_the_region_of_50_w() -> None:
    """Thesis 4.5: the passive power the Lokomat must provide "was found to be in the region of 50W"."""
    for pid in SUBJECTS:
        st = LokomatStation(quiet(pid), 5)
        st.start(0.0)
        walk(st, 0.0, 60.0)
        assert 30.0 < st.truth()["machine_power_w"] < 75.0, pid


def test_maximal_effort_gives_the_maximal_work_rate_and_fatigue_follows_cp_model() -> None:
    sp = quiet()
    st = LokomatStation(sp, 6)
    st.start(0.0)
    walk(st, 0.0, 20.0)
    st.write(20.0, 0.2, {"target_work_rate_w": 500.0})  # far above capacity: push maximally
    walk(st, 20.0, 30.0, speed=None)
    tr = st.truth()
    assert tr["effort"] > 0.9
    assert tr["active_work_rate_w"] == pytest.approx(sp.max_work_rate_w, rel=0.15)
    walk(st, 30.0, 150.0, speed=None)
    late = st.truth()
    # Pushing at what is available, P = CP + (Pmax - CP) W'/W'0 drains W' as dW'/dt = -(P - CP), so
    # available(t) = CP + (Pmax - CP) exp(-(Pmax - CP) t / W'0): hand-solved, about 129 s at maximum.
    cp = sp.critical_power_fraction * sp.max_work_rate_w
    w0 = sp.w_prime_s * sp.max_work_rate_w
    expected = cp + (sp.max_work_rate_w - cp) * np.exp(-(sp.max_work_rate_w - cp) * 129.0 / w0)
    assert late["available_work_rate_w"] == pytest.approx(expected, rel=0.06)
    assert late["active_work_rate_w"] == pytest.approx(expected, rel=0.12)


def test_subject_follows_a_target_with_their_own_sense_when_estimate_hidden() -> None:
    sp = quiet(perception_gain=0.8, effort_noise_sd=0.0)
    st = LokomatStation(sp, 7)
    st.start(0.0)
    walk(st, 0.0, 10.0)
    target = 0.4 * sp.max_work_rate_w
    st.show_target(target, estimate_visible=False)
    walk(st, 10.0, 100.0, speed=None)
    true_w = st.truth()["active_work_rate_w"]
    # the subject's sense reads 0.8 of the truth, so they settle near target / 0.8 (within the dead band)
    assert true_w == pytest.approx(target / 0.8, rel=0.1)


def test_seeing_the_estimate_in_the_final_passive_phase_makes_the_subject_push_against_it() -> None:
    """Thesis 4.5: with the (elevated) estimate visible after exercise, subjects resist the motion."""
    result = {}
    for visible in (True, False):
        st = LokomatStation(quiet(), 8)
        st.start(0.0)
        walk(st, 0.0, 10.0)
        st.show_target(15.0, estimate_visible=False)
        walk(st, 10.0, 70.0, speed=None)
        st.show_target(None, estimate_visible=visible, estimate_w=4.0)  # reading stays up
        walk(st, 70.0, 130.0, speed=None)
        tr = st.truth()
        result[visible] = (tr["resist"], tr["active_work_rate_w"])
    assert result[False][0] < 0.02 < result[True][0]
    assert result[True][1] > result[False][1] + 2.0


def test_spasticity_more_frequent_for_s3() -> None:
    frac = {}
    for pid in ("lokomat_s1", "lokomat_s3"):
        st = make_lokomat_station(pid, 9)
        st.start(0.0)
        on = 0
        t = 0.0
        st.write(0.0, 0.2, {"gait_speed_m_s": 0.5})
        while t < 600.0:
            t += 1.0
            st.read(t, 1.0)
            on += st.truth()["spasm_active"]
        frac[pid] = on / 600.0
    assert frac["lokomat_s3"] > 2 * frac["lokomat_s1"] > 0.0


def test_presets_registered_from_table_4_1() -> None:
    ids = {p.id for p in registry.all_presets()}
    assert {"lokomat_s1", "lokomat_s2", "lokomat_s3"} <= ids
    p = registry.get("lokomat_s3")
    assert p.protocols == ("max_effort", "set", "iet", "device_check") and p.station == "lokomat"
    st = p.make_station(11, {"body_mass_kg": 75.0})
    assert st.subject_params.body_mass_kg == 75.0 and st.subject_params.bws_kg == 35.0
    assert subject_params("lokomat_s2").body_mass_kg == 112.0  # Table 4.1
    assert subject_params("lokomat_s1").bws_kg == 40.0

"""The simulated NDT station: Station protocol, rates, noise, clipping, faults, safe state, determinism."""

from __future__ import annotations


import numpy as np
import pytest

from backend.domain.devices.base import Station
from sim_devices.ndt.recording import forces_from_samples, markers_from_samples
from sim_devices.ndt.station import LOAD_CELL_RESOLUTION_LB, NdtStation
from sim_devices.presets import get


def _run(st: NdtStation, t_end: float, rate: float = 200.0, t_start: float = 0.0, cmd=None):  # noqa: ANN001, ANN202
    out = []
    n0, n1 = int(round(t_start * rate)), int(round(t_end * rate))
    for k in range(n0 + 1, n1 + 1):
        t = k / rate
        out += st.read(t, 1 / rate)
        st.write(t, 1 / rate, cmd(t) if cmd else {})
    return out


@pytest.fixture(scope="module")
def rest_run():  # noqa: ANN201
    st = get("ndt_patient_1").make_station(1, {})
    st.start(0.0)
    return st, _run(st, 20.0)


def test_is_a_station_with_the_papers_streams() -> None:
    st = get("ndt_patient_1").make_station(0, {"paretic_side": "right"})
    assert isinstance(st, Station)
    assert st.walker.paretic == "right"  # the patient record wins
    assert st.info.stream("load_cells").rate_hz == 60.0 and st.info.stream("mocap").rate_hz == 100.0
    assert len(st.info.stream("mocap").channels) == 48  # 16 Helen Hayes markers x 3
    assert {a.name for a in st.info.actuators} == {"left_motor_rate_khz", "right_motor_rate_khz"}
    assert st.info.stream("load_cells").channels[2].name == "left_overload"
    assert st.info.stream("load_cells").channels[2].high == 0.0  # any clipping is out of range: alarm


def test_rates_noise_and_resolution(rest_run) -> None:  # noqa: ANN001
    st, samples = rest_run
    t, fl, fr = forces_from_samples(samples)
    assert len(t) == pytest.approx(20 * 60, rel=0.01)
    tm, markers = markers_from_samples(samples)
    assert len(tm) == pytest.approx(20 * 100, rel=0.01)
    assert np.all(np.diff(t) > 0) and np.all(np.diff(tm) > 0)
    # motors idle: the cells read tare offset + noise, quantised to 0.01 lb
    assert np.std(fl) == pytest.approx(0.02, rel=0.25)
    assert np.mean(fl) == pytest.approx(st.truth()["tare_offset_lb"]["left"], abs=0.02)
    assert np.allclose(np.round(fl / LOAD_CELL_RESOLUTION_LB) * LOAD_CELL_RESOLUTION_LB, fl, atol=1e-9)
    # marker noise: second differences of the (smooth) sacral markers are dominated by the noise, sd*sqrt(6)
    psi = markers["LPSI"]
    d2 = psi[2:] - 2 * psi[1:-1] + psi[:-2]
    d2 = d2[np.isfinite(d2).all(axis=1)]
    per_axis_sd = float(np.sqrt(np.mean(np.var(d2, axis=0)) / 6.0))
    assert per_axis_sd == pytest.approx(0.5 / np.sqrt(3), rel=0.25)
    # occasional gaps, but most frames seen
    gaps = np.mean([np.isnan(markers[m]).any(axis=1).mean() for m in markers])
    assert 0.0 < gaps < 0.05


def test_clipping_at_full_scale_is_visible() -> None:
    st = get("ndt_patient_1").make_station(2, {})
    st.start(0.0)
    samples = _run(st, 4.0, cmd=lambda t: {"left_motor_rate_khz": 10.0})  # ~52 lb demanded
    lc = [s for s in samples if s.stream == "load_cells" and s.t_s > 3.0]
    assert max(s.values["left_force_lb"] for s in lc) == 50.0
    assert all(s.values["left_overload"] == 1.0 for s in lc)
    assert all(s.values["right_overload"] == 0.0 for s in lc)
    assert st.truth()["clipped_samples"]["left"] > 0
    assert st.truth()["rope_force_lb"]["left"] > 50.0


def test_safe_releases_the_ropes() -> None:
    st = get("ndt_patient_1").make_station(3, {})
    st.start(0.0)
    _run(st, 3.0, cmd=lambda t: {"left_motor_rate_khz": 2.0, "right_motor_rate_khz": 2.0})
    assert st.truth()["rope_force_lb"]["left"] > 8.0
    st.safe()
    samples = _run(st, 3.1, t_start=3.0)
    f = [s.values["left_force_lb"] for s in samples if s.stream == "load_cells"]
    assert max(abs(x - st.tare_offset_lb["left"]) for x in f) < 0.1
    assert st.commands == {"left_motor_rate_khz": 0.0, "right_motor_rate_khz": 0.0}


@pytest.mark.parametrize("kind", ["silent", "stuck", "out_of_range"])
def test_fault_injection(kind: str) -> None:
    st = get("ndt_patient_2").make_station(4, {})
    st.start(0.0)
    _run(st, 2.0)
    st.inject_fault("load_cells", kind)
    samples = [s for s in _run(st, 3.0, t_start=2.0) if s.stream == "load_cells"]
    if kind == "silent":
        assert samples == []
    elif kind == "stuck":
        assert len(samples) > 50 and all(s.values == samples[0].values for s in samples)
    else:
        assert all(max(s.values.values()) >= 1e6 for s in samples)
    st.clear_fault("load_cells")
    assert len([s for s in _run(st, 3.5, t_start=3.0) if s.stream == "load_cells"]) > 25
    with pytest.raises(ValueError):
        st.inject_fault("mocap", "melted")


def test_seeded_plants_differ_and_runs_repeat() -> None:
    a, b = get("ndt_patient_1").make_station(10, {}), get("ndt_patient_1").make_station(11, {})
    assert a.plants["left"] != b.plants["left"] and a.plants["left"] != a.plants["right"]
    runs = []
    for _ in range(2):
        st = get("ndt_patient_1").make_station(10, {})
        st.start(0.0)
        runs.append(_run(st, 3.0))
    assert [(s.stream, s.t_s) for s in runs[0]] == [(s.stream, s.t_s) for s in runs[1]]
    assert runs[0][-1].values == runs[1][-1].values

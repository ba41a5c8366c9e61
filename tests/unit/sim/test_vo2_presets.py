"""Presets vo2_sa..vo2_se, the composite station, and the Lokomat hook."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, Station, StationInfo, StreamSpec
from sim_devices import presets as registry
from sim_devices.composite import CompositeStation
from sim_devices.vo2 import presets as vo2_presets
from sim_devices.vo2.gas_analyser import GasAnalyserStation
from sim_devices.vo2.subjects import SUBJECTS
from sim_devices.vo2.work_rate_follower import WorkRateFollowerStation


def test_five_presets_registered_from_table_5_1() -> None:
    ids = {p.id for p in registry.all_presets()}
    assert {"vo2_sa", "vo2_sb", "vo2_sc", "vo2_sd", "vo2_se"} <= ids
    p = registry.get("vo2_sd")
    assert p.protocols == ("vo2_identification", "vo2_control", "max_effort", "device_check", "iet")
    assert p.station == "lokomat_vo2"
    # Table 5.1: sex, mass, BWS, height
    table = {
        "vo2_sa": ("M", 72, 50, 173),
        "vo2_sb": ("M", 72, 50, 178),
        "vo2_sc": ("M", 98, 70, 182),
        "vo2_sd": ("F", 62, 45, 160),
        "vo2_se": ("M", 71, 50, 174),
    }
    for sid, (sex, mass, bws, height) in table.items():
        s = SUBJECTS[sid]
        assert (s.sex, s.body_mass_kg, s.bws_kg, s.height_cm) == (sex, mass, bws, height)
        # passive walking costs more when less weight is supported: 1.5 ml/min/kg + 4 ml/min per unsupported
        # kg
        assert s.kinetics.walking_vo2_ml_min == pytest.approx(1.5 * mass + 4.0 * (mass - bws))


def test_make_station_composes_orthosis_and_gas_analyser() -> None:
    st = registry.get("vo2_sa").make_station(21, {})
    assert isinstance(st, Station) and isinstance(st, CompositeStation)
    assert st.info.name == "lokomat_vo2"
    names = [s.name for s in st.info.streams]
    assert "breath" in names and "heart_rate" in names
    assert [p.info.name for p in st.parts][-1] == "gas_analyser"  # after the orthosis part it depends on


def test_closed_chain_target_to_vo2() -> None:
    """Rest, passive walking, then a held target: VO2 moves by gain x actual work rate (truth vs truth)."""
    st = vo2_presets.make_vo2_station("vo2_se", 22, {}, use_lokomat=False)
    dt = 0.5
    st.start(0.0)
    walk = []

    def run_to(t_end: float) -> None:
        t = st.part("gas_analyser")._t
        while t < t_end - 1e-9:
            t += dt
            st.read(t, dt)
            st.write(t, dt, {})

    run_to(300.0)
    rest = st.truth()["gas_analyser"]["vo2_model_ml_min"]
    st.set_walking(True)
    run_to(900.0)
    passive = st.truth()["gas_analyser"]["vo2_model_ml_min"]
    st.show_target(30.0, True)
    for _ in range(int(1200 / 10)):
        run_to(st.part("gas_analyser")._t + 10.0)
        walk.append(st.truth()["work_rate_follower"]["active_work_rate_w"])
    tr = st.truth()["gas_analyser"]
    assert passive - rest == pytest.approx(tr["vo2_passive_walking_ml_min"] - tr["vo2_rest_ml_min"], rel=0.02)
    actual_w = float(np.mean(walk[-30:]))
    assert actual_w == pytest.approx(30.0, rel=0.15)  # the subject follows the displayed target
    assert tr["vo2_model_ml_min"] - passive == pytest.approx(tr["vo2_gain_ml_min_per_w"] * actual_w, rel=0.05)


def test_seeded_presets_differ_between_seeds() -> None:
    a = vo2_presets.make_vo2_station("vo2_sa", 1, {}, use_lokomat=False).truth()["gas_analyser"]
    b = vo2_presets.make_vo2_station("vo2_sa", 1, {}, use_lokomat=False).truth()["gas_analyser"]
    c = vo2_presets.make_vo2_station("vo2_sa", 2, {}, use_lokomat=False).truth()["gas_analyser"]
    assert a["tau2_s"] == b["tau2_s"] and a["tau2_s"] != c["tau2_s"]
    d = vo2_presets.make_vo2_station("vo2_sa", 1, {"true_max_work_rate_w": 90.0}, use_lokomat=False)
    assert d.truth()["gas_analyser"]["max_work_rate_w"] == 90.0
    assert d.part("work_rate_follower").max_work_rate_w == 90.0


class _FakeOrthosis:
    """A station with one stream and one actuator, for the composite's dispatch."""

    def __init__(self) -> None:
        self.info = StationInfo(
            "fake_lokomat",
            "fake",
            (StreamSpec("angles", 5.0, (ChannelSpec("hip_rad", "rad", -2, 2),)),),
            (ActuatorSpec("treadmill_speed_m_s", "m/s", 0.0, 1.0),),
        )
        self.writes: list[dict] = []
        self.faults: list[tuple[str, str | None]] = []
        self.safed = 0

    def start(self, t_s: float) -> None:
        pass

    def read(self, t_s: float, period_s: float) -> list[Sample]:
        return [Sample("angles", t_s - 0.01, {"hip_rad": 0.1})]

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        self.writes.append(dict(commands))

    def safe(self) -> None:
        self.safed += 1
        raise RuntimeError("driver hiccup")  # the composite must still reach the other parts

    def stop(self) -> None:
        pass

    def inject_fault(self, stream: str, kind: str) -> None:
        self.faults.append((stream, kind))

    def show_target(self, target_w: float, estimate_visible: bool = True) -> str:
        return f"target {target_w}"

    def truth(self) -> dict:
        return {"active_work_rate_w": 0.0}


def test_composite_dispatch() -> None:
    fake = _FakeOrthosis()
    gas = GasAnalyserStation(SUBJECTS["vo2_sa"], 3)
    st = CompositeStation("combo", "combo", [fake, gas])
    assert [a.name for a in st.info.actuators] == ["treadmill_speed_m_s"]
    st.start(0.0)
    for i in range(1, 101):
        st.read(i * 0.1, 0.1)
        st.write(i * 0.1, 0.1, {"treadmill_speed_m_s": 0.5})
    assert fake.writes[-1] == {"treadmill_speed_m_s": 0.5}
    assert st.show_target(30.0) == "target 30.0"  # forwarded to the only part that has it
    st.inject_fault("angles", "stuck")
    assert fake.faults == [("angles", "stuck")]
    st.inject_fault("breath", "silent")
    assert gas.truth()["faults"] == {"breath": "silent"}
    assert set(st.truth()) == {"fake_lokomat", "gas_analyser"}
    with pytest.raises(RuntimeError):
        st.safe()
    assert fake.safed == 1


def test_real_lokomat_is_the_orthosis_part() -> None:
    classes = vo2_presets.lokomat_classes()
    assert classes is not None, "sim_devices.lokomat is part of this build: the VO2 presets must use it"
    st = vo2_presets.make_vo2_station("vo2_se", 4, {})
    lok = st.parts[0]
    assert isinstance(lok, classes[0])
    assert lok.subject_params.body_mass_kg == 71 and lok.subject_params.bws_kg == 50
    dt = 0.2
    st.start(0.0)
    gas_walk = []
    for i in range(1, int(240 / dt) + 1):
        t = i * dt
        cmd = {
            "gait_speed_m_s": 0.5 if t > 30 else 0.0,
            "target_work_rate_w": 40.0 if t > 120 else 0.0,
            "estimate_work_rate_w": st.truth()["lokomat"]["active_work_rate_w"],
            "estimate_visible": 1.0,
        }
        st.read(t, dt)
        st.write(t, dt, cmd)
        gas_walk.append(st.truth()["gas_analyser"]["walking"])
    tr = st.truth()
    # the gas analyser's subject walks when the orthosis walks, and metabolises its true active work rate
    assert gas_walk[int(20 / dt)] is False and gas_walk[-1] is True
    assert tr["gas_analyser"]["work_rate_w"] == pytest.approx(
        tr["lokomat"]["active_work_rate_w"], rel=0.05, abs=1.0
    )
    assert tr["lokomat"]["active_work_rate_w"] > 20.0


def test_without_lokomat_the_stand_in_is_used(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(vo2_presets, "LOKOMAT_MODULES", ("sim_devices.lokomat.no_such_module", "x.y"))
    assert vo2_presets.lokomat_classes() is None
    st = vo2_presets.make_vo2_station("vo2_sa", 5, {})
    assert isinstance(st.parts[0], WorkRateFollowerStation)
    # same actuators as the Lokomat station, so a protocol drives either the same way
    assert {a.name for a in st.info.actuators} == {
        "gait_speed_m_s",
        "target_work_rate_w",
        "estimate_work_rate_w",
        "estimate_visible",
    }


def test_composite_rejects_duplicates_and_unknown_commands() -> None:
    a = WorkRateFollowerStation(1, 80.0)
    b = WorkRateFollowerStation(2, 80.0)
    with pytest.raises(ValueError):
        CompositeStation("x", "x", [a, b])  # same part names
    fake = _FakeOrthosis()
    st = CompositeStation("x", "x", [fake, a])
    with pytest.raises(ValueError):
        st.write(0.0, 0.1, {"nope": 1.0})
    with pytest.raises(AttributeError):
        st.no_such_method  # noqa: B018
    with pytest.raises(AttributeError):
        st.show_target  # noqa: B018  (both parts have it: ambiguous)
    with pytest.raises(KeyError):
        st.inject_fault("no_stream", "silent")
    # read merges in time order
    st.start(0.0)
    samples = st.read(1.0, 1.0)
    assert [s.t_s for s in samples] == sorted(s.t_s for s in samples)
    assert {s.stream for s in samples} == {"angles", "work_rate"}


def test_follower_faults_and_safe() -> None:
    f = WorkRateFollowerStation(3, 80.0)
    f.start(0.0)
    f.set_walking(True)
    f.show_target(40.0)
    got = [s for i in range(1, 301) for s in f.read(i * 0.1, 0.1)]
    assert len(got) == pytest.approx(150, abs=3)  # 5 Hz
    assert got[-1].values["work_rate_w"] == pytest.approx(40.0 * f.gain, rel=0.2)
    f.inject_fault("work_rate", "silent")
    assert [s for i in range(301, 401) for s in f.read(i * 0.1, 0.1)] == []
    f.inject_fault("work_rate", None)
    f.safe()
    assert f.walking is False and f.target_w is None

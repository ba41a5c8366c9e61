"""The FTMS adapter as a station: control-point state machine, data to samples, faults and safe(), on a fake
BLE transport that plays the machine with the specification's frames."""

from __future__ import annotations

from typing import Any, Mapping

import pytest

from backend.domain.devices import station_config
from backend.domain.devices.base import DeviceError, Sample, StationInfo
from backend.domain.devices.registry import StationUnavailable
from backend.domain.devices.station_config import StationConfig, StreamBinding
from backend.drivers.ble.ftms import FtmsStation, make_ftms_station
from sim_devices.composite import CompositeStation
from sim_devices.vo2.gas_analyser import gas_analyser_streams
from sim_devices.vo2.work_rate_follower import WorkRateFollowerStation
from tests.unit.drivers.fakes import FakeBle, FakeClock, ftms_accept_all

_FOLLOWER = WorkRateFollowerStation(1, 100.0).info
#: the VO2 kind of the stand-in orthosis (work_rate stream, gait speed and work-rate target actuators)
VO2_KIND = StationInfo("lokomat_vo2", "orthosis + gas analyser", _FOLLOWER.streams + gas_analyser_streams(),
                       _FOLLOWER.actuators)
ERGO_KIND = StationInfo("ergo", "ergometer", _FOLLOWER.streams,
                        tuple(a for a in _FOLLOWER.actuators if a.name == "target_work_rate_w"))
TREADMILL_KIND = StationInfo("walk", "treadmill", (),
                             tuple(a for a in _FOLLOWER.actuators if a.name == "gait_speed_m_s"))


def cfg(machine: str = "indoor_bike", **options: Any) -> StationConfig:
    return StationConfig(name="Ergo 1", kind="ergo", driver="ftms", options={"machine": machine, **options})


def bike(respond: Any = ftms_accept_all, clock: FakeClock | None = None,
         kind: StationInfo = ERGO_KIND, machine: str = "indoor_bike") -> tuple[FtmsStation, FakeBle, FakeClock]:
    t = FakeBle(respond)
    c = clock or FakeClock()
    s = make_ftms_station(cfg(machine), kind, {}, transport=t, clock=c)
    assert isinstance(s, FtmsStation)
    s.start(0.0)
    return s, t, c


def test_start_requests_control_and_subscribes() -> None:
    s, t, _ = bike()
    assert t.cp_writes() == [bytes([0x00])]
    assert s.control.has_control
    assert {u[4:8] for u in t.subs} == {"2ad2", "2ada", "2ad9"}


def test_start_refused_control_is_a_device_error() -> None:
    def refuse(t: FakeBle, uuid: str, data: bytes) -> None:
        t.notify(0x2AD9, bytes((0x80, data[0], 0x05)))

    with pytest.raises(DeviceError, match="Request Control: Control Not Permitted"):
        bike(refuse)


def test_start_without_response_times_out() -> None:
    t = FakeBle(None)
    s = make_ftms_station(cfg(response_timeout_s=1.0), ERGO_KIND, {}, transport=t, clock=FakeClock(step=0.3))
    with pytest.raises(DeviceError, match="no response to Request Control within 1 s"):
        s.start(0.0)


def test_first_active_command_starts_then_sets_target_one_request_at_a_time() -> None:
    s, t, _ = bike()
    t.respond = None  # answer by hand from here on
    s.write(0.0, 0.2, {"target_work_rate_w": 0.0})
    assert t.cp_writes() == [b"\x00"], "a safe command does not start the machine"
    s.write(0.2, 0.2, {"target_work_rate_w": 100.0})
    assert t.cp_writes()[1:] == [b"\x07"], "Set Target Power waits for the Start response"
    s.write(0.4, 0.2, {"target_work_rate_w": 110.0})
    s.write(0.6, 0.2, {"target_work_rate_w": 120.0})
    t.notify(0x2AD9, bytes.fromhex("80 07 01"))
    s.read(0.6, 0.2)
    assert t.cp_writes()[2:] == [bytes.fromhex("05 78 00")], "the newest waiting target replaced the older"
    t.notify(0x2AD9, bytes.fromhex("80 05 01"))
    s.read(0.8, 0.2)
    s.write(0.8, 0.2, {"target_work_rate_w": 120.0})
    assert len(t.cp_writes()) == 3, "an unchanged target is not sent again"
    s.write(1.0, 0.2, {"target_work_rate_w": 0.0})
    assert t.cp_writes()[3] == bytes.fromhex("08 02"), "all commands safe while running: pause"


def test_treadmill_speed_in_km_h() -> None:
    s, t, _ = bike(kind=TREADMILL_KIND, machine="treadmill")
    s.write(0.0, 0.2, {"gait_speed_m_s": 0.5})
    s.read(0.0, 0.2)
    assert t.cp_writes()[1:] == [b"\x07", bytes.fromhex("02 b4 00")]  # 1.80 km/h = 180 x 0.01


def test_refusal_wrong_response_and_timeout_are_device_errors() -> None:
    s, t, c = bike()
    t.respond = None
    s.write(0.0, 0.2, {"target_work_rate_w": 50.0})
    t.notify(0x2AD9, bytes.fromhex("80 07 04"))
    with pytest.raises(DeviceError, match="refused Start or Resume: Operation Failed"):
        s.read(0.0, 0.2)

    s, t, c = bike()
    t.respond = None
    s.write(0.0, 0.2, {"target_work_rate_w": 50.0})
    t.notify(0x2AD9, bytes.fromhex("80 05 01"))
    with pytest.raises(DeviceError, match="while the outstanding request is Start or Resume"):
        s.read(0.0, 0.2)

    s, t, c = bike()
    t.respond = None
    s.write(0.0, 0.2, {"target_work_rate_w": 50.0})
    c.t += 6.0
    with pytest.raises(DeviceError, match="no response to Start or Resume within 5 s"):
        s.read(6.0, 0.2)


def test_safe_stops_at_once_and_overtaken_responses_are_no_fault() -> None:
    s, t, _ = bike()
    t.respond = None
    s.write(0.0, 0.2, {"target_work_rate_w": 80.0})  # Start outstanding, target waiting
    s.safe()
    assert t.cp_writes()[-1] == bytes.fromhex("08 01"), "Stop written at once, not queued"
    t.notify(0x2AD9, bytes.fromhex("80 07 04"))  # the overtaken Start's (failed) response
    t.notify(0x2AD9, bytes.fromhex("80 08 01"))
    assert s.read(0.2, 0.2) == []
    assert bytes.fromhex("05 50 00") not in t.cp_writes(), "the waiting target was dropped"
    s.safe()
    s.safe()  # repeatedly, without raising


def test_safe_never_raises() -> None:
    t = FakeBle(ftms_accept_all)
    s = make_ftms_station(cfg(), ERGO_KIND, {}, transport=t, clock=FakeClock())
    s.safe()  # before start: nothing to stop
    assert t.writes == []
    s.start(0.0)
    t.fail_writes = True
    s.safe()


def test_data_to_samples_silence_and_time_stamps() -> None:
    s, t, c = bike()
    assert s.read(5.0, 0.2) == [], "a silent machine gives no samples (the watchdog sees them absent)"
    t.notify(0x2AD2, bytes.fromhex("44 00 c4 09 b4 00 c8 00"))  # arrives at clock 100.0
    c.t += 0.3
    out = s.read(5.0, 0.2)
    assert out == [Sample("work_rate", pytest.approx(4.7),  # type: ignore[arg-type]  # approx compares equal
            {"work_rate_w": 200.0})]


def test_split_record_is_merged() -> None:
    s, t, _ = bike()
    t.notify(0x2AD2, bytes.fromhex("41 00 96 00"))  # More Data: power 150 W, no speed
    assert s.read(1.0, 0.2) == []
    t.notify(0x2AD2, bytes.fromhex("00 00 c4 09"))  # last part: speed
    out = s.read(1.2, 0.2)
    assert [x.values for x in out] == [{"work_rate_w": 150.0}]
    # a machine that never clears More Data: a repeated field closes the record
    t.notify(0x2AD2, bytes.fromhex("41 00 96 00"))
    t.notify(0x2AD2, bytes.fromhex("41 00 a0 00"))
    assert [x.values for x in s.read(1.4, 0.2)] == [{"work_rate_w": 150.0}]


def test_malformed_frame_keeps_the_good_samples_then_faults() -> None:
    s, t, _ = bike()
    t.notify(0x2AD2, bytes.fromhex("44 00 c4 09 b4 00 c8 00"))
    t.notify(0x2AD2, bytes.fromhex("44 00 c4"))
    assert len(s.read(1.0, 0.2)) == 1
    with pytest.raises(DeviceError, match="truncated"):
        s.read(1.2, 0.2)
    t.notify(0x2AD2, bytes.fromhex("00 20"))
    with pytest.raises(DeviceError, match="reserved flag bits"):
        s.read(1.4, 0.2)


@pytest.mark.parametrize("status, needle", [("03", "safety key"), ("02 01", "stopped by the user"),
                                            ("02 02", "paused by the user"), ("ff", "Control Permission Lost"),
                                            ("01", "Reset")])
def test_machine_stopped_or_control_lost_is_a_fault(status: str, needle: str) -> None:
    s, t, _ = bike()
    t.notify(0x2ADA, bytes.fromhex(status))
    with pytest.raises(DeviceError, match=needle):
        s.read(1.0, 0.2)


def test_reported_target_is_a_device_channel() -> None:
    t = FakeBle(ftms_accept_all)
    c = StationConfig(name="Ergo 1", kind="ergo", driver="ftms", options={"machine": "indoor_bike"},
                      streams=(StreamBinding(stream="work_rate", device_name="ftms", nominal_rate_hz=2.0,
                                             channels=({"channel": "work_rate_w", "device_channel": "target_power_w",
                                                        "device_unit": "W"},)),))
    s = make_ftms_station(c, ERGO_KIND, {}, transport=t, clock=FakeClock())
    assert s.info.stream("work_rate").rate_hz == 2.0, "the binding's nominal rate"
    s.start(0.0)
    t.notify(0x2ADA, bytes.fromhex("08 78 00"))
    t.notify(0x2AD2, bytes.fromhex("40 00 c4 09 c8 00"))
    assert [x.values for x in s.read(1.0, 0.2)] == [{"work_rate_w": 120.0}]


def test_served_streams_take_the_machines_rate_not_the_simulators() -> None:
    assert ERGO_KIND.stream("work_rate").rate_hz == 5.0
    s = make_ftms_station(cfg(), ERGO_KIND, {}, transport=FakeBle())
    assert s.info.stream("work_rate").rate_hz == 1.0, "FTMS data comes about once a second"
    s = make_ftms_station(cfg(rate_hz=4.0), ERGO_KIND, {}, transport=FakeBle())
    assert s.info.stream("work_rate").rate_hz == 4.0


def test_factory_needs_machine_and_binds_known_channels_only() -> None:
    with pytest.raises(StationUnavailable, match="options.machine"):
        make_ftms_station(StationConfig(name="E", kind="ergo", driver="ftms"), ERGO_KIND, {}, transport=FakeBle())
    bad = StationConfig(name="E", kind="ergo", driver="ftms", options={"machine": "indoor_bike"},
                        streams=(StreamBinding(stream="work_rate", device_name="ftms", channels=(
                            {"channel": "work_rate_w", "device_channel": "watts", "device_unit": "W"},)),))
    with pytest.raises(StationUnavailable, match="'watts'"):
        make_ftms_station(bad, ERGO_KIND, {}, transport=FakeBle())


class _Rest:
    def __init__(self, info: StationInfo) -> None:
        self.info = info
        self.calls: list[str] = []

    def start(self, t_s: float) -> None:
        self.calls.append("start")

    def read(self, t_s: float, period_s: float) -> list[Sample]:
        return []

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        self.calls.append(f"write {sorted(commands)}")

    def safe(self) -> None:
        self.calls.append("safe")

    def stop(self) -> None:
        self.calls.append("stop")


def test_the_rest_of_the_kind_goes_to_the_rest_driver(monkeypatch: pytest.MonkeyPatch) -> None:
    rests: list[_Rest] = []

    def factory(config: StationConfig, info: StationInfo, patient: Mapping[str, Any]) -> _Rest:
        assert config.driver == "fake_rest" and config.options == {"x": 1}
        rests.append(_Rest(info))
        return rests[-1]

    monkeypatch.setitem(station_config._DRIVERS, "fake_rest", factory)  # a test-only driver, removed after the test
    with pytest.raises(StationUnavailable, match=r"streams \['breath', 'heart_rate'\].*options.rest_driver"):
        make_ftms_station(cfg(), VO2_KIND, {}, transport=FakeBle(ftms_accept_all))
    st = make_ftms_station(cfg(rest_driver="fake_rest", rest_options={"x": 1}), VO2_KIND, {},
                           transport=FakeBle(ftms_accept_all), clock=FakeClock())
    assert isinstance(st, CompositeStation)
    assert sorted(s.name for s in st.info.streams) == sorted(s.name for s in VO2_KIND.streams)
    assert sorted(a.name for a in st.info.actuators) == sorted(a.name for a in VO2_KIND.actuators)
    assert [s.name for s in rests[0].info.streams] == ["breath", "heart_rate"]
    st.start(0.0)
    st.write(0.0, 0.2, {"target_work_rate_w": 0.0, "gait_speed_m_s": 0.0, "estimate_work_rate_w": 0.0,
                        "estimate_visible": 0.0})
    st.safe()
    assert rests[0].calls == ["start", "write ['estimate_visible', 'estimate_work_rate_w', 'gait_speed_m_s']",
                              "safe"]


def test_safe_from_another_thread_while_the_loop_runs() -> None:
    import threading

    s, t, _ = bike()
    errors: list[BaseException] = []
    stop = threading.Event()

    def hammer() -> None:
        try:
            while not stop.is_set():
                s.safe()
        except BaseException as exc:  # noqa: BLE001  collected for the assertion below
            errors.append(exc)

    th = threading.Thread(target=hammer)
    th.start()
    try:
        for k in range(300):
            s.write(0.02 * k, 0.02, {"target_work_rate_w": 50.0 + k % 7})
            s.read(0.02 * k, 0.02)
    finally:
        stop.set()
        th.join()
    assert errors == []
    s.safe()
    assert t.cp_writes()[-1] == bytes.fromhex("08 01")


def test_rest_driver_package_is_imported_when_not_registered(monkeypatch: pytest.MonkeyPatch) -> None:
    import backend.drivers.adapter_parts as parts

    imported: list[str] = []

    def fake_import(name: str) -> None:  # what importing a driver package does: it registers its factory
        imported.append(name)
        monkeypatch.setitem(station_config._DRIVERS, "fakerest", lambda c, info, p: _Rest(info))  # test-only

    monkeypatch.setattr(parts, "import_module", fake_import)
    st = make_ftms_station(cfg(rest_driver="fakerest"), VO2_KIND, {}, transport=FakeBle(), clock=FakeClock())
    assert imported == ["backend.drivers.fakerest"] and isinstance(st, CompositeStation)

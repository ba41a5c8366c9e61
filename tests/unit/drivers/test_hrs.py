"""The Heart Rate Service adapter: Heart Rate Measurement (0x2A37) frames built by hand from the specification's
field table, and the adapter feeding the ``heart_rate`` stream on a fake BLE transport."""

from __future__ import annotations

import pytest

from backend.domain.devices.base import DeviceError, Sample, StationInfo
from backend.domain.devices.station_config import StationConfig
from backend.drivers.ble.ftms_codec import FrameError
from backend.drivers.ble.hrs import HrsStation, make_hrs_station, parse_heart_rate_measurement
from sim_devices.vo2.gas_analyser import gas_analyser_streams
from tests.unit.drivers.fakes import FakeBle, FakeClock

HR_KIND = StationInfo("belt", "heart-rate belt", tuple(s for s in gas_analyser_streams() if s.name == "heart_rate"))


def h(s: str) -> bytes:
    return bytes.fromhex(s)


@pytest.mark.parametrize("frame, hr, contact, energy, rr", [
    ("00 48", 72, None, None, ()),                       # uint8, contact not supported
    ("01 8c 00", 140, None, None, ()),                   # uint16 format
    ("01 2c 01", 300, None, None, ()),                   # uint16 beyond a byte
    ("06 50", 80, True, None, ()),                       # contact supported (bit 2) and detected (bit 1)
    ("04 50", 80, False, None, ()),                      # supported, not detected
    ("02 50", 80, None, None, ()),                       # bit 1 without bit 2: not supported, ignored
    ("08 3c 10 27", 60, None, 10000, ()),                # energy expended 0x2710 kJ
    ("10 3c 00 04 00 02", 60, None, None, (1.0, 0.5)),   # RR 1024/1024 s and 512/1024 s
    ("1e 3c 34 12 00 04", 60, True, 0x1234, (1.0,)),     # contact, energy and RR
    ("1f 3c 00 34 12 cd 03", 60, True, 0x1234, (973 / 1024,)),
    ("e0 48", 72, None, None, ()),                       # reserved bits 5-7: ignored
])
def test_heart_rate_measurement_frames(frame: str, hr: int, contact: bool | None, energy: int | None,
                                       rr: tuple[float, ...]) -> None:
    m = parse_heart_rate_measurement(h(frame))
    assert (m.heart_rate_bpm, m.contact, m.energy_expended_kj) == (hr, contact, energy)
    assert m.rr_intervals_s == pytest.approx(rr)


@pytest.mark.parametrize("frame, needle", [
    ("", "empty"), ("01 3c", "uint16"), ("10 3c 00", "odd|positive even"), ("10 3c", "positive even"),
    ("08 3c 10", "Energy Expended"), ("00 3c 00", "left over"),
])
def test_malformed_measurements_are_refused(frame: str, needle: str) -> None:
    with pytest.raises(FrameError, match=needle):
        parse_heart_rate_measurement(h(frame))


def belt() -> tuple[HrsStation, FakeBle, FakeClock]:
    t, c = FakeBle(), FakeClock()
    s = make_hrs_station(StationConfig(name="Belt", kind="belt", driver="hrs"), HR_KIND, {}, transport=t, clock=c)
    assert isinstance(s, HrsStation)
    s.start(0.0)
    return s, t, c


def test_belt_feeds_the_heart_rate_stream() -> None:
    s, t, c = belt()
    assert [x.name for x in s.info.streams] == ["heart_rate"] and s.info.actuators == ()
    assert s.read(1.0, 0.2) == [], "a silent belt gives no samples"
    t.notify(0x2A37, h("16 48 00 04"))  # contact detected, 72 bpm, RR 1.0 s
    c.t += 0.1
    assert s.read(2.0, 0.2) == [Sample("heart_rate", pytest.approx(1.9),  # type: ignore[arg-type]  # approx compares equal
            {"hr_bpm": 72.0})]
    t.notify(0x2A37, h("14 48 00 02"))  # contact lost: a gap, not a heart rate
    assert s.read(3.0, 0.2)[0].values == {}
    assert list(s.rr_intervals_s) == pytest.approx([1.0, 0.5])
    s.safe()  # nothing to make safe, and it does not fail


def test_belt_malformed_frame_is_a_device_error() -> None:
    s, t, _ = belt()
    t.notify(0x2A37, h("00 48"))
    t.notify(0x2A37, h("10 48 00"))
    assert len(s.read(1.0, 0.2)) == 1, "the good sample before the bad frame is kept"
    with pytest.raises(DeviceError, match="RR-Interval"):
        s.read(1.2, 0.2)
    t.error = "BLE device disconnected"
    with pytest.raises(DeviceError, match="disconnected"):
        s.read(1.4, 0.2)

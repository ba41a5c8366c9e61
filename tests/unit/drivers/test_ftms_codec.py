"""FTMS framing against frames built by hand from the GATT Specification Supplement's field tables
(Treadmill Data 0x2ACD, Indoor Bike Data 0x2AD2, Control Point 0x2AD9, Fitness Machine Status 0x2ADA).

Every frame below is written out byte by byte (little-endian), not produced by the code under test."""

from __future__ import annotations

import math

import pytest

from backend.drivers.ble import ftms_codec as fc


def h(s: str) -> bytes:
    return bytes.fromhex(s)


def test_treadmill_speed_only_when_more_data_is_clear() -> None:
    f = fc.parse_data("treadmill", h("00 00 b0 04"))  # flags 0: Instantaneous Speed 1200 x 0.01 km/h
    assert f.values == {"speed_kmh": pytest.approx(12.0)} and not f.more_data


def test_treadmill_every_field() -> None:
    frame = h("fe 1f"            # flags: bits 1-12 set, bit 0 clear (speed present)
              "e8 03" "b6 03"    # speed 10.00, average 9.50 km/h
              "45 23 01"         # total distance 74565 m (uint24)
              "e7 ff" "1e 00"    # inclination -2.5 %, ramp angle 3.0 deg
              "7b 00" "2d 00"    # elevation gain +12.3 m, -4.5 m
              "37" "3c"          # pace 5.5, average pace 6.0 km/min
              "78 00" "58 02" "0a"  # energy 120 kcal, 600 kcal/h, 10 kcal/min
              "8c" "2d"          # heart rate 140, MET 4.5
              "58 02" "2c 01"    # elapsed 600 s, remaining 300 s
              "ec ff" "96 00")   # force on belt -20 N, power 150 W
    v = fc.parse_data("treadmill", frame).values
    assert v == pytest.approx({
        "speed_kmh": 10.0, "average_speed_kmh": 9.5, "total_distance_m": 74565, "inclination_pct": -2.5,
        "ramp_angle_deg": 3.0, "elevation_gain_positive_m": 12.3, "elevation_gain_negative_m": 4.5,
        "pace_km_min": 5.5, "average_pace_km_min": 6.0, "total_energy_kcal": 120, "energy_per_hour_kcal": 600,
        "energy_per_minute_kcal": 10, "heart_rate_bpm": 140, "metabolic_equivalent": 4.5, "elapsed_time_s": 600,
        "remaining_time_s": 300, "force_on_belt_n": -20, "power_w": 150})


def test_treadmill_energy_not_available_is_a_gap() -> None:
    v = fc.parse_data("treadmill", h("80 00 e8 03 ff ff ff ff ff")).values
    assert v["speed_kmh"] == pytest.approx(10.0)
    assert all(math.isnan(v[k]) for k in fc.ENERGY_CHANNELS)


def test_indoor_bike_typical_speed_cadence_power() -> None:
    # flags 0x0044: cadence (bit 2) and power (bit 6), speed present (bit 0 clear)
    v = fc.parse_data("indoor_bike", h("44 00 c4 09 b4 00 c8 00")).values
    assert v == pytest.approx({"speed_kmh": 25.0, "cadence_rpm": 90.0, "power_w": 200.0})


def test_indoor_bike_every_field() -> None:
    frame = h("fe 1f" "c4 09" "60 09" "b4 00" "ab 00" "e8 03 00" "fb ff" "c8 00" "b4 00"
              "32 00" "90 01" "07" "78" "3e" "b0 04" "00 00")
    v = fc.parse_data("indoor_bike", frame).values
    assert v == pytest.approx({
        "speed_kmh": 25.0, "average_speed_kmh": 24.0, "cadence_rpm": 90.0, "average_cadence_rpm": 85.5,
        "total_distance_m": 1000, "resistance_level": -5, "power_w": 200, "average_power_w": 180,
        "total_energy_kcal": 50, "energy_per_hour_kcal": 400, "energy_per_minute_kcal": 7, "heart_rate_bpm": 120,
        "metabolic_equivalent": 6.2, "elapsed_time_s": 1200, "remaining_time_s": 0})


def test_more_data_set_means_no_speed_and_a_record_to_continue() -> None:
    f = fc.parse_data("indoor_bike", h("41 00 38 ff"))  # bit 0 set: no speed; power -200 W (sint16)
    assert f.more_data and f.values == {"power_w": -200.0}


@pytest.mark.parametrize("frame, needle", [
    ("", "shorter than its 2-byte flags"),
    ("44", "shorter than its 2-byte flags"),
    ("44 00 c4 09 b4", "truncated"),           # cadence cut in half, no power
    ("00 00 e8 03 00", "left over"),           # one byte after the speed
    ("00 20 e8 03", "reserved flag bits"),     # bit 13: a field this table does not know
    ("04 00 e8 03 45 23", "truncated"),        # treadmill distance is uint24
])
def test_malformed_data_frames_are_refused_clearly(frame: str, needle: str) -> None:
    machine = "indoor_bike" if frame.startswith("44") else "treadmill"
    with pytest.raises(fc.FrameError, match=needle):
        fc.parse_data(machine, h(frame))


def test_control_point_requests() -> None:
    assert fc.encode_request(fc.REQUEST_CONTROL) == h("00")
    assert fc.encode_request(fc.START_OR_RESUME) == h("07")
    assert fc.encode_request(fc.STOP_OR_PAUSE, fc.STOP) == h("08 01")
    assert fc.encode_request(fc.STOP_OR_PAUSE, fc.PAUSE) == h("08 02")
    assert fc.encode_request(fc.SET_TARGET_SPEED, 5.0) == h("02 f4 01")        # 500 x 0.01 km/h
    assert fc.encode_request(fc.SET_TARGET_INCLINATION, -1.5) == h("03 f1 ff")  # -15 x 0.1 %
    assert fc.encode_request(fc.SET_TARGET_POWER, 150) == h("05 96 00")
    assert fc.encode_request(fc.SET_TARGET_RESISTANCE, 4.2) == h("04 2a")
    assert fc.encode_request(fc.SET_TARGET_HEART_RATE, 130) == h("06 82")
    with pytest.raises(ValueError):
        fc.encode_request(fc.SET_TARGET_SPEED, -1.0)
    with pytest.raises(ValueError):
        fc.encode_request(fc.SET_TARGET_POWER, math.nan)


def test_control_point_responses() -> None:
    ok = fc.parse_response(h("80 05 01"))
    assert ok.ok and ok.request_op == fc.SET_TARGET_POWER
    bad = fc.parse_response(h("80 02 03"))
    assert not bad.ok and bad.describe() == "Set Target Speed: Invalid Parameter"
    assert fc.parse_response(h("80 00 05")).describe() == "Request Control: Control Not Permitted"
    with pytest.raises(fc.FrameError, match="needs 3"):
        fc.parse_response(h("80 05"))
    with pytest.raises(fc.FrameError, match="not the response code"):
        fc.parse_response(h("81 05 01"))


def test_machine_status() -> None:
    assert fc.parse_status(h("05 f4 01")).value == pytest.approx(5.0)
    assert fc.parse_status(h("06 f1 ff")).value == pytest.approx(-1.5)
    assert fc.parse_status(h("08 96 00")).value == 150
    assert fc.parse_status(h("02 02")).value == fc.PAUSE
    assert fc.parse_status(h("03")).name == "Stopped by Safety Key"
    assert fc.parse_status(h("ff")).name == "Control Permission Lost"
    assert fc.parse_status(h("0a 10 00")).name == "status 0x0a"  # a target this adapter never sets: passed on
    for frame, needle in (("", "empty"), ("03 00", "needs none"), ("05 f4", "truncated"),
                          ("08 96 00 00", "left over"), ("20", "reserved op code")):
        with pytest.raises(fc.FrameError, match=needle):
            fc.parse_status(h(frame))

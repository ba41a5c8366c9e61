"""Byte framing of the Bluetooth Fitness Machine Service (FTMS 1.0, GATT Specification Supplement field tables).

Written here rather than taken from ``pyftms``: its releases 0.2.21-0.4.15 require Python 3.12, and 0.2.20, the
last that declares 3.11, imports ``typing.override`` (3.12+) and so does not import on the 3.11 this service runs
on; it also checks frame lengths with ``assert``, which gives no clear error (and none at all under ``python -O``).

All multi-byte fields are little-endian.  A *data* characteristic starts with a 16-bit flags field; each flag
bit says whether its field group is present, in the order of the table below, except bit 0 (*More Data*), which
is inverted: Instantaneous Speed is present when bit 0 is **0** (a record split over several notifications
carries it in its last one, the one with bit 0 clear).

Treadmill Data (0x2ACD), flag bit: fields (type, unit x resolution)

====  ==============================================================================================
0     Instantaneous Speed (uint16, 0.01 km/h) -- present when the bit is 0
1     Average Speed (uint16, 0.01 km/h)
2     Total Distance (uint24, 1 m)
3     Inclination (sint16, 0.1 %), Ramp Angle Setting (sint16, 0.1 deg)
4     Positive Elevation Gain (uint16, 0.1 m), Negative Elevation Gain (uint16, 0.1 m)
5     Instantaneous Pace (uint8, 0.1 km/min)
6     Average Pace (uint8, 0.1 km/min)
7     Total Energy (uint16, kcal), Energy Per Hour (uint16, kcal), Energy Per Minute (uint8, kcal)
8     Heart Rate (uint8, bpm)
9     Metabolic Equivalent (uint8, 0.1)
10    Elapsed Time (uint16, s)
11    Remaining Time (uint16, s)
12    Force on Belt (sint16, N), Power Output (sint16, W)
====  ==============================================================================================

Indoor Bike Data (0x2AD2)

====  ==============================================================================================
0     Instantaneous Speed (uint16, 0.01 km/h) -- present when the bit is 0
1     Average Speed (uint16, 0.01 km/h)
2     Instantaneous Cadence (uint16, 0.5 rpm)
3     Average Cadence (uint16, 0.5 rpm)
4     Total Distance (uint24, 1 m)
5     Resistance Level (sint16, 1)
6     Instantaneous Power (sint16, W)
7     Average Power (sint16, W)
8     Total Energy (uint16, kcal), Energy Per Hour (uint16, kcal), Energy Per Minute (uint8, kcal)
9     Heart Rate (uint8, bpm)
10    Metabolic Equivalent (uint8, 0.1)
11    Elapsed Time (uint16, s)
12    Remaining Time (uint16, s)
====  ==============================================================================================

Reserved flag bits (13-15) announce fields this table does not know, so the rest of the frame cannot be
read: such a frame is refused, like a truncated frame or one with bytes left over.  The energy fields' "data
not available" values (0xFFFF, 0xFF) become NaN (a gap).

Fitness Machine Control Point (0x2AD9): a request is an op code and its parameter; the server indicates a
response ``0x80, request op code, result code``.  Fitness Machine Status (0x2ADA): an op code and its
parameter (the values used here are listed in :data:`STATUS_NAMES`).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Mapping

from backend.domain.devices.base import DeviceError

TREADMILL_DATA = 0x2ACD
INDOOR_BIKE_DATA = 0x2AD2
CONTROL_POINT = 0x2AD9
MACHINE_STATUS = 0x2ADA
FEATURE = 0x2ACC

# -- control point op codes ---------------------------------------------------------------------------------
REQUEST_CONTROL = 0x00
RESET = 0x01
SET_TARGET_SPEED = 0x02
SET_TARGET_INCLINATION = 0x03
SET_TARGET_RESISTANCE = 0x04
SET_TARGET_POWER = 0x05
SET_TARGET_HEART_RATE = 0x06
START_OR_RESUME = 0x07
STOP_OR_PAUSE = 0x08
RESPONSE_CODE = 0x80
STOP = 0x01
PAUSE = 0x02

OP_NAMES: dict[int, str] = {
    REQUEST_CONTROL: "Request Control", RESET: "Reset", SET_TARGET_SPEED: "Set Target Speed",
    SET_TARGET_INCLINATION: "Set Target Inclination", SET_TARGET_RESISTANCE: "Set Target Resistance Level",
    SET_TARGET_POWER: "Set Target Power", SET_TARGET_HEART_RATE: "Set Target Heart Rate",
    START_OR_RESUME: "Start or Resume", STOP_OR_PAUSE: "Stop or Pause",
}
SUCCESS = 0x01
RESULT_NAMES: dict[int, str] = {
    0x01: "Success", 0x02: "Op Code not supported", 0x03: "Invalid Parameter", 0x04: "Operation Failed",
    0x05: "Control Not Permitted",
}

# -- machine status op codes ----------------------------------------------------------------------------------
STATUS_RESET = 0x01
STATUS_STOPPED_BY_USER = 0x02
STATUS_STOPPED_BY_SAFETY_KEY = 0x03
STATUS_STARTED_BY_USER = 0x04
STATUS_TARGET_SPEED = 0x05
STATUS_TARGET_INCLINE = 0x06
STATUS_TARGET_RESISTANCE = 0x07
STATUS_TARGET_POWER = 0x08
STATUS_TARGET_HEART_RATE = 0x09
STATUS_CONTROL_LOST = 0xFF
STATUS_NAMES: dict[int, str] = {
    STATUS_RESET: "Reset", STATUS_STOPPED_BY_USER: "Stopped or Paused by the User",
    STATUS_STOPPED_BY_SAFETY_KEY: "Stopped by Safety Key", STATUS_STARTED_BY_USER: "Started or Resumed by the User",
    STATUS_TARGET_SPEED: "Target Speed Changed", STATUS_TARGET_INCLINE: "Target Incline Changed",
    STATUS_TARGET_RESISTANCE: "Target Resistance Level Changed", STATUS_TARGET_POWER: "Target Power Changed",
    STATUS_TARGET_HEART_RATE: "Target Heart Rate Changed", STATUS_CONTROL_LOST: "Control Permission Lost",
}


class FrameError(DeviceError):
    """A frame that does not follow the specification (truncated, bytes left over, unknown flags)."""


_FMT = {"u8": ("<B", 1), "u16": ("<H", 2), "s16": ("<h", 2), "u24": (None, 3)}
_NOT_AVAILABLE = {"u8": 0xFF, "u16": 0xFFFF}

Field = tuple[str, str, float]  # device channel, type, resolution
#: (flag bit, its fields) in frame order; bit 0 is the inverted More Data bit
TREADMILL_LAYOUT: tuple[tuple[int, tuple[Field, ...]], ...] = (
    (0, (("speed_kmh", "u16", 0.01),)),
    (1, (("average_speed_kmh", "u16", 0.01),)),
    (2, (("total_distance_m", "u24", 1.0),)),
    (3, (("inclination_pct", "s16", 0.1), ("ramp_angle_deg", "s16", 0.1))),
    (4, (("elevation_gain_positive_m", "u16", 0.1), ("elevation_gain_negative_m", "u16", 0.1))),
    (5, (("pace_km_min", "u8", 0.1),)),
    (6, (("average_pace_km_min", "u8", 0.1),)),
    (7, (("total_energy_kcal", "u16", 1.0), ("energy_per_hour_kcal", "u16", 1.0),
         ("energy_per_minute_kcal", "u8", 1.0))),
    (8, (("heart_rate_bpm", "u8", 1.0),)),
    (9, (("metabolic_equivalent", "u8", 0.1),)),
    (10, (("elapsed_time_s", "u16", 1.0),)),
    (11, (("remaining_time_s", "u16", 1.0),)),
    (12, (("force_on_belt_n", "s16", 1.0), ("power_w", "s16", 1.0))),
)
INDOOR_BIKE_LAYOUT: tuple[tuple[int, tuple[Field, ...]], ...] = (
    (0, (("speed_kmh", "u16", 0.01),)),
    (1, (("average_speed_kmh", "u16", 0.01),)),
    (2, (("cadence_rpm", "u16", 0.5),)),
    (3, (("average_cadence_rpm", "u16", 0.5),)),
    (4, (("total_distance_m", "u24", 1.0),)),
    (5, (("resistance_level", "s16", 1.0),)),
    (6, (("power_w", "s16", 1.0),)),
    (7, (("average_power_w", "s16", 1.0),)),
    (8, (("total_energy_kcal", "u16", 1.0), ("energy_per_hour_kcal", "u16", 1.0),
         ("energy_per_minute_kcal", "u8", 1.0))),
    (9, (("heart_rate_bpm", "u8", 1.0),)),
    (10, (("metabolic_equivalent", "u8", 0.1),)),
    (11, (("elapsed_time_s", "u16", 1.0),)),
    (12, (("remaining_time_s", "u16", 1.0),)),
)
LAYOUTS = {"treadmill": (TREADMILL_DATA, TREADMILL_LAYOUT), "indoor_bike": (INDOOR_BIKE_DATA, INDOOR_BIKE_LAYOUT)}
KNOWN_FLAGS = (1 << 13) - 1
ENERGY_CHANNELS = ("total_energy_kcal", "energy_per_hour_kcal", "energy_per_minute_kcal")


def layout_channels(machine: str) -> frozenset[str]:
    """Every device channel label a machine's data characteristic can carry."""
    return frozenset(name for _bit, fields in LAYOUTS[machine][1] for name, _t, _r in fields)


@dataclass(frozen=True)
class DataFrame:
    """One parsed data notification: its flags, whether more of the record follows, and its fields."""

    flags: int
    more_data: bool
    values: Mapping[str, float]


def _take(data: bytes, pos: int, kind: str, what: str) -> tuple[int, int]:
    fmt, size = _FMT[kind]
    if pos + size > len(data):
        raise FrameError(f"{what}: frame of {len(data)} bytes is truncated (needs {pos + size} for its flags "
                         f"0x{int.from_bytes(data[:2], 'little'):04x})")
    if fmt is None:
        return int.from_bytes(data[pos:pos + 3], "little"), pos + 3
    return struct.unpack_from(fmt, data, pos)[0], pos + size


def parse_data(machine: str, data: bytes) -> DataFrame:
    """Parse a Treadmill Data or Indoor Bike Data notification (``machine``: ``treadmill`` / ``indoor_bike``)."""
    uuid, layout = LAYOUTS[machine]
    what = f"FTMS {machine} data (0x{uuid:04X})"
    if len(data) < 2:
        raise FrameError(f"{what}: {len(data)} byte(s), shorter than its 2-byte flags")
    flags = int.from_bytes(data[:2], "little")
    if flags & ~KNOWN_FLAGS:
        raise FrameError(f"{what}: reserved flag bits set (flags 0x{flags:04x}): its fields cannot be read")
    pos = 2
    values: dict[str, float] = {}
    for bit, fields in layout:
        present = not flags & 1 if bit == 0 else bool(flags >> bit & 1)
        if not present:
            continue
        for name, kind, res in fields:
            raw, pos = _take(data, pos, kind, what)
            if name in ENERGY_CHANNELS and raw == _NOT_AVAILABLE[kind]:
                values[name] = math.nan
            else:
                values[name] = raw * res
    if pos != len(data):
        raise FrameError(f"{what}: {len(data) - pos} byte(s) left over after the fields of flags 0x{flags:04x}")
    return DataFrame(flags, bool(flags & 1), values)


# -- control point ----------------------------------------------------------------------------------------------
def encode_request(op: int, value: float | None = None) -> bytes:
    """A control-point request; ``value`` in the request's unit (km/h, %, W, bpm; Stop or Pause: 1 or 2).

    The value is rounded to the field's resolution and must fit its type (``ValueError`` otherwise: the
    adapter clamps before it encodes)."""
    if op in (REQUEST_CONTROL, RESET, START_OR_RESUME):
        return bytes((op,))
    if value is None or not math.isfinite(value):
        raise ValueError(f"{OP_NAMES.get(op, hex(op))} needs a finite value")
    if op == SET_TARGET_SPEED:
        return bytes((op,)) + struct.pack("<H", _fit(round(value / 0.01), 0, 0xFFFF, op))
    if op == SET_TARGET_INCLINATION:
        return bytes((op,)) + struct.pack("<h", _fit(round(value / 0.1), -0x8000, 0x7FFF, op))
    if op == SET_TARGET_RESISTANCE:
        return bytes((op,)) + struct.pack("<B", _fit(round(value / 0.1), 0, 0xFF, op))
    if op == SET_TARGET_POWER:
        return bytes((op,)) + struct.pack("<h", _fit(round(value), -0x8000, 0x7FFF, op))
    if op == SET_TARGET_HEART_RATE:
        return bytes((op,)) + struct.pack("<B", _fit(round(value), 0, 0xFF, op))
    if op == STOP_OR_PAUSE:
        return bytes((op, _fit(int(value), STOP, PAUSE, op)))
    raise ValueError(f"control point op code 0x{op:02x} is not implemented")


def _fit(raw: int, lo: int, hi: int, op: int) -> int:
    if not lo <= raw <= hi:
        raise ValueError(f"{OP_NAMES.get(op, hex(op))}: {raw} does not fit [{lo}, {hi}]")
    return raw


@dataclass(frozen=True)
class Response:
    """A control-point indication: the request op code it answers and the result code."""

    request_op: int
    result: int

    @property
    def ok(self) -> bool:
        return self.result == SUCCESS

    def describe(self) -> str:
        return (f"{OP_NAMES.get(self.request_op, f'op 0x{self.request_op:02x}')}: "
                f"{RESULT_NAMES.get(self.result, f'result 0x{self.result:02x}')}")


def parse_response(data: bytes) -> Response:
    """Parse a control-point indication ``0x80, request op code, result code[, response parameter]``."""
    if len(data) < 3:
        raise FrameError(f"FTMS control point (0x2AD9): indication of {len(data)} byte(s) (needs 3: 0x80, op, "
                         "result)")
    if data[0] != RESPONSE_CODE:
        raise FrameError(f"FTMS control point (0x2AD9): indication starts with 0x{data[0]:02x}, not the response "
                         "code 0x80")
    return Response(data[1], data[2])


@dataclass(frozen=True)
class Status:
    """A Fitness Machine Status notification: op code, its name and its parameter (None if it has none)."""

    op: int
    name: str
    value: float | None = None


_STATUS_PARAM: dict[int, Field] = {
    STATUS_STOPPED_BY_USER: ("stop_or_pause", "u8", 1.0),
    STATUS_TARGET_SPEED: ("target_speed_kmh", "u16", 0.01),
    STATUS_TARGET_INCLINE: ("target_inclination_pct", "s16", 0.1),
    STATUS_TARGET_RESISTANCE: ("target_resistance", "u8", 0.1),
    STATUS_TARGET_POWER: ("target_power_w", "s16", 1.0),
    STATUS_TARGET_HEART_RATE: ("target_heart_rate_bpm", "u8", 1.0),
}
_STATUS_BARE = (STATUS_RESET, STATUS_STOPPED_BY_SAFETY_KEY, STATUS_STARTED_BY_USER, STATUS_CONTROL_LOST)


def parse_status(data: bytes) -> Status:
    """Parse a Fitness Machine Status notification (the op codes of :data:`STATUS_NAMES` are checked for their
    length; the other op codes of the specification, targets this adapter never sets, are returned unparsed)."""
    what = "FTMS machine status (0x2ADA)"
    if not data:
        raise FrameError(f"{what}: empty notification")
    op = data[0]
    if op in _STATUS_BARE:
        if len(data) != 1:
            raise FrameError(f"{what}: {STATUS_NAMES[op]} has {len(data) - 1} parameter byte(s), needs none")
        return Status(op, STATUS_NAMES[op])
    if op in _STATUS_PARAM:
        _name, kind, res = _STATUS_PARAM[op]
        raw, pos = _take(data, 1, kind, what)
        if pos != len(data):
            raise FrameError(f"{what}: {STATUS_NAMES[op]} has {len(data) - pos} byte(s) left over")
        return Status(op, STATUS_NAMES[op], raw * res)
    if op == 0x00 or 0x15 <= op <= 0xFE:
        raise FrameError(f"{what}: reserved op code 0x{op:02x}")
    return Status(op, f"status 0x{op:02x}")


STATUS_TARGET_CHANNEL = {op: f[0] for op, f in _STATUS_PARAM.items() if op != STATUS_STOPPED_BY_USER}

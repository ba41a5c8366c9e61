"""The Heart Rate Service adapter: a Bluetooth chest belt as the ``heart_rate`` stream of a station.

Heart Rate Measurement (0x2A37, Heart Rate Service 1.0 and the GATT Specification Supplement), little-endian:

=========  ================================================================================================
flags      uint8: bit 0 Heart Rate Value Format (0: uint8, 1: uint16); bits 1-2 Sensor Contact Status
           (bit 2: the feature is supported, bit 1: contact detected); bit 3 Energy Expended present;
           bit 4 RR-Interval present; bits 5-7 reserved (ignored, as the specification asks)
value      uint8 or uint16, beats per minute
energy     uint16, kJ (accumulated since the last reset), when bit 3 is set
RR         uint16 each, units of 1/1024 s, as many as fill the rest of the frame, when bit 4 is set
=========  ================================================================================================

Device channels (for the station's bindings, ``device_name`` ``hrs``): ``heart_rate_bpm``, ``sensor_contact``
(1/0, absent when the belt does not report contact), ``energy_expended_kj``, ``rr_interval_ms`` (the last RR
interval of the notification).  By default the kind channel ``hr_bpm`` (stream ``heart_rate`` of
``lokomat_vo2``) takes ``heart_rate_bpm``.  A belt that supports contact detection and reports no contact
gives a sample with the heart rate left out (a gap: its value is not a heart rate), as does a value of 0.
Every RR interval is also kept in :attr:`HrsStation.rr_intervals_s` (for heart-rate variability).

A frame shorter than its flags announce, an RR field of odd length or an empty RR field is refused with a
``DeviceError``.  A silent belt gives no samples (the runner's watchdog sees the stream absent).  A belt has no
actuator: ``safe`` has nothing to do.
"""

from __future__ import annotations

import queue
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from backend.domain.devices.base import DeviceError, Sample, StationInfo
from backend.domain.devices.station_config import StationConfig
from backend.drivers.adapter_parts import (
    AdapterPart,
    ArrivalClock,
    ChannelMap,
    compose_with_rest,
    device_label,
    map_values,
    part_info,
    resolve_streams,
)
from backend.drivers.ble.ftms_codec import FrameError
from backend.drivers.ble.transport import BleakTransport, BleTransport, uuid16

DRIVER = "hrs"
HEART_RATE_MEASUREMENT = 0x2A37
RR_UNIT_S = 1.0 / 1024.0
DEVICE_CHANNELS = frozenset({"heart_rate_bpm", "sensor_contact", "energy_expended_kj", "rr_interval_ms"})
DEFAULT_STREAMS = {"hr_bpm": ChannelMap("hr_bpm", "heart_rate_bpm")}


@dataclass(frozen=True)
class HeartRateMeasurement:
    """One parsed notification; ``contact`` is None when the belt does not support contact detection."""

    heart_rate_bpm: int
    contact: bool | None
    energy_expended_kj: int | None
    rr_intervals_s: tuple[float, ...]

    def device_values(self) -> dict[str, float]:
        out: dict[str, float] = {}
        if self.contact is not False and self.heart_rate_bpm > 0:
            out["heart_rate_bpm"] = float(self.heart_rate_bpm)
        if self.contact is not None:
            out["sensor_contact"] = 1.0 if self.contact else 0.0
        if self.energy_expended_kj is not None:
            out["energy_expended_kj"] = float(self.energy_expended_kj)
        if self.rr_intervals_s:
            out["rr_interval_ms"] = 1000.0 * self.rr_intervals_s[-1]
        return out


def parse_heart_rate_measurement(data: bytes) -> HeartRateMeasurement:
    """Parse a Heart Rate Measurement notification (table of the module docstring)."""
    what = "Heart Rate Measurement (0x2A37)"
    if not data:
        raise FrameError(f"{what}: empty notification")
    flags = data[0]
    pos = 1
    wide = bool(flags & 0x01)
    need = pos + (2 if wide else 1)
    if len(data) < need:
        raise FrameError(f"{what}: {len(data)} byte(s), flags 0x{flags:02x} announce a "
                         f"{'uint16' if wide else 'uint8'} heart rate")
    hr = int.from_bytes(data[pos:need], "little")
    pos = need
    contact = bool(flags & 0x02) if flags & 0x04 else None
    energy = None
    if flags & 0x08:
        if len(data) < pos + 2:
            raise FrameError(f"{what}: flags 0x{flags:02x} announce Energy Expended, the frame ends first")
        energy = int.from_bytes(data[pos:pos + 2], "little")
        pos += 2
    rr: tuple[float, ...] = ()
    if flags & 0x10:
        rest = len(data) - pos
        if rest < 2 or rest % 2:
            raise FrameError(f"{what}: RR-Interval field of {rest} byte(s) (needs a positive even count)")
        rr = tuple(int.from_bytes(data[i:i + 2], "little") * RR_UNIT_S for i in range(pos, len(data), 2))
        pos = len(data)
    if pos != len(data):
        raise FrameError(f"{what}: {len(data) - pos} byte(s) left over after the fields of flags 0x{flags:02x}")
    return HeartRateMeasurement(hr, contact, energy, rr)


class HrsStation(AdapterPart):
    """(Part of) a station on a Heart Rate Service belt (module docstring)."""

    def __init__(self, info: StationInfo, transport: BleTransport, streams: Mapping[str, Sequence[ChannelMap]], *,
                 connect_timeout_s: float = 10.0, clock: Callable[[], float] | None = None,
                 keep_rr: int = 20_000) -> None:
        super().__init__(info)
        self.transport = transport
        self.streams = {k: tuple(v) for k, v in streams.items()}
        self.connect_timeout_s = connect_timeout_s
        self.arrival = ArrivalClock(clock) if clock is not None else ArrivalClock()
        self._frames: queue.SimpleQueue[tuple[float, bytes]] = queue.SimpleQueue()
        #: every RR interval received (s), newest last (bounded)
        self.rr_intervals_s: deque[float] = deque(maxlen=keep_rr)

    def _on_frame(self, data: bytes) -> None:
        self._frames.put((self.arrival.now(), data))

    def start(self, t_s: float) -> None:
        self.transport.connect(self.connect_timeout_s)
        self.transport.subscribe(uuid16(HEART_RATE_MEASUREMENT), self._on_frame)
        self.arrival.reset()

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        self._raise_pending()
        now = self.arrival.now()
        out: list[Sample] = []
        error: DeviceError | None = None
        try:
            self.transport.check()
        except DeviceError as exc:
            error = exc
        while True:
            try:
                arrival, data = self._frames.get_nowait()
            except queue.Empty:
                break
            try:
                m = parse_heart_rate_measurement(data)
            except FrameError as exc:
                error = error or exc
                continue
            self.rr_intervals_s.extend(m.rr_intervals_s)
            device = m.device_values()
            for stream, maps in self.streams.items():
                out.append(Sample(stream, self.arrival.session_time(stream, arrival, t_s, now),
                                  map_values(maps, device)))
        return self._finish_read(out, error)

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        return None

    def safe(self) -> None:
        return None  # a belt has no actuator

    def stop(self) -> None:
        self.transport.disconnect()


def make_hrs_station(config: StationConfig, kind_info: StationInfo, patient: Mapping[str, Any], *,
                     transport: BleTransport | None = None, clock: Callable[[], float] | None = None) -> Any:
    """The ``hrs`` driver's factory: ``options.address``, optional ``adapter``, ``connect_timeout_s``,
    ``device_name``, ``rest_driver``, ``rest_options``."""
    opts = config.options
    label = device_label(config, DRIVER)
    streams = resolve_streams(config, kind_info, label, DEFAULT_STREAMS, DEVICE_CHANNELS)
    if transport is None:
        address = opts.get("address")
        if not address:
            from backend.domain.devices.registry import StationUnavailable

            raise StationUnavailable(f"station {config.name!r}: the hrs driver needs options.address")
        transport = BleakTransport(str(address), adapter=opts.get("adapter"))
    part = HrsStation(part_info(kind_info, DRIVER, tuple(streams), (), config), transport, streams,
                      connect_timeout_s=float(opts.get("connect_timeout_s", 10.0)), clock=clock)
    return compose_with_rest(config, kind_info, patient, part, DRIVER)

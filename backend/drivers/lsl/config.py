"""How a :class:`StationConfig` with ``driver: lsl`` maps onto LSL streams, and the driver's options.

Defaults when a station configures no bindings (``docs/device_apps.md`` states them for device apps):

* data stream ``S`` of kind ``K``: LSL name ``S``, type ``K``, source id ``<station source_id or name>``; its
  channels are labelled with the kind's channel names and carry the kind's units (``desc/channels/channel``);
* the device app's status stream: name ``status``, type ``K``, same source id (:data:`STATUS_CHANNELS`);
* the host's command stream: name ``commands``, type ``K``, source id ``<source id>/host``, channels ``seq``,
  ``safe`` and the kind's actuators (:data:`COMMAND_HEAD`).

A :class:`StreamBinding` overrides the name, type, source id, rate and per-channel labels, units and a linear
conversion; an :class:`ActuatorBinding` the command stream, channel, unit and scale of one actuator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from pydantic import BaseModel, ConfigDict, Field

from backend.domain.devices.base import StationInfo, StreamSpec
from backend.domain.devices.station_config import StationConfig

#: channels of the device app's status stream (each sample is also its heartbeat)
STATUS_CHANNELS = ("heartbeat_seq", "last_command_seq", "safe", "command_age_ms")
STATUS_RATE_HZ = 20.0
STATUS_STREAM = "status"
COMMAND_STREAM = "commands"
#: the first channels of every command sample: its sequence number and 1 when it is the safe state
COMMAND_HEAD = ("seq", "safe")


class LslOptions(BaseModel):
    """``StationConfig.options`` of the LSL driver (all in wall-clock milliseconds unless said otherwise)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    heartbeat_ms: float = Field(50.0, gt=0.0, le=1000.0,
                                description="the host sends its commands at least this often (the heartbeat)")
    device_timeout_ms: float = Field(250.0, gt=0.0, le=5000.0,
                                     description="the host faults when the device's status stream is silent longer; "
                                                 "the device goes safe when the host's heartbeat stops this long")
    resolve_timeout_s: float = Field(3.0, gt=0.0, le=60.0, description="how long to look for each stream")
    transport_ms: float = Field(10.0, ge=0.0, le=1000.0,
                                description="delivery allowance added to every data stream's watchdog (its periods, "
                                            "judged on the device's time stamps: watchdog.py), and the lateness of "
                                            "a read that counts as a host stall: a sample's delay from its stamp "
                                            "to the inlet on a healthy host (measured max 8.5-9 ms here, "
                                            "bench/bench_lsl_latency.py, bench/bench_lsl_detection.py)")
    max_clock_error_ms: float = Field(250.0, gt=0.0, le=10_000.0,
                                      description="a sample whose corrected time stamp is further than this from its "
                                                  "arrival is a device clock fault (a jump)")
    rate_window_s: float = Field(2.0, gt=0.0, le=60.0, description="window of the measured rate")
    rate_fault_fraction: float = Field(0.1, gt=0.0, le=1.0,
                                       description="a clocked stream whose measured rate leaves nominal x (1 +- this) "
                                                   "over a full window faults the session")
    require_status: bool = Field(True, description="the device app must publish its status stream (heartbeat)")
    #: test and benchmark use only: session seconds per wall second on both sides (the emulator's --time-scale)
    time_scale: float = Field(1.0, ge=1.0, le=100.0)


@dataclass(frozen=True)
class ChannelMap:
    """One kind channel read from device column ``index``: ``value = scale * device + offset``."""

    channel: str
    device_label: str
    unit: str
    index: int = -1
    scale: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class StreamMap:
    """One kind stream and how to find and read its LSL stream."""

    spec: StreamSpec
    name: str
    type: str
    source_id: str
    rate_hz: float
    channels: tuple[ChannelMap, ...]

    def predicate(self) -> str:
        """The XPath predicate that resolves it by name, type and source id (empty fields: any)."""
        parts = [f"name='{_xq(self.name)}'"]
        if self.type:
            parts.append(f"type='{_xq(self.type)}'")
        if self.source_id:
            parts.append(f"source_id='{_xq(self.source_id)}'")
        return " and ".join(parts)

    @property
    def label(self) -> str:
        return f"{self.name!r} (type {self.type!r}, source id {self.source_id!r})"


@dataclass(frozen=True)
class CommandMap:
    """One host command stream: its LSL identity and its actuators' columns after :data:`COMMAND_HEAD`."""

    name: str
    type: str
    source_id: str
    actuators: tuple[tuple[str, str, str, float], ...]  # (actuator, device channel, device unit, scale)


def _xq(s: str) -> str:
    if "'" in s:
        raise ValueError(f"an LSL name, type or source id may not contain a quote: {s!r}")
    return s


def options_of(config: StationConfig) -> LslOptions:
    return LslOptions.model_validate(dict(config.options))


def source_of(config: StationConfig) -> str:
    return config.source_id or config.name


def stream_maps(config: StationConfig, info: StationInfo) -> tuple[StreamMap, ...]:
    """Every kind stream with its LSL identity and channel map (bindings, else the defaults above)."""
    bindings = {b.stream: b for b in config.streams}
    src = source_of(config)
    out = []
    for spec in info.streams:
        b = bindings.get(spec.name)
        by_kind = {c.channel: c for c in b.channels} if b is not None else {}
        chans = []
        for c in spec.channels:
            cb = by_kind.get(c.name)
            if cb is None:
                chans.append(ChannelMap(c.name, c.name, c.unit))
            else:
                chans.append(ChannelMap(c.name, cb.device_channel, cb.device_unit, -1, cb.scale, cb.offset))
        if b is None:
            out.append(StreamMap(spec, spec.name, info.name, src, spec.rate_hz, tuple(chans)))
        else:
            out.append(StreamMap(spec, b.device_name, b.device_type, b.source_id or src,
                                 b.nominal_rate_hz or spec.rate_hz, tuple(chans)))
    return tuple(out)


def status_map(config: StationConfig, info: StationInfo) -> StreamMap:
    from backend.domain.devices.base import ChannelSpec

    spec = StreamSpec(STATUS_STREAM, STATUS_RATE_HZ,
                      tuple(ChannelSpec(c, "", -1e300, 1e300, role="status") for c in STATUS_CHANNELS))
    return StreamMap(spec, STATUS_STREAM, info.name, source_of(config), STATUS_RATE_HZ,
                     tuple(ChannelMap(c, c, "") for c in STATUS_CHANNELS))


def command_maps(config: StationConfig, info: StationInfo) -> tuple[CommandMap, ...]:
    """The host's command streams: one per ``device_name`` of the actuator bindings (default: one ``commands``
    stream with every actuator, in the kind's order)."""
    bound = {a.actuator: a for a in config.actuators}
    groups: dict[str, list[tuple[str, str, str, float]]] = {}
    for a in info.actuators:
        b = bound.get(a.name)
        if b is None:
            groups.setdefault(COMMAND_STREAM, []).append((a.name, a.name, a.unit, 1.0))
        else:
            groups.setdefault(b.device_name, []).append((a.name, b.device_channel, b.device_unit, b.scale))
    if not groups:
        groups[COMMAND_STREAM] = []  # no actuators: the stream still carries the heartbeat
    src = source_of(config) + "/host"
    return tuple(CommandMap(name, info.name, src, tuple(acts)) for name, acts in groups.items())


def emulator_config(kind: str, name: str, options: Mapping[str, Any] | None = None) -> StationConfig:
    """The station configuration that matches ``rehabloop device-emulator KIND --name NAME`` (default bindings)."""
    return StationConfig(name=name, kind=kind, driver="lsl", source_id=name, options=dict(options or {}))

"""The session's document stream (after Bluesky's event-model): start, channels, chunks, events, state, live, stop.

Storage, the live hub and tests are only subscribers: a subscriber is any callable taking one document.  It
is called on the control thread, so it must not block (the recorder just enqueues; the live hub keeps the newest
frame).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Union

from backend.domain.devices.base import ChannelSpec, StreamSpec


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """The descriptor of one recorded channel: what a viewer needs to know about it without reading its name.

    ``stream``/``name`` make its key ``"stream.name"`` (the key of ``values`` and ``series`` in live frames);
    ``unit``, ``side``, ``role``, ``part`` and ``axis`` are the producer's :class:`ChannelSpec` fields;
    ``rate_hz`` the stream's nominal rate and ``column`` the channel's column in the stream's chunks.
    """

    stream: str
    name: str
    unit: str
    rate_hz: float
    column: int
    side: str | None = None
    role: str = "measured"
    part: str | None = None
    axis: str | None = None

    @classmethod
    def of(cls, stream: StreamSpec, channel: ChannelSpec, column: int) -> "ChannelInfo":
        """The descriptor of ``channel`` of ``stream`` (the producer's spec, as declared)."""
        return cls(stream.name, channel.name, channel.unit, stream.rate_hz, column, channel.side,
                   channel.role, channel.part, channel.axis)

    @property
    def key(self) -> str:
        return f"{self.stream}.{self.name}"

    def to_json(self) -> dict[str, Any]:
        """The descriptor as the live socket sends it (docs/frontend.md, "Live messages")."""
        return {"key": self.key, "stream": self.stream, "name": self.name, "unit": self.unit,
                "side": self.side, "role": self.role, "part": self.part, "axis": self.axis,
                "rate_hz": self.rate_hz}


def describe_streams(streams: Iterable[StreamSpec]) -> list[ChannelInfo]:
    """The descriptors of every channel of ``streams``, in stream and column order (what :class:`RunStart`
    carries)."""
    return [ChannelInfo.of(s, c, i) for s in streams for i, c in enumerate(s.channels)]


def channels_message(session_id: int, channels: Iterable[ChannelInfo]) -> dict[str, Any]:
    """The live socket's first message to a viewer: the session's channel descriptors, before any frame."""
    return {"type": "channels", "session_id": session_id, "channels": [c.to_json() for c in channels]}


@dataclass(frozen=True, slots=True)
class RunStart:
    """The start document: what the run is, as stored with the session (``sessions.start_doc``) and read back
    by re-analysis: the planned phases, every channel's descriptor, the control rate, the validated parameters,
    the patient record as it was at the start, the station and the seed."""

    session_id: int
    protocol: str
    phases: list[dict[str, Any]]
    channels: list[ChannelInfo]
    control_rate_hz: float
    params: dict[str, Any] = field(default_factory=dict)
    patient: dict[str, Any] = field(default_factory=dict)
    station: str = ""
    seed: int = 0

    def stored(self) -> dict[str, Any]:
        """The JSON kept with the session (channels are stored in their own table)."""
        return {"protocol": self.protocol, "phases": self.phases, "control_rate_hz": self.control_rate_hz,
                "params": self.params, "patient": self.patient, "station": self.station, "seed": self.seed}


@dataclass(frozen=True, slots=True)
class Chunk:
    """Consecutive samples of one stream: ``t_s`` (n), ``values`` row-major n x len(columns)."""

    session_id: int
    stream: str
    n_channels: int
    t_s: array
    values: array


@dataclass(frozen=True, slots=True)
class EventDoc:
    session_id: int
    t_s: float | None
    kind: str
    message: str
    user_id: int | None = None
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class StateDoc:
    session_id: int
    state: str
    phase: str | None
    t_s: float
    reason: str | None = None


@dataclass(frozen=True, slots=True)
class ProtocolLive:
    """The protocol's part of a live frame (what its run set with ``ctx.set_live``), typed where viewers rely
    on it.

    ``display``: what the patient display draws (``frontend_static/js/display.js``); ``advance_blocked``: why
    "Next phase" is refused now (``None``: it is not); ``other``: every other key, protocol-specific
    (aba_gait's ``cycles`` and ``last_cycle``, vo2's ``vo2``), passed through as set.
    """

    display: dict[str, Any] | None = None
    advance_blocked: str | None = None
    other: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of(cls, parts: Mapping[str, Any]) -> "ProtocolLive":
        rest = {k: v for k, v in parts.items() if k not in ("display", "advance_blocked")}
        return cls(parts.get("display"), parts.get("advance_blocked"), rest)

    def to_json(self) -> dict[str, Any]:
        """``frame["live"]``: the keys the protocol set, as before (a typed field left ``None``: omitted)."""
        out = dict(self.other)
        if self.display is not None:
            out["display"] = self.display
        if self.advance_blocked is not None:
            out["advance_blocked"] = self.advance_blocked
        return out


@dataclass(frozen=True, slots=True)
class LiveDoc:
    """One live frame: the session's state and the newest samples, at most ``live_fps`` times a second.

    ``values``: the newest value per channel key (``"stream.channel"``, ``None`` for NaN); ``series``: per
    key ``[t_s list, value list]`` of the samples since the previous frame (decimated).  What a key is (unit,
    side, role) is in the channel descriptors (:class:`ChannelInfo`), sent once per viewer before its first frame.
    :meth:`to_json` is the wire shape (``../shared/API_CONTRACT.md``).
    """

    session_id: int
    t_s: float
    sample_t_s: float | None
    sample_wall_time_s: float | None
    wall_time_s: float
    state: str
    reason: str | None
    phase: str | None
    phase_index: int | None
    phase_elapsed_s: float
    phase_duration_s: float | None
    patient_view: str
    values: dict[str, float | None]
    series: dict[str, list[list[float | None]]]
    live: ProtocolLive = field(default_factory=ProtocolLive)
    alarms: list[dict[str, Any]] = field(default_factory=list)
    #: the station's own per-stream health as its driver measures it in the session (``StreamHealth`` JSON, one
    #: per stream), in at most one frame a second (``LIVE_HEALTH_PERIOD_S``); ``None`` in the others and on
    #: stations whose driver has no ``live_health()``.  The web process assesses it (``station_health`` of the
    #: frame it sends is then a ``StationHealth``) and answers ``GET /stations/{name}/health`` from it.
    station_health: list[dict[str, Any]] | None = None

    def to_json(self) -> dict[str, Any]:
        """The frame as the live socket sends it (``type: "frame"``; same keys and order as before typing, and
        ``station_health`` last, only in a frame that carries it)."""
        frame: dict[str, Any] = {
            "type": "frame",
            "session_id": self.session_id,
            "t_s": self.t_s,
            "sample_t_s": self.sample_t_s,
            "sample_wall_time_s": self.sample_wall_time_s,
            "wall_time_s": self.wall_time_s,
            "state": self.state,
            "reason": self.reason,
            "phase": self.phase,
            "phase_index": self.phase_index,
            "phase_elapsed_s": self.phase_elapsed_s,
            "phase_duration_s": self.phase_duration_s,
            "patient_view": self.patient_view,
            "values": self.values,
            "series": self.series,
            "live": self.live.to_json(),
            "alarms": self.alarms,
        }
        if self.station_health is not None:
            frame["station_health"] = self.station_health
        return frame

    @property
    def frame(self) -> dict[str, Any]:
        """The JSON frame (:meth:`to_json`), for subscribers written against the untyped frame."""
        return self.to_json()


@dataclass(frozen=True, slots=True)
class RunStop:
    """The stop document: the final state and the results (``sim_truth``: what a simulated station exposed
    about itself at the end, stored with the session so that re-analysis sees it too)."""

    session_id: int
    state: str
    reason: str | None
    t_s: float
    results: dict[str, Any]
    sim_truth: dict[str, Any] | None = None


Document = Union[RunStart, Chunk, EventDoc, StateDoc, LiveDoc, RunStop]
Subscriber = Callable[[Document], None]

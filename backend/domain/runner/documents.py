"""The session's document stream (after Bluesky's event-model): start, channels, chunks, events, state, live, stop.

Storage, the live hub and tests are only subscribers: a subscriber is any callable taking one document.  It
is called on the control thread, so it must not block (the recorder just enqueues; the live hub keeps the newest
frame).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from typing import Any, Callable, Union


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    stream: str
    name: str
    unit: str
    rate_hz: float
    column: int


@dataclass(frozen=True, slots=True)
class RunStart:
    session_id: int
    protocol: str
    phases: list[dict[str, Any]]
    channels: list[ChannelInfo]
    control_rate_hz: float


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
class LiveDoc:
    session_id: int
    frame: dict[str, Any]


@dataclass(frozen=True, slots=True)
class RunStop:
    session_id: int
    state: str
    reason: str | None
    t_s: float
    results: dict[str, Any]


Document = Union[RunStart, Chunk, EventDoc, StateDoc, LiveDoc, RunStop]
Subscriber = Callable[[Document], None]

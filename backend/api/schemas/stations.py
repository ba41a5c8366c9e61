"""Request and response bodies of ``/stations`` (API_CONTRACT.md, "Added": GET/POST /stations, GET/PUT/PATCH/DELETE
/stations/{name}, health, stop).  A station's configuration is the domain's
:class:`~backend.domain.devices.station_config.StationConfig` (the POST and PUT body as it is)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from backend.api.schemas.common import Strict, UtcDateTime
from backend.domain.devices.station_config import (NAME_PATTERN, ActuatorBinding, ActuatorLimit, StationHealth,
                                                    StreamBinding)


class StationPatch(Strict):
    """``PATCH /stations/{name}``: the fields to change (the name does not change: create another station)."""

    kind: str | None = Field(None, min_length=1, max_length=32)
    driver: str | None = Field(None, min_length=1, max_length=32)
    location: str | None = Field(None, max_length=128)
    enabled: bool | None = None
    streams: tuple[StreamBinding, ...] | None = None
    actuators: tuple[ActuatorBinding, ...] | None = None
    limits: tuple[ActuatorLimit, ...] | None = None
    options: dict[str, Any] | None = None
    preset: str | None = Field(None, min_length=1, max_length=32)
    source_id: str | None = Field(None, max_length=128)


class StationHolder(BaseModel):
    """The realtime session holding a station, and who started it."""

    session_id: int
    user_id: int | None
    username: str | None
    state: str | None


class StationOut(BaseModel):
    """One configured station with its state now (``ready``, ``in_use``, ``latched``, ``offline``: disabled, or its
    driver is not installed)."""

    name: str = Field(pattern=NAME_PATTERN)
    kind: str
    driver: str
    preset: str | None
    source_id: str
    location: str
    enabled: bool
    state: Literal["ready", "in_use", "latched", "offline"]
    session_id: int | None = Field(description="the session holding the station (state in_use)")
    holder: StationHolder | None
    #: the kind of device it drives, as before named stations existed: ``sim`` or ``real``
    mode: Literal["sim", "real"]
    latched: bool
    latch_reason: str | None
    latched_at: UtcDateTime | None = None
    protocols: list[str] = Field(description="the protocols a station of this kind runs")
    streams: list[dict[str, Any]]
    actuators: list[dict[str, Any]]
    limits: list[dict[str, Any]]
    options: dict[str, Any]


class StationStopOut(BaseModel):
    name: str
    stopped_sessions: list[int]
    session_states: dict[int, str | None]
    latched: bool


__all__ = ["StationHealth", "StationHolder", "StationOut", "StationPatch", "StationStopOut"]

"""A configured station: one physical set-up of a clinic ("Lokomat 1"), its kind, its driver and its bindings.

A station *kind* (``bench``, ``ndt``, ``lokomat``, ``lokomat_vo2``, ``fes_trike``, ``sckafo``) fixes the streams,
channels and actuators the protocols see (:class:`~backend.domain.devices.base.StationInfo`, the simulated
twin's). A :class:`StationConfig` is one instance of a kind: a name, a location, a driver (``sim``: the simulated
twin; ``lsl``: device apps over Lab Streaming Layer; the adapters) and, for a real driver, how the device's
streams and channels map onto the kind's (:class:`StreamBinding`), with units and a linear conversion.

Drivers register a factory with :func:`register_driver`; :func:`driver_factory` finds it. The domain holds only
the description: storing, editing and checking it belong to the service layer.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

from pydantic import BaseModel, ConfigDict, Field, model_validator

from backend.domain.devices.base import Station, StationInfo

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9 _.\-]{0,62}$"


class ChannelBinding(BaseModel):
    """One kind channel read from one device channel: ``kind_value = scale * device_value + offset``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    channel: str = Field(..., min_length=1, max_length=64, description="the kind's channel name (e.g. left_force_lb)")
    device_channel: str = Field(..., min_length=1, max_length=64,
                                description="the device stream's channel label (its LSL desc label)")
    device_unit: str = Field(..., min_length=1, max_length=16, description="the unit the device sends")
    scale: float = Field(1.0, description="conversion to the kind channel's unit (multiplier)")
    offset: float = Field(0.0, description="conversion to the kind channel's unit (added after scaling)")


class StreamBinding(BaseModel):
    """A kind stream and the device stream that carries it (resolved by name, type and source id)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    stream: str = Field(..., min_length=1, max_length=64, description="the kind's stream name (e.g. rope)")
    device_name: str = Field(..., min_length=1, max_length=128, description="the device stream's name")
    device_type: str = Field("", max_length=64, description="the device stream's type (empty: any)")
    source_id: str = Field("", max_length=128, description="the device stream's source id (empty: any)")
    nominal_rate_hz: float | None = Field(None, gt=0.0, le=100_000.0,
                                          description="the rate the device declares (None: the kind's)")
    channels: tuple[ChannelBinding, ...] = Field((), description="the channels (empty: same names and units)")


class ActuatorBinding(BaseModel):
    """A kind actuator written to a device command stream: ``device_value = scale * command``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    actuator: str = Field(..., min_length=1, max_length=64)
    device_name: str = Field(..., min_length=1, max_length=128, description="the command stream's name")
    device_channel: str = Field(..., min_length=1, max_length=64)
    device_unit: str = Field(..., min_length=1, max_length=16)
    scale: float = Field(1.0)


class ActuatorLimit(BaseModel):
    """A station's own, narrower limits of one actuator (within the kind's: never wider)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    actuator: str = Field(..., min_length=1, max_length=64)
    low: float
    high: float
    safe_value: float

    @model_validator(mode="after")
    def _ordered(self) -> "ActuatorLimit":
        if not self.low <= self.safe_value <= self.high:
            raise ValueError("low <= safe_value <= high must hold")
        return self


class StationConfig(BaseModel):
    """One configured station (see the module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(..., pattern=NAME_PATTERN, description='unique, shown to people ("Lokomat 1")')
    kind: str = Field(..., min_length=1, max_length=32)
    driver: str = Field("sim", min_length=1, max_length=32, description="sim, lsl, or an adapter's name")
    location: str = Field("", max_length=128)
    enabled: bool = True
    streams: tuple[StreamBinding, ...] = ()
    actuators: tuple[ActuatorBinding, ...] = ()
    limits: tuple[ActuatorLimit, ...] = ()
    #: driver options (e.g. ``heartbeat_ms`` of the LSL driver)
    options: Mapping[str, Any] = Field(default_factory=dict)


DriverFactory = Callable[[StationConfig, StationInfo, Mapping[str, Any]], Station]
"""``factory(config, kind_info, patient) -> Station``: a station of ``config`` offering ``kind_info``."""

_DRIVERS: dict[str, DriverFactory] = {}


def register_driver(driver: str, factory: DriverFactory) -> None:
    """Make ``driver`` available to station configurations."""
    _DRIVERS[driver] = factory


def driver_factory(driver: str) -> DriverFactory | None:
    """The registered factory of ``driver`` (None: not installed)."""
    return _DRIVERS.get(driver)


def registered_drivers() -> tuple[str, ...]:
    return tuple(sorted(_DRIVERS))

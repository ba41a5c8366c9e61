"""A configured station: one physical set-up of a clinic ("Lokomat 1"), its kind, its driver and its bindings.

A station *kind* (``bench``, ``ndt``, ``lokomat``, ``lokomat_vo2``, ``fes_trike``, ``sckafo``) fixes the streams,
channels and actuators the protocols see (:class:`~backend.domain.devices.base.StationInfo`, the simulated
twin's). A :class:`StationConfig` is one instance of a kind: a name, a location, a driver (``sim``: the simulated
twin; ``lsl``: device apps over Lab Streaming Layer; the adapters) and, for a real driver, how the device's
streams and channels map onto the kind's (:class:`StreamBinding`), with units and a linear conversion.

Drivers register a factory with :func:`register_driver`; :func:`driver_factory` finds it. The domain holds only
the description: storing and editing it belong to the service layer.  :func:`check_against_kind` says what in a
configuration does not fit its kind, :func:`apply_limits` narrows the kind's actuator limits to the station's.

The connection check (``GET /stations/{name}/health``, and before every start on a real driver): a driver
reports :class:`StreamHealth` per stream, through a driver-level probe (:func:`register_probe`, for a station
that is not running) or a ``health()`` method of its station objects; :func:`assess` compares that with the
streams the kind expects and names the stream in every problem.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable, Mapping, Sequence

from pydantic import BaseModel, ConfigDict, Field, model_validator

from backend.domain.devices.base import Station, StationInfo, StreamSpec
from backend.domain.protocols.base import FiniteModel

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9 _.\-]{0,62}$"


class ChannelBinding(FiniteModel):
    """One kind channel read from one device channel: ``kind_value = scale * device_value + offset``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    channel: str = Field(..., min_length=1, max_length=64, description="the kind's channel name (e.g. left_force_lb)")
    device_channel: str = Field(..., min_length=1, max_length=64,
                                description="the device stream's channel label (its LSL desc label)")
    device_unit: str = Field(..., min_length=1, max_length=16, description="the unit the device sends")
    scale: float = Field(1.0, description="conversion to the kind channel's unit (multiplier)")
    offset: float = Field(0.0, description="conversion to the kind channel's unit (added after scaling)")


class StreamBinding(FiniteModel):
    """A kind stream and the device stream that carries it (resolved by name, type and source id)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    stream: str = Field(..., min_length=1, max_length=64, description="the kind's stream name (e.g. rope)")
    device_name: str = Field(..., min_length=1, max_length=128, description="the device stream's name")
    device_type: str = Field("", max_length=64, description="the device stream's type (empty: any)")
    source_id: str = Field("", max_length=128, description="the device stream's source id (empty: any)")
    nominal_rate_hz: float | None = Field(None, gt=0.0, le=100_000.0,
                                          description="the rate the device declares (None: the kind's)")
    channels: tuple[ChannelBinding, ...] = Field((), description="the channels (empty: same names and units)")


class ActuatorBinding(FiniteModel):
    """A kind actuator written to a device command stream: ``device_value = scale * command``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    actuator: str = Field(..., min_length=1, max_length=64)
    device_name: str = Field(..., min_length=1, max_length=128, description="the command stream's name")
    device_channel: str = Field(..., min_length=1, max_length=64)
    device_unit: str = Field(..., min_length=1, max_length=16)
    scale: float = Field(1.0)


class ActuatorLimit(FiniteModel):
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


class StationConfig(FiniteModel):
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
    #: ``sim`` only: the virtual patient a session gets when it names none (None: the protocol's first preset)
    preset: str | None = Field(None, min_length=1, max_length=32)
    #: real drivers: the device app's source id, the default of every stream binding that gives none
    source_id: str = Field("", max_length=128)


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


# -- checking a configuration against its kind ------------------------------------------------------------------

def check_against_kind(config: StationConfig, info: StationInfo) -> list[tuple[str, str]]:
    """What in ``config`` does not fit the kind's :class:`StationInfo`, as ``(field, message)`` pairs (empty: it
    fits).  ``field`` is a dotted path into the configuration (``streams.0.channels.1.channel``), so that an API
    can answer a field-level 422.  Checked: every bound stream, channel and actuator exists in the kind; a stream
    or an actuator is bound once; a station's actuator limits lie within the kind's (a station may only narrow
    them: ``ActuatorSpec.low <= low <= safe_value <= high <= ActuatorSpec.high``)."""
    problems: list[tuple[str, str]] = []
    streams = {s.name: s for s in info.streams}
    actuators = {a.name: a for a in info.actuators}
    seen: set[str] = set()
    for i, b in enumerate(config.streams):
        spec = streams.get(b.stream)
        if spec is None:
            problems.append((f"streams.{i}.stream", f"kind {config.kind} has no stream {b.stream!r} "
                             f"(it has {', '.join(streams) or 'none'})"))
            continue
        if b.stream in seen:
            problems.append((f"streams.{i}.stream", f"stream {b.stream!r} is bound twice"))
        seen.add(b.stream)
        names = {c.name for c in spec.channels}
        for j, c in enumerate(b.channels):
            if c.channel not in names:
                problems.append((f"streams.{i}.channels.{j}.channel",
                                 f"stream {b.stream!r} of kind {config.kind} has no channel {c.channel!r}"))
    seen = set()
    for i, a in enumerate(config.actuators):
        if a.actuator not in actuators:
            problems.append((f"actuators.{i}.actuator", f"kind {config.kind} has no actuator {a.actuator!r} "
                             f"(it has {', '.join(actuators) or 'none'})"))
        elif a.actuator in seen:
            problems.append((f"actuators.{i}.actuator", f"actuator {a.actuator!r} is bound twice"))
        seen.add(a.actuator)
    seen = set()
    for i, lim in enumerate(config.limits):
        spec_a = actuators.get(lim.actuator)
        if spec_a is None:
            problems.append((f"limits.{i}.actuator", f"kind {config.kind} has no actuator {lim.actuator!r}"))
            continue
        if lim.actuator in seen:
            problems.append((f"limits.{i}.actuator", f"actuator {lim.actuator!r} has two limits"))
        seen.add(lim.actuator)
        if lim.low < spec_a.low:
            problems.append((f"limits.{i}.low", f"{lim.actuator}: {lim.low} is below the kind's lower limit "
                             f"{spec_a.low} {spec_a.unit} (a station may only narrow the limits)"))
        if lim.high > spec_a.high:
            problems.append((f"limits.{i}.high", f"{lim.actuator}: {lim.high} is above the kind's upper limit "
                             f"{spec_a.high} {spec_a.unit} (a station may only narrow the limits)"))
    return problems


def apply_limits(info: StationInfo, limits: tuple[ActuatorLimit, ...]) -> StationInfo:
    """``info`` with the station's narrower actuator limits and safe values in place of the kind's (limits of
    actuators the kind does not have are ignored: :func:`check_against_kind` refuses them when stored)."""
    if not limits:
        return info
    by_name = {lim.actuator: lim for lim in limits}
    actuators = []
    for a in info.actuators:
        lim = by_name.get(a.name)
        if lim is None:
            actuators.append(a)
        else:
            actuators.append(replace(a, low=max(a.low, lim.low), high=min(a.high, lim.high),
                                     safe_value=min(max(lim.safe_value, a.low), a.high)))
    return replace(info, actuators=tuple(actuators))


# -- stream health and the connection check ------------------------------------------------------------------

class StreamHealth(BaseModel):
    """The health of one of a station's streams, as a driver reports it (``GET /stations/{name}/health``).

    A driver fills what it knows; :func:`assess` compares it with what the kind expects.  ``channel_count`` and
    ``units`` are what the device declares (``None``: not known), so that a device with the wrong channels is
    refused naming the stream; ``problem`` is a driver's own finding (``"unit N, expected lb"``)."""

    model_config = ConfigDict(extra="forbid")

    name: str
    expected_rate_hz: float
    measured_rate_hz: float | None = None
    connected: bool = False
    last_sample_age_s: float | None = None
    dropouts: int = 0
    clock_offset_s: float | None = None
    clock_drift_ppm: float | None = None
    jitter_ms: float | None = None
    channel_count: int | None = None
    expected_channel_count: int | None = None
    units: tuple[str, ...] | None = None
    problem: str | None = None


class StationHealth(BaseModel):
    """The connection check of one station: its kind's expected streams against the connected ones.

    ``ready``: every expected stream is connected, at its rate, with its channels and not silent;
    ``checked``: the driver could report (a driver with neither a probe nor a ``health()`` cannot, and a start
    is then not refused on health); ``checking``: not checked yet, the station's first connection check still
    running (ask again in a moment); ``problems`` name the stream in each sentence; ``session_id``: the running
    session whose own inlets measured the streams (``None``: the connection check's probe measured them)."""

    model_config = ConfigDict(extra="forbid")

    ready: bool
    checked: bool = True
    checking: bool = False
    driver: str = "sim"
    streams: list[StreamHealth] = Field(default_factory=list)
    problems: list[str] = Field(default_factory=list)
    session_id: int | None = None


ProbeHook = Callable[[StationConfig, StationInfo], Sequence[StreamHealth]]
"""``probe(config, kind_info) -> [StreamHealth]``: a driver-level connection check of a configured station that
is not running (the LSL driver resolves the bound streams and measures them for a moment).  Register it with
:func:`register_probe`.  A driver may instead (or as well) give its station objects a ``health() ->
Sequence[StreamHealth]`` method: the service calls it when it holds such an object.  Both report only what
they see; :func:`assess` adds the expected streams they did not report as not connected."""

_PROBES: dict[str, ProbeHook] = {}

#: the band around the expected rate inside which a measured rate passes the connection check: a check over a
#: few seconds measures the rate of a clocked stream to a few percent (device_check's 2 % is its own, longer test)
RATE_CHECK_FRACTION = 0.1
#: the connection check is a snapshot of streams that arrive in chunks (a device app pushes every few ticks): a
#: stream is silent for it beyond its watchdog or this age, whichever is longer (measured: a 60 Hz emulator
#: stream read 40 ms after its last sample, past its 33 ms watchdog); in a session the runner's watchdog is strict
SILENCE_CHECK_MIN_S = 0.5


def register_probe(driver: str, probe: ProbeHook) -> None:
    """Give ``driver`` a connection check for stations that are not running (see :data:`ProbeHook`)."""
    _PROBES[driver] = probe


def driver_probe(driver: str) -> ProbeHook | None:
    """The registered probe of ``driver`` (None: none)."""
    return _PROBES.get(driver)


def expected_rate(config: StationConfig, spec: StreamSpec) -> float:
    """A stream's expected rate: its binding's declared rate, else the kind's nominal one."""
    for b in config.streams:
        if b.stream == spec.name and b.nominal_rate_hz is not None:
            return b.nominal_rate_hz
    return spec.rate_hz


def simulated_health(config: StationConfig, info: StationInfo) -> list[StreamHealth]:
    """A ``sim`` station's streams: all connected at their nominal rate (the simulator is in process)."""
    return [StreamHealth(name=s.name, expected_rate_hz=s.rate_hz, measured_rate_hz=s.rate_hz, connected=True,
                         last_sample_age_s=0.0, dropouts=0, clock_offset_s=0.0, channel_count=len(s.channels),
                         expected_channel_count=len(s.channels), units=tuple(c.unit for c in s.channels))
            for s in info.streams]


def assess(config: StationConfig, info: StationInfo, reported: Sequence[StreamHealth] | None) -> StationHealth:
    """The connection check: every stream the kind expects against what the driver reported (``None``: it could
    not report).  A stream is a problem when it is not reported or not connected, when its measured rate is off
    by more than :data:`RATE_CHECK_FRACTION` (or the stream's own wider tolerance), when it carries another
    number of channels than the kind's, when it has been silent for longer than its watchdog (``watchdog_periods``
    periods) or :data:`SILENCE_CHECK_MIN_S`, whichever is longer, or when the driver names one."""
    if reported is None:
        return StationHealth(ready=False, checked=False, driver=config.driver,
                             streams=[StreamHealth(name=s.name, expected_rate_hz=expected_rate(config, s),
                                                   expected_channel_count=len(s.channels)) for s in info.streams],
                             problems=[f"driver {config.driver!r} reports no stream health"])
    by_name = {h.name: h for h in reported}
    streams: list[StreamHealth] = []
    problems: list[str] = []
    for spec in info.streams:
        rate = expected_rate(config, spec)
        h = by_name.get(spec.name)
        if h is None:
            h = StreamHealth(name=spec.name, expected_rate_hz=rate, connected=False)
        h = h.model_copy(update={"expected_rate_hz": rate, "expected_channel_count": len(spec.channels)})
        problem = h.problem
        if problem is None:
            if not h.connected:
                problem = f"stream {spec.name!r} is not connected"
            elif h.channel_count is not None and h.channel_count != len(spec.channels):
                problem = (f"stream {spec.name!r} has {h.channel_count} channels, expected {len(spec.channels)}")
            elif h.measured_rate_hz is not None and abs(h.measured_rate_hz - rate) > rate * max(
                    RATE_CHECK_FRACTION, spec.rate_tolerance_fraction):
                problem = f"stream {spec.name!r} runs at {h.measured_rate_hz:.3g} Hz, expected {rate:.3g} Hz"
            elif h.last_sample_age_s is not None and h.last_sample_age_s > max(
                    spec.watchdog_periods / rate, SILENCE_CHECK_MIN_S):
                problem = f"stream {spec.name!r} is silent for {h.last_sample_age_s:.3g} s"
        elif spec.name not in problem:
            problem = f"stream {spec.name!r}: {problem}"
        if problem is not None:
            problems.append(problem)
        streams.append(h.model_copy(update={"problem": problem}))
    extra = sorted(set(by_name) - {s.name for s in info.streams})
    for name in extra:  # reported but not of the kind: shown, not a problem
        streams.append(by_name[name])
    return StationHealth(ready=not problems, checked=True, driver=config.driver, streams=streams,
                         problems=problems)

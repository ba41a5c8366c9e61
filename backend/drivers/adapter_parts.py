"""What the device adapters (FTMS, Heart Rate Service, ScienceMode) share: the part of a kind they serve, the
binding of kind channels to device channels, the time stamps of received frames, and the composition with the
driver that serves the rest of the kind.

**A part of a kind.**  A BLE heart-rate belt feeds one stream of ``lokomat_vo2`` (``heart_rate``); a stimulator
serves the stimulation actuators and the ``stim`` stream of ``fes_trike``, not its crank encoder or motor.  An
adapter therefore builds an :class:`AdapterPart`: a Station whose ``info`` lists only what the device serves.
:func:`compose_with_rest` gives the rest of the kind to the driver named in ``config.options["rest_driver"]``
(``lsl`` for the device apps, or another adapter) with ``config.options["rest_options"]`` as that driver's
options, and joins both in a :class:`~sim_devices.composite.CompositeStation` (``safe`` and ``stop`` reach every
part even when one raises).  A kind with parts nobody serves is refused with a message naming them.

**Bindings.**  A kind stream is served by the adapter when ``config.streams`` binds it to the adapter's device
(``StreamBinding.device_name`` equal to the adapter's device label, by default the driver's name), or, without
such a binding, when the adapter has a default for every channel of that stream.  ``ChannelBinding`` maps a
kind channel to a device channel label with ``kind = scale * device + offset``.  Actuators alike
(``ActuatorBinding``: ``device = scale * command``).

**Time.**  Frames arrive on the transport's thread; :class:`ArrivalClock` stamps each with the monotonic clock,
and ``read(t_s)`` maps that onto the session clock as ``t_s - (now - arrival)`` (never later than ``t_s``, never
earlier than the stream's previous sample), so a sample carries when it was received, not when it was read.
"""

from __future__ import annotations

import dataclasses
from importlib import import_module
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from backend.domain.devices.base import DeviceError, Sample, Station, StationInfo, StreamSpec
from backend.domain.devices.registry import StationUnavailable
from backend.domain.devices.station_config import StationConfig, driver_factory


@dataclass(frozen=True)
class ChannelMap:
    """One kind channel computed from one device channel: ``kind = scale * device + offset``."""

    channel: str
    device_channel: str
    scale: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class ActuatorMap:
    """One kind actuator written to one device target: ``device = scale * command``."""

    actuator: str
    device_channel: str
    scale: float = 1.0


def device_label(config: StationConfig, driver: str) -> str:
    """The ``device_name`` the bindings use for this adapter's device (``options.device_name``, else ``driver``)."""
    return str(config.options.get("device_name", driver))


def resolve_streams(config: StationConfig, kind_info: StationInfo, label: str,
                    defaults: Mapping[str, ChannelMap], offered: frozenset[str]
                    ) -> dict[str, tuple[ChannelMap, ...]]:
    """The kind streams this adapter serves, each with its channel maps (see the module docstring).

    ``defaults``: kind channel name -> its default map; ``offered``: the device channel labels the adapter can
    produce (a binding naming another label is refused, so that a typo is not a silent gap)."""
    out: dict[str, tuple[ChannelMap, ...]] = {}
    bound = {b.stream: b for b in config.streams}
    for spec in kind_info.streams:
        b = bound.get(spec.name)
        if b is not None and b.device_name != label:
            continue  # another driver's stream
        if b is not None:
            maps = tuple(ChannelMap(c.channel, c.device_channel, c.scale, c.offset) for c in b.channels) or tuple(
                defaults[ch.name] for ch in spec.channels if ch.name in defaults)
            unknown = sorted({m.device_channel for m in maps} - offered)
            if unknown:
                raise StationUnavailable(
                    f"station {config.name!r}: stream {spec.name!r} binds device channel(s) {unknown}, which the "
                    f"{label} device does not send (it sends {sorted(offered)})")
            if not maps:
                raise StationUnavailable(f"station {config.name!r}: stream {spec.name!r} is bound to {label} "
                                         "but none of its channels is mapped")
            out[spec.name] = maps
        elif spec.channels and all(ch.name in defaults for ch in spec.channels):
            out[spec.name] = tuple(defaults[ch.name] for ch in spec.channels)
    return out


def resolve_actuators(config: StationConfig, kind_info: StationInfo, label: str,
                      defaults: Mapping[str, ActuatorMap], offered: frozenset[str]) -> dict[str, ActuatorMap]:
    """The kind actuators this adapter serves (bound to ``label``, or by default), each with its map."""
    out: dict[str, ActuatorMap] = {}
    bound = {b.actuator: b for b in config.actuators}
    for spec in kind_info.actuators:
        b = bound.get(spec.name)
        if b is not None and b.device_name != label:
            continue
        if b is not None:
            if b.device_channel not in offered:
                raise StationUnavailable(
                    f"station {config.name!r}: actuator {spec.name!r} binds {b.device_channel!r}, which the "
                    f"{label} device cannot set (it sets {sorted(offered)})")
            out[spec.name] = ActuatorMap(spec.name, b.device_channel, b.scale)
        elif spec.name in defaults:
            out[spec.name] = defaults[spec.name]
    return out


def part_info(kind_info: StationInfo, name: str, streams: Sequence[str], actuators: Sequence[str],
              config: StationConfig | None = None, device_rate_hz: float | None = None) -> StationInfo:
    """The kind's ``info`` restricted to ``streams`` and ``actuators`` (the kind's own specs, in its order).

    A stream whose binding declares ``nominal_rate_hz`` gets that rate; otherwise ``device_rate_hz``, the rate
    the device class notifies at, when the adapter knows one (FTMS machines: about 1 Hz, where the kind's
    simulated work-rate stream runs at 5 Hz).  The watchdog and ``device_check`` then judge the device by the
    rate it has, not the simulator's."""
    rates = {b.stream: b.nominal_rate_hz for b in (config.streams if config is not None else ())
             if b.nominal_rate_hz is not None}

    def rate(s: StreamSpec) -> StreamSpec:
        r = rates.get(s.name, device_rate_hz)
        return s if r is None else dataclasses.replace(s, rate_hz=r)

    return StationInfo(
        name=name, title=f"{kind_info.title} ({name} part)",
        streams=tuple(rate(s) for s in kind_info.streams if s.name in streams),
        actuators=tuple(a for a in kind_info.actuators if a.name in actuators))


def map_values(maps: Sequence[ChannelMap], device: Mapping[str, float]) -> dict[str, float]:
    """The kind channels of one device record; a device channel missing or not finite is a gap (left out)."""
    out: dict[str, float] = {}
    for m in maps:
        v = device.get(m.device_channel)
        if v is not None and math.isfinite(v):
            out[m.channel] = m.scale * v + m.offset
    return out


class ArrivalClock:
    """Maps the monotonic arrival time of a frame onto the session clock at ``read`` (module docstring)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._last: dict[str, float] = {}

    def now(self) -> float:
        return self.clock()

    def session_time(self, stream: str, arrival: float, t_s: float, now: float) -> float:
        t = min(t_s, t_s - (now - arrival))
        last = self._last.get(stream)
        if last is not None and t <= last:
            t = min(t_s, last + 1e-6)
        self._last[stream] = t
        return t

    def reset(self) -> None:
        self._last.clear()


class AdapterPart:
    """Base of the adapters' stations: ``info`` is the part of the kind served (see the module docstring).

    Subclasses implement ``start``, ``read``, ``write``, ``safe`` and ``stop``.  A malformed frame found while
    reading is raised as ``DeviceError``; when the same read also received good samples, they are returned and
    the error is raised by the next ``read`` (:meth:`_raise_pending`), so that nothing received before the
    fault is lost."""

    info: StationInfo

    def __init__(self, info: StationInfo) -> None:
        self.info = info
        self._pending_error: DeviceError | None = None

    def _raise_pending(self) -> None:
        if self._pending_error is not None:
            err, self._pending_error = self._pending_error, None
            raise err

    def _finish_read(self, samples: list[Sample], error: DeviceError | None) -> list[Sample]:
        if error is not None:
            if samples:
                self._pending_error = error
                return samples
            raise error
        return samples


def compose_with_rest(config: StationConfig, kind_info: StationInfo, patient: Mapping[str, Any],
                      part: Station, driver: str) -> Station:
    """``part`` alone when it serves the whole kind, else ``part`` plus the rest from ``options.rest_driver``."""
    served_streams = {s.name for s in part.info.streams}
    served_actuators = {a.name for a in part.info.actuators}
    rest_streams = [s.name for s in kind_info.streams if s.name not in served_streams]
    rest_actuators = [a.name for a in kind_info.actuators if a.name not in served_actuators]
    if not served_streams and not served_actuators:
        raise StationUnavailable(
            f"station {config.name!r}: the {driver} driver serves nothing of kind {kind_info.name!r} (bind a "
            f"stream or actuator to device {device_label(config, driver)!r})")
    if not rest_streams and not rest_actuators:
        return part
    rest_driver = config.options.get("rest_driver")
    if not rest_driver:
        raise StationUnavailable(
            f"station {config.name!r}: the {driver} driver serves {sorted(served_streams)} and "
            f"{sorted(served_actuators)} of kind {kind_info.name!r}; its streams {rest_streams} and actuators "
            f"{rest_actuators} need another driver (options.rest_driver, e.g. 'lsl')")
    factory = driver_factory(str(rest_driver))
    if factory is None and str(rest_driver).isidentifier():
        try:  # a driver package registers itself on import (``backend.drivers.lsl``)
            import_module(f"backend.drivers.{rest_driver}")
        except ModuleNotFoundError:
            pass
        factory = driver_factory(str(rest_driver))
    if factory is None or rest_driver == "sim":
        raise StationUnavailable(f"station {config.name!r}: rest_driver {rest_driver!r} is not an installed driver")
    rest_config = config.model_copy(update={"driver": str(rest_driver),
                                            "options": dict(config.options.get("rest_options") or {})})
    rest = factory(rest_config, part_info(kind_info, kind_info.name, rest_streams, rest_actuators), patient)
    return _composite(kind_info, part, rest)


def _composite(kind_info: StationInfo, part: Station, rest: Station) -> Station:
    """``part`` and ``rest`` as one station (:class:`~sim_devices.composite.CompositeStation`), without the
    rest's ``health()``.

    The composite would otherwise hand the rest's ``health()`` to the connection check (its ``__getattr__``
    returns the one part that has an attribute), which would then report the adapter's streams as not connected
    and refuse every start.  An adapter cannot report before its session (it connects at ``start``), so the
    station reports no health (``checked: false``): the start is not refused on it, and a device that is not
    there fails the session's ``start`` with a ``DeviceError`` instead."""
    from sim_devices.composite import CompositeStation  # the generic composite (it simulates nothing)

    class AdapterComposite(CompositeStation):
        health = None

    return AdapterComposite(kind_info.name, kind_info.title, (part, rest))

"""Station registry: which driver (simulated or real) serves each station kind, chosen by configuration.

Every station kind has a simulated twin (a preset from ``sim_devices``).  A real driver is registered with
:func:`register_real_driver`; a station configured ``real`` without one is refused with a clear message rather
than silently simulated.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

from backend.domain.devices.base import Station

RealFactory = Callable[[Mapping[str, Any]], Station]
_REAL: dict[str, RealFactory] = {}


def register_real_driver(kind: str, factory: RealFactory) -> None:
    _REAL[kind] = factory


class StationUnavailable(Exception):
    pass


class StationRegistry:
    def __init__(self, modes: Mapping[str, str]) -> None:
        self.modes = dict(modes)

    def mode(self, kind: str) -> str:
        return self.modes.get(kind, "sim")

    def has_real_driver(self, kind: str) -> bool:
        return kind in _REAL

    def build(self, kind: str, *, preset: Any, seed: int, patient: Mapping[str, Any]) -> Station:
        """A station of ``kind``: the preset's simulated station, or the configured real driver."""
        if self.mode(kind) == "real":
            factory = _REAL.get(kind)
            if factory is None:
                raise StationUnavailable(f"station {kind!r} is configured 'real' but no real driver is installed")
            return factory(patient)
        if preset is None:
            raise StationUnavailable(f"station {kind!r} is simulated: choose a preset")
        return preset.make_station(seed, dict(patient))


class LimitedStation:
    """A station seen through its configuration's narrower actuator limits (``StationConfig.limits``).

    Everything but ``info`` is the wrapped station's (``sim`` hooks included): the runner's supervisor clamps to
    ``info``'s actuator ranges and sets its safe values, so the narrower limits hold on every command."""

    def __init__(self, station: Station, limits: tuple[Any, ...]) -> None:
        from backend.domain.devices.station_config import apply_limits

        self._station = station
        self.info = apply_limits(station.info, tuple(limits))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._station, name)

    def start(self, t_s: float) -> None:
        self._station.start(t_s)

    def read(self, t_s: float, period_s: float) -> Any:
        return self._station.read(t_s, period_s)

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        self._station.write(t_s, period_s, commands)

    def safe(self) -> None:
        self._station.safe()


def build_configured(config: Any, kind_info: Any, *, preset: Any, seed: int, patient: Mapping[str, Any]) -> Station:
    """A station of the configured instance ``config`` (a ``StationConfig``): driver ``sim`` builds the preset's
    simulated station; any other driver its registered factory with ``factory(config, kind_info, patient)``.
    The station's narrower actuator limits are applied on top (:class:`LimitedStation`)."""
    from backend.domain.devices.station_config import driver_factory

    if config.driver == "sim":
        if preset is None:
            raise StationUnavailable(f"station {config.name!r} is simulated: choose a preset")
        station: Station = preset.make_station(seed, dict(patient))
    else:
        factory = driver_factory(config.driver)
        if factory is None:
            raise StationUnavailable(f"station {config.name!r} uses driver {config.driver!r}, which is not installed")
        station = factory(config, kind_info, patient)
    if config.limits:
        return LimitedStation(station, tuple(config.limits))
    return station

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

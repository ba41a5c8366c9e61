"""Registry of virtual patients ("presets") offered for simulation.

Each simulator package registers its presets here at import time with :func:`register`.  A preset
names the protocols it is meant for and carries the parameters its station factory needs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from backend.domain.devices.base import Station


@dataclass(frozen=True)
class Preset:
    """A virtual patient: ``make_station(seed, patient)`` builds a seeded station for one session.

    ``patient`` is the patient record as a plain dict (``paretic_side``, ``body_mass_kg``,
    ``max_work_rate_w``, ...), so the simulator can respect what the clinic entered.
    """

    id: str
    title: str
    protocols: tuple[str, ...]
    station: str
    make_station: Callable[[int, dict[str, Any]], Station]
    description: str = ""
    #: the patient record a simulation creates for this virtual patient (paretic_side, max_work_rate_w, ...)
    patient: dict[str, Any] = field(default_factory=dict)


_PRESETS: dict[str, Preset] = {}


def register(preset: Preset) -> Preset:
    if preset.id in _PRESETS:
        raise ValueError(f"preset {preset.id!r} registered twice")
    _PRESETS[preset.id] = preset
    return preset


def all_presets() -> list[Preset]:
    _load_builtin()
    return sorted(_PRESETS.values(), key=lambda p: p.id)


def get(preset_id: str) -> Preset:
    _load_builtin()
    try:
        return _PRESETS[preset_id]
    except KeyError:
        raise KeyError(f"unknown preset {preset_id!r}") from None


def _load_builtin() -> None:
    """Import the simulator packages so that they register their presets (idempotent)."""
    import importlib

    for mod in BUILTIN_MODULES:
        importlib.import_module(mod)  # a misspelt or broken simulator module fails loudly


#: simulator modules that register presets on import
BUILTIN_MODULES: tuple[str, ...] = (
    "sim_devices.bench_station.presets",
    "sim_devices.ndt.presets",
    "sim_devices.lokomat.presets",
    "sim_devices.vo2.presets",
    "sim_devices.fes_trike.presets",
    "sim_devices.sckafo.presets",
)

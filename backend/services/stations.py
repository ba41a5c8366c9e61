"""Configured stations: stored in the database (``stations``, revision 0004), kept in memory for the hot paths.

A station is one configured instance of a kind (:class:`~backend.domain.devices.station_config.StationConfig`).
This module stores, checks and lists them, and runs their connection check:

- the kinds and what they offer come from the simulated twins (``sim_devices``: every kind has one; its
  :class:`StationInfo` is what a real driver of that kind must offer too, :func:`kind_info`);
- a configuration is checked against its kind before it is stored (:meth:`StationStore.problems`: field-level,
  for the API's 422);
- the e-stop and the session manager read the names and configurations from memory (:meth:`StationStore.get`,
  :meth:`StationStore.names`), never the database: the e-stop runs without a pooled connection;
- with nothing stored (an empty table), the default configuration is seeded: one ``sim`` station per kind, named
  after it (revision 0004 writes the same rows), so that ``make run`` works with nothing configured.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Callable, Iterable

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.domain.devices.base import StationInfo
from backend.domain.devices.station_config import (StationConfig, StationHealth, StreamHealth, assess,
                                                    check_against_kind, driver_factory, driver_probe,
                                                    registered_drivers, simulated_health)
from backend.storage.models import StationRow
from sim_devices import presets as sim_presets

log = logging.getLogger(__name__)

#: the columns of ``stations``; everything else of a StationConfig goes into its JSON ``config``
_COLUMNS = ("name", "kind", "driver", "location", "enabled")

#: the packages whose import registers the real drivers (``lsl``; the adapters ``ftms``, ``hrs``, ``sciencemode``)
DRIVER_MODULES = ("backend.drivers.lsl", "backend.drivers.adapters")
_drivers_loaded = False
_drivers_lock = threading.Lock()


def load_drivers() -> tuple[str, ...]:
    """Import the real drivers once, so that they register themselves (``register_driver``, ``register_probe``).

    Only when a station needs one (a configuration naming a driver other than ``sim``): a service with only
    simulated stations never imports pylsl or bleak.  A driver whose import fails (a missing library) is left
    out, said in the log, and a station using it is ``offline``.  Returns the drivers registered."""
    global _drivers_loaded
    import importlib

    with _drivers_lock:
        if not _drivers_loaded:
            _drivers_loaded = True
            for module in DRIVER_MODULES:
                try:
                    importlib.import_module(module)
                except Exception:  # one driver's missing library must not stop the service
                    log.exception("driver package %s could not be loaded; its stations stay offline", module)
    return registered_drivers()


@lru_cache(maxsize=None)
def kind_info(kind: str) -> StationInfo:
    """What a station of ``kind`` offers (streams, channels, actuators): its simulated twin's, built once."""
    preset = next((p for p in sim_presets.all_presets() if p.station == kind), None)
    if preset is None:
        raise KeyError(f"unknown station kind {kind!r}")
    station = preset.make_station(0, dict(preset.patient))
    try:
        return station.info
    finally:
        stop = getattr(station, "stop", None)
        if callable(stop):
            try:
                stop()
            except Exception:  # noqa: BLE001 - a throw-away twin
                pass


def kinds() -> list[str]:
    """Every station kind (one per simulated twin), sorted."""
    return sorted({p.station for p in sim_presets.all_presets()})


def kind_protocols(kind: str) -> list[str]:
    """The protocols a station of ``kind`` runs (those of its kind's presets)."""
    return sorted({proto for p in sim_presets.all_presets() if p.station == kind for proto in p.protocols})


def preset_for(config: StationConfig, protocol: str) -> str | None:
    """The virtual patient of a session on the ``sim`` station ``config`` that names none: the station's own preset
    when it offers ``protocol``, else the first preset of the kind that does (None: none does)."""
    if config.preset is not None:
        try:
            p = sim_presets.get(config.preset)
            if protocol in p.protocols and p.station == config.kind:
                return p.id
        except KeyError:
            pass
    return next((p.id for p in sim_presets.all_presets() if p.station == config.kind and protocol in p.protocols),
                None)


def default_configs() -> list[StationConfig]:
    """The default configuration: one simulated station per kind, named after its kind (as revision 0004)."""
    return [StationConfig(name=k, kind=k, driver="sim", location=f"simulated {k}") for k in kinds()]


def to_config(row: StationRow) -> StationConfig:
    return StationConfig.model_validate({**(row.config or {}), **{c: getattr(row, c) for c in _COLUMNS}})


def _row_values(config: StationConfig) -> dict[str, Any]:
    data = config.model_dump(mode="json")
    return {**{c: data.pop(c) for c in _COLUMNS}, "config": data}


class StationStore:
    """The configured stations of one service (database rows, mirrored in memory; writes go through here)."""

    def __init__(self, factory: sessionmaker[Session]) -> None:
        self.factory = factory
        self._lock = threading.Lock()
        self._configs: dict[str, StationConfig] = {}
        self._loaded = False
        #: the connection checks of GET /stations/{name}/health, each real station's in a thread of its own
        self.checks = HealthChecks(self.health)

    # -- reading ---------------------------------------------------------------------------------------
    def load(self, *, seed_defaults: bool = True) -> None:
        """Read every station from the database (seeding the default configuration into an empty table)."""
        with self.factory() as db:
            rows = list(db.scalars(select(StationRow).order_by(StationRow.id)))
            if not rows and seed_defaults:
                for cfg in default_configs():
                    db.add(StationRow(**_row_values(cfg)))
                db.commit()
                log.info("no station configured: the simulated default stations were created")
                rows = list(db.scalars(select(StationRow).order_by(StationRow.id)))
            configs: dict[str, StationConfig] = {}
            for row in rows:
                try:
                    configs[row.name] = to_config(row)
                except ValidationError:  # a row written by a newer version, or by hand: skipped, said loudly
                    log.exception("station %r could not be read; it is left out", row.name)
        if any(c.driver != "sim" for c in configs.values()):
            load_drivers()
        with self._lock:
            self._configs = configs
            self._loaded = True

    def _ensure(self) -> None:
        if not self._loaded:
            self.load()

    def all(self) -> list[StationConfig]:
        self._ensure()
        with self._lock:
            return list(self._configs.values())

    def names(self) -> list[str]:
        """The names of every configured station, from memory (the e-stop reads them; the database only if the
        service never loaded them, as when a manager is used without the app's start-up)."""
        self._ensure()
        with self._lock:
            return list(self._configs)

    def get(self, name: str) -> StationConfig | None:
        self._ensure()
        with self._lock:
            return self._configs.get(name)

    def default_for_kind(self, kind: str) -> StationConfig | None:
        """The default station of ``kind``: the station named after the kind when it is enabled, else the first
        enabled one of that kind configured (None: there is none)."""
        configs = [c for c in self.all() if c.kind == kind and c.enabled]
        return next((c for c in configs if c.name == kind), configs[0] if configs else None)

    # -- checking --------------------------------------------------------------------------------------
    def problems(self, config: StationConfig) -> list[tuple[str, str]]:
        """What does not fit in ``config`` (``(field, message)``; empty: it may be stored)."""
        if config.kind not in kinds():
            return [("kind", f"unknown kind {config.kind!r} (one of {', '.join(kinds())})")]
        found: list[tuple[str, str]] = []
        drivers = ("sim", *(load_drivers() if config.driver != "sim" else registered_drivers()))
        if config.driver not in drivers:
            found.append(("driver", f"driver {config.driver!r} is not installed (installed: {', '.join(drivers)})"))
        if config.preset is not None:
            try:
                p = sim_presets.get(config.preset)
                if p.station != config.kind:
                    found.append(("preset", f"preset {config.preset} is a virtual patient of a {p.station} station, "
                                  f"not of a {config.kind} one"))
            except KeyError:
                found.append(("preset", f"unknown preset {config.preset!r}"))
        found += check_against_kind(config, kind_info(config.kind))
        return found

    # -- writing (the caller commits) -------------------------------------------------------------------
    def create(self, db: Session, config: StationConfig, user_id: int | None) -> None:
        db.add(StationRow(**_row_values(config), updated_by=user_id))
        db.flush()

    def replace(self, db: Session, name: str, config: StationConfig, user_id: int | None) -> None:
        row = db.scalar(select(StationRow).where(StationRow.name == name))
        if row is None:
            raise KeyError(name)
        for key, value in _row_values(config).items():
            setattr(row, key, value)
        row.updated_by = user_id
        db.flush()

    def delete(self, db: Session, name: str) -> None:
        row = db.scalar(select(StationRow).where(StationRow.name == name))
        if row is not None:
            db.delete(row)
            db.flush()

    def committed(self) -> None:
        """Re-read after a committed write (the in-memory copy follows the database)."""
        self.load(seed_defaults=False)

    # -- the connection check ----------------------------------------------------------------------------
    def health(self, config: StationConfig, *, in_use: bool = False) -> StationHealth:
        """The connection check of ``config``: the kind's expected streams against what the driver reports.

        ``sim``: every stream connected at its nominal rate.  A real driver: its probe
        (:func:`~backend.domain.devices.station_config.register_probe`) when it has one; else, when the station is
        not in use, one of its station objects is built and its ``health()`` read (and the object stopped); else
        the driver cannot report (``checked: false``)."""
        info = kind_info(config.kind)
        if config.driver == "sim":
            return assess(config, info, simulated_health(config, info))
        load_drivers()
        factory = driver_factory(config.driver)
        probe = driver_probe(config.driver)
        if factory is None and probe is None:
            return StationHealth(ready=False, checked=True, driver=config.driver,
                                 problems=[f"driver {config.driver!r} is not installed"])
        reported: list[StreamHealth] | None = None
        try:
            if probe is not None:
                reported = list(probe(config, info))
            elif factory is not None and not in_use:
                station = factory(config, info, {})
                try:
                    health = getattr(station, "health", None)
                    reported = list(health()) if callable(health) else None
                finally:
                    try:
                        station.stop()
                    except Exception:  # noqa: BLE001 - the check's own station object
                        pass
        except Exception as exc:  # a driver failing its check is a finding, not a 500
            log.exception("connection check of station %s failed", config.name)
            return StationHealth(ready=False, checked=True, driver=config.driver,
                                 problems=[f"the connection check of driver {config.driver!r} failed: {exc}"])
        return assess(config, info, reported)


    def health_now(self, config: StationConfig, *, in_use: bool = False) -> StationHealth:
        """The connection check for ``GET /stations/{name}/health``, without holding the caller's thread for a
        probe: :class:`HealthChecks` (a simulated station's is computed at once, as in :meth:`health`)."""
        if config.driver == "sim":
            return self.health(config, in_use=in_use)
        return self.checks.get(config, in_use=in_use)


#: a finished connection check is answered again for this long (s): the panels refresh every 3 s and an LSL probe
#: takes 1-2.4 s (12 s for a process's first resolve), so one check serves every open page
CHECK_FRESH_S = 5.0
#: how long a request waits for the check it started before it answers with the last result or "checking" (a
#: probe that answers at once, a fake driver's or an adapter's, is still answered in the same request)
CHECK_WAIT_S = 0.25


@dataclass
class _Check:
    key: str
    result: StationHealth | None = None
    at: float = 0.0
    running: bool = False
    done: threading.Event = field(default_factory=threading.Event)


class HealthChecks:
    """Connection checks of real stations off the web process's worker threads.

    An LSL probe resolves the streams with timeouts and measures them for a second: 2-12 s in a web worker
    thread (FastAPI runs a plain ``def`` route in a shared pool of 40), so a few open pages or a client polling
    in parallel would hold every worker.  Here each station's check runs in a small thread of its own, one at a
    time: a request answers at once with the last result while it is younger than :data:`CHECK_FRESH_S`, else
    starts a check (unless one runs), waits for it at most :data:`CHECK_WAIT_S`, and answers with its result,
    the last one, or "checking" (``checked: false``, the problem saying so) before the first.  A changed
    configuration is a new check.  The start's own check (``SessionManager._check_connected``) stays blocking:
    a start must be judged on a check made for it."""

    def __init__(self, run: Callable[..., StationHealth]) -> None:
        self._run = run
        self._lock = threading.Lock()
        self._checks: dict[str, _Check] = {}
        #: how many checks were started (tests: parallel requests share one)
        self.started = 0

    def get(self, config: StationConfig, *, in_use: bool = False) -> StationHealth:
        key = config.model_dump_json()
        now = time.monotonic()
        with self._lock:
            c = self._checks.get(config.name)
            if c is None or c.key != key:
                c = self._checks[config.name] = _Check(key)
            if c.result is not None and now - c.at < CHECK_FRESH_S:
                return c.result
            if not c.running:
                c.running = True
                c.done = threading.Event()
                self.started += 1
                threading.Thread(target=self._check, args=(c, config, in_use), daemon=True,
                                 name=f"station-check-{config.name}").start()
            done = c.done
        done.wait(CHECK_WAIT_S)
        with self._lock:
            result = c.result
        if result is not None:
            return result
        return StationHealth(ready=False, checked=False, checking=True, driver=config.driver,
                             problems=[f"checking the connection of station {config.name}: the result comes in a "
                                       "few seconds"])

    def _check(self, c: _Check, config: StationConfig, in_use: bool) -> None:
        try:
            result = self._run(config, in_use=in_use)
        except Exception as exc:  # health() answers a driver's failure itself; this is anything else
            log.exception("connection check of station %s failed", config.name)
            result = StationHealth(ready=False, checked=True, driver=config.driver,
                                   problems=[f"the connection check failed: {exc}"])
        with self._lock:
            c.result, c.at, c.running = result, time.monotonic(), False
            c.done.set()


def config_from(data: dict[str, Any]) -> StationConfig:
    """A StationConfig from a request's JSON (pydantic ValidationError on a bad field)."""
    return StationConfig.model_validate(data)


def as_dicts(configs: Iterable[StationConfig]) -> list[dict[str, Any]]:
    return [c.model_dump(mode="json") for c in configs]

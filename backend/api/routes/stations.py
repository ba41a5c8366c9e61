"""Stations: the configured station instances (issue 13, item 1), their connection check, their own stop and re-arm.

- everyone logged in reads them (``GET /stations``, ``GET /stations/{name}``, ``GET /stations/{name}/health``);
- an admin creates, replaces, changes, enables, disables and deletes them (audited: ``station_create``,
  ``station_update``, ``station_delete``); a configuration that does not fit its kind is a field-level 422;
  while a session runs on a station only its location and its enabled flag may change (409 naming the holder);
- ``POST /stations/{name}/stop`` is the station's own stop, open to everyone as the e-stop is (it only makes
  things safe): that station's actuators safe, its session ended, the station latched; other stations go on;
- a clinician or an admin re-arms a latched station (``POST /stations/{name}/rearm``).
"""

from __future__ import annotations

import time
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Request, Response, status
from pydantic import ValidationError
from sqlalchemy import select

from backend.api.deps import Admin, AnyUser, Clinical, ManagerDep, SessionDep, audit
from backend.api.errors import field_errors
from backend.api.schemas.stations import StationHealth, StationHolder, StationOut, StationPatch, StationStopOut
from backend.domain.devices.station_config import StationConfig, driver_factory
from backend.domain.runner.lifecycle import SessionState
from backend.services.session_manager import Conflict, SessionManager
from backend.services.stations import kind_protocols
from backend.storage.models import SessionEvent, TrainingSession, User

router = APIRouter(prefix="/stations", tags=["stations"])

StationName = Annotated[str, Path(min_length=1, max_length=64, description="the station's name")]

#: what may change while a session runs on the station
_CHANGEABLE_IN_USE = {"location", "enabled"}


def _state(manager: SessionManager, sid: int) -> str | None:
    status_ = manager.status(sid)
    return status_["state"] if status_ else None


def station_out(config: StationConfig, manager: SessionManager, db: Any) -> StationOut:
    latch = manager.latches.get(config.name)
    h = manager.holder(config.name)
    holder = None
    if h is not None:
        username = db.scalar(select(User.username).where(User.id == h.user_id)) if h.user_id is not None else None
        holder = StationHolder(session_id=h.session_id, user_id=h.user_id, username=username,
                               state=_state(manager, h.session_id))
    offline = not config.enabled or (config.driver != "sim" and driver_factory(config.driver) is None)
    state = "latched" if latch is not None else "in_use" if holder is not None else "offline" if offline else "ready"
    data = config.model_dump(mode="json")
    return StationOut(
        name=config.name, kind=config.kind, driver=config.driver, preset=config.preset, source_id=config.source_id,
        location=config.location, enabled=config.enabled, state=state,
        session_id=holder.session_id if holder else None, holder=holder,
        mode="sim" if config.driver == "sim" else "real", latched=latch is not None,
        latch_reason=latch.reason if latch else None, latched_at=latch.at if latch else None,
        protocols=kind_protocols(config.kind), streams=data["streams"], actuators=data["actuators"],
        limits=data["limits"], options=data["options"])


def _config(manager: SessionManager, name: str) -> StationConfig:
    config = manager.station_store.get(name)
    if config is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no station named {name!r}")
    return config


def _checked(manager: SessionManager, data: dict[str, Any]) -> StationConfig:
    """A configuration from ``data``, checked against its kind: a 422 with every problem at its field."""
    try:
        config = StationConfig.model_validate(data)
    except ValidationError as exc:
        raise HTTPException(422, field_errors(exc, ("body",))) from None
    problems = manager.station_store.problems(config)
    if problems:
        raise HTTPException(422, [{"loc": ["body", *field.split(".")], "msg": msg, "type": "value_error"}
                                  for field, msg in problems])
    return config


def _refuse_in_use(manager: SessionManager, name: str, what: str) -> None:
    try:
        manager.check_free(name)
    except Conflict as exc:  # its sentence names the holding session and user
        raise HTTPException(status.HTTP_409_CONFLICT, f"cannot {what}: {exc}") from None


@router.get("", response_model=list[StationOut])
def list_stations(principal: AnyUser, db: SessionDep, manager: ManagerDep) -> list[StationOut]:
    """Every configured station with its state now and the session holding it."""
    return [station_out(c, manager, db) for c in manager.station_store.all()]


@router.post("", status_code=201, response_model=StationOut)
def create_station(body: StationConfig, principal: Admin, request: Request, db: SessionDep,
                   manager: ManagerDep) -> StationOut:
    """An admin configures a station (409 when the name is taken; 422 when it does not fit its kind)."""
    config = _checked(manager, body.model_dump(mode="json"))
    if manager.station_store.get(config.name) is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"a station named {config.name!r} exists")
    manager.station_store.create(db, config, principal.id)
    audit(db, request, principal.id, "station_create", "station", None, station=config.name,
          config=config.model_dump(mode="json"))
    db.commit()
    manager.station_store.committed()
    return station_out(config, manager, db)


@router.get("/{name}", response_model=StationOut)
def read_station(name: StationName, principal: AnyUser, db: SessionDep, manager: ManagerDep) -> StationOut:
    return station_out(_config(manager, name), manager, db)


def _update(manager: SessionManager, db: Any, request: Request, principal: Any, name: str,
            data: dict[str, Any]) -> StationOut:
    old = _config(manager, name)
    if data.get("name", name) != name:
        raise HTTPException(422, [{"loc": ["body", "name"], "type": "value_error",
                                   "msg": "a station's name does not change: create a new station"}])
    config = _checked(manager, {**data, "name": name})
    before, after = old.model_dump(mode="json"), config.model_dump(mode="json")
    changed = sorted(k for k in after if before.get(k) != after.get(k))
    if set(changed) - _CHANGEABLE_IN_USE:
        _refuse_in_use(manager, name, f"change {', '.join(sorted(set(changed) - _CHANGEABLE_IN_USE))} of "
                       f"station {name} while a session runs on it")
    manager.station_store.replace(db, name, config, principal.id)
    audit(db, request, principal.id, "station_update", "station", None, station=name,
          changes={k: {"from": before.get(k), "to": after.get(k)} for k in changed})
    db.commit()
    manager.station_store.committed()
    return station_out(config, manager, db)


@router.put("/{name}", response_model=StationOut)
def replace_station(name: StationName, body: StationConfig, principal: Admin, request: Request, db: SessionDep,
                    manager: ManagerDep) -> StationOut:
    """An admin replaces a station's whole configuration (the name in the body is the path's)."""
    return _update(manager, db, request, principal, name, body.model_dump(mode="json"))


@router.patch("/{name}", response_model=StationOut)
def patch_station(name: StationName, body: StationPatch, principal: Admin, request: Request, db: SessionDep,
                  manager: ManagerDep) -> StationOut:
    """An admin changes some fields of a station (``{"enabled": false}`` disables it)."""
    old = _config(manager, name).model_dump(mode="json")
    return _update(manager, db, request, principal, name,
                   {**old, **body.model_dump(mode="json", exclude_unset=True)})


@router.post("/{name}/enable", response_model=StationOut)
def enable_station(name: StationName, principal: Admin, request: Request, db: SessionDep,
                   manager: ManagerDep) -> StationOut:
    return _update(manager, db, request, principal, name,
                   {**_config(manager, name).model_dump(mode="json"), "enabled": True})


@router.post("/{name}/disable", response_model=StationOut)
def disable_station(name: StationName, principal: Admin, request: Request, db: SessionDep,
                    manager: ManagerDep) -> StationOut:
    """No new session starts on a disabled station (a running one goes on to its end)."""
    return _update(manager, db, request, principal, name,
                   {**_config(manager, name).model_dump(mode="json"), "enabled": False})


@router.delete("/{name}", status_code=204, response_class=Response)
def delete_station(name: StationName, principal: Admin, request: Request, db: SessionDep,
                   manager: ManagerDep) -> Response:
    """An admin removes a station (409 while a session runs on it); its sessions keep its name."""
    config = _config(manager, name)
    _refuse_in_use(manager, name, f"delete station {name}")
    manager.station_store.delete(db, name)
    audit(db, request, principal.id, "station_delete", "station", None, station=name,
          config=config.model_dump(mode="json"))
    db.commit()
    manager.station_store.committed()
    return Response(status_code=204)


@router.get("/{name}/health", response_model=StationHealth)
def station_health(name: StationName, principal: AnyUser, manager: ManagerDep) -> StationHealth:
    """The connection check: the streams the station's kind expects against the connected ones, each with its
    health; ``ready`` when nothing is missing or wrong (``problems`` name the stream).  While a session runs on
    the station, the health its own inlets measure (its live frames, about once a second; ``session_id`` says
    which), not a second probe beside it.  A real station's check runs off the request (``HealthChecks``): the
    answer is the last check's while it is a few seconds old, else the new one's if it comes within 0.25 s, else
    the last one or "checking" (``checked: false``)."""
    config = _config(manager, name)
    running = manager.running_health(name)
    if running is not None:
        return running
    # a real driver's probe takes seconds: it runs in the station's own check thread, not this worker's
    return manager.station_store.health_now(config, in_use=manager.holder(name) is not None)


@router.post("/{name}/stop", response_model=StationStopOut)
def stop_station(name: StationName, principal: AnyUser, request: Request, db: SessionDep,
                 manager: ManagerDep) -> StationStopOut:
    """This station's actuators safe, its running session ended (reason ``estop``), the station latched until a
    person re-arms it.  Open to every user, as the e-stop.  Answers once the stopped sessions have ended (at most
    5 s)."""
    _config(manager, name)
    stopped = manager.stop_station(name, principal.id)
    deadline = time.monotonic() + 5.0
    states = {sid: _state(manager, sid) for sid in stopped}
    while any(not SessionState(s).ended for s in states.values() if s) and time.monotonic() < deadline:
        time.sleep(0.01)
        states = {sid: _state(manager, sid) for sid in stopped}
    for sid in stopped:
        db.add(SessionEvent(session_id=sid, kind="estop", message=f"station {name} stopped", user_id=principal.id,
                            data={"station": name, "scope": "station"}))
    audit(db, request, principal.id, "station_stop", "station", None, station=name, stopped_sessions=stopped)
    db.commit()
    return StationStopOut(name=name, stopped_sessions=stopped, session_states=states,
                          latched=name in manager.latches)


@router.post("/{name}/rearm")
def rearm(name: StationName, principal: Clinical, request: Request, db: SessionDep,
          manager: ManagerDep) -> dict[str, Any]:
    """A person confirms the station is safe again after a fault, an e-stop or a station stop."""
    if manager.station_store.get(name) is None and name not in manager.latches:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no station named {name!r}")
    # running = not yet ended (an e-stopped session whose process still finishes its results is not running)
    running = manager.running_on(name)
    if running:
        raise HTTPException(status.HTTP_409_CONFLICT, f"sessions {running} still running on {name}")
    latch = manager.rearm(name)
    if latch is None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"station {name} is not latched")
    audit(db, request, principal.id, "station_rearm", "station", None, station=name, reason=latch.reason)
    if latch.session_id is not None and db.get(TrainingSession, latch.session_id) is not None:
        db.add(SessionEvent(session_id=latch.session_id, kind="command", message=f"station {name} re-armed",
                            user_id=principal.id, data={"latch_reason": latch.reason}))
    db.commit()
    return {"name": name, "latched": False, "cleared": latch.reason}

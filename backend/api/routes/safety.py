"""Emergency stop and alarms (a station's own stop and its re-arm: ``routes/stations.py``)."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.responses import JSONResponse
from sqlalchemy import select
from starlette.routing import Route

from backend.api.deps import (AnyUser, Principal, SessionDep, _token_from, client_of,
                              principal_from)
from backend.api.estop_journal import EstopRecord
from backend.api.schemas.common import DbId, as_utc
from backend.core.security import token_hash
from backend.storage.models import SessionEvent

router = APIRouter(tags=["safety"])


#: the states in which a stopped session has been acted on (its loop ended, its actuators safe)
_ENDED = {"aborted", "completed", "faulted", "interrupted"}


async def estop_principal(request: Request) -> Principal:
    """Who pressed: from the auth cache, a stale entry included (stopping is always safe); a token the cache does not
    know is checked through the e-stop journal's own connection in its own executor, never the request pool."""
    token, via_cookie = _token_from(request)
    if not token:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "not authenticated", {"WWW-Authenticate": "Bearer"})
    app = request.app
    idle = app.state.settings.session_idle_timeout_s
    digest = token_hash(token)
    auth = app.state.auth_cache.get(digest, idle, allow_stale=True)
    if auth is None:
        journal = app.state.estop_journal
        auth = await asyncio.get_running_loop().run_in_executor(
            journal.auth_executor, journal.validate_token, app.state.auth_cache, digest, idle)
    return principal_from(request, auth, via_cookie)


EstopUser = Annotated[Principal, Depends(estop_principal)]


@router.post("/estop")
async def estop(principal: EstopUser, request: Request) -> dict[str, Any]:
    """Every actuator to its safe state, every running session aborted (reason ``estop``), every station latched.

    Any authenticated user may press it.  Runs on the event loop and waits for nothing else: no database connection
    and no worker thread.  The action comes first; the record (a session event per stopped session, an audit entry)
    is handed to the e-stop journal, which writes it right after (``backend/api/estop_journal.py``).  The answer
    comes once every stopped session has left its running state (at most 5 s), with ``acted_ms``: from the press
    to that moment.  Requests are served by :func:`estop_fast_path` (this route documents the API).
    """
    return await _estop(principal, request)


async def _estop(principal: Principal, request: Request) -> dict[str, Any]:
    t0 = time.perf_counter()
    manager = request.app.state.manager
    stopped = manager.estop(principal.id)
    latched = sorted(manager.latches)
    request.app.state.estop_journal.submit(EstopRecord(principal.id, client_of(request), stopped, latched))
    deadline = t0 + 5.0
    states: dict[int, str | None] = {}
    while True:
        states = {sid: _state(manager, sid) for sid in stopped}
        if all(s in _ENDED for s in states.values()) or time.perf_counter() > deadline:
            break
        await asyncio.sleep(0.002)
    return {"stopped_sessions": stopped, "latched_stations": latched, "session_states": states,
            "acted_ms": round((time.perf_counter() - t0) * 1000, 3)}


async def estop_fast_path(request: Request) -> JSONResponse:
    """``POST /estop`` as a plain Starlette endpoint, ahead of FastAPI's routes: app-wide FastAPI dependencies
    (a sync one runs in the request threadpool) cannot put the e-stop behind other work."""
    principal = await estop_principal(request)
    return JSONResponse(await _estop(principal, request))


def install_fast_path(app: Any, prefix: str) -> None:
    """Serve ``POST {prefix}/estop`` with :func:`estop_fast_path` (the FastAPI route stays for the OpenAPI schema)."""
    app.router.routes.insert(0, Route(f"{prefix}/estop", estop_fast_path, methods=["POST"], name="estop_fast_path"))


def _state(manager: Any, sid: int) -> str | None:
    status_ = manager.status(sid)
    return status_["state"] if status_ else None


@router.get("/alarms")
def alarms(principal: AnyUser, db: SessionDep, limit: int = 50) -> list[dict[str, Any]]:
    rows = db.scalars(select(SessionEvent).where(SessionEvent.kind.in_(["alarm", "estop"]))
                      .order_by(SessionEvent.id.desc()).limit(min(max(limit, 1), 500)))
    rows = list(rows)
    acked = {e.data.get("alarm_id") for e in db.scalars(select(SessionEvent).where(
        SessionEvent.kind == "alarm_ack", SessionEvent.session_id.in_({e.session_id for e in rows})))}
    return [{"id": e.id, "session_id": e.session_id, "at": as_utc(e.at).isoformat(), "t_s": e.t_s, "kind": e.kind,
             "message": e.message, "level": e.data.get("level", "high"), "code": e.data.get("code"),
             "acknowledged": e.id in acked} for e in rows]




@router.post("/alarms/{event_id}/ack")
def acknowledge_alarm(event_id: DbId, principal: AnyUser, db: SessionDep) -> dict[str, Any]:
    """A person acknowledges an alarm; recorded as a session event with who and when (audited)."""
    alarm = db.get(SessionEvent, event_id)
    if alarm is None or alarm.kind not in ("alarm", "estop"):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no alarm {event_id}")
    done = db.scalar(select(SessionEvent).where(SessionEvent.session_id == alarm.session_id,
                                                SessionEvent.kind == "alarm_ack",
                                                SessionEvent.message == f"alarm {event_id} acknowledged"))
    if done is None:
        db.add(SessionEvent(session_id=alarm.session_id, kind="alarm_ack", message=f"alarm {event_id} acknowledged",
                            user_id=principal.id, data={"alarm_id": event_id, "alarm": alarm.message}))
        db.commit()
    return {"id": event_id, "acknowledged": True}

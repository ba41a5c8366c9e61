"""Emergency stop and re-arming of latched stations."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from sqlalchemy import select

from backend.api.deps import AnyUser, Clinical, ManagerDep, SessionDep, audit
from backend.api.schemas.common import DbId
from backend.storage.models import SessionEvent, TrainingSession

router = APIRouter(tags=["safety"])


@router.post("/estop")
def estop(principal: AnyUser, request: Request, db: SessionDep, manager: ManagerDep) -> dict[str, Any]:
    """Every actuator to its safe state, every running session aborted (reason ``estop``), every station latched.

    Any authenticated user may press it.
    """
    stopped = manager.estop(principal.id)
    for sid in stopped:
        db.add(SessionEvent(session_id=sid, kind="estop", message="emergency stop", user_id=principal.id))
    audit(db, request, principal.id, "estop", None, None, sessions=stopped)
    db.commit()
    for sid in stopped:
        manager.wait(sid, 5)
    return {"stopped_sessions": stopped, "latched_stations": sorted(manager.latches)}


@router.get("/stations")
def stations(principal: AnyUser, manager: ManagerDep) -> list[dict[str, Any]]:
    kinds = sorted(set(manager.stations.modes) | set(manager.latches))
    return [{"name": k, "mode": manager.stations.mode(k),
             "latched": k in manager.latches,
             "latch_reason": manager.latches[k].reason if k in manager.latches else None} for k in kinds]


@router.post("/stations/{name}/rearm")
def rearm(name: str, principal: Clinical, request: Request, db: SessionDep, manager: ManagerDep) -> dict[str, Any]:
    """A person confirms the station is safe again after a fault or an e-stop."""
    running = [sid for sid, r in manager.runners.items() if not r.done and manager.session_station.get(sid) == name]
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


@router.get("/alarms")
def alarms(principal: AnyUser, db: SessionDep, limit: int = 50) -> list[dict[str, Any]]:
    rows = db.scalars(select(SessionEvent).where(SessionEvent.kind.in_(["alarm", "estop"]))
                      .order_by(SessionEvent.id.desc()).limit(min(max(limit, 1), 500)))
    rows = list(rows)
    acked = {e.data.get("alarm_id") for e in db.scalars(select(SessionEvent).where(
        SessionEvent.kind == "alarm_ack", SessionEvent.session_id.in_({e.session_id for e in rows})))}
    return [{"id": e.id, "session_id": e.session_id, "at": e.at.isoformat(), "t_s": e.t_s, "kind": e.kind,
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

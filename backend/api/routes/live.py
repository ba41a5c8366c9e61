"""The live WebSocket and the patient display's read-only view of its one session."""

from __future__ import annotations

import asyncio
from datetime import datetime, timezone
from typing import Any

from fastapi import APIRouter, HTTPException, WebSocket, WebSocketDisconnect, status
from sqlalchemy import select

from backend.api.deps import SESSION_COOKIE, ManagerDep, SessionDep, authenticate_token
from backend.core.security import token_hash
from backend.storage.models import DisplayToken, TrainingSession

router = APIRouter(tags=["live"])

#: what a patient display may see of a frame (no patient identity, no raw device data beyond what it shows)
DISPLAY_KEYS = ("type", "session_id", "t_s", "wall_time_s", "sample_wall_time_s", "state", "phase",
                "phase_elapsed_s", "phase_duration_s", "patient_view", "display")


def display_token_session(db, token: str) -> int | None:  # noqa: ANN001
    row = db.scalar(select(DisplayToken).where(DisplayToken.token_hash == token_hash(token)))
    if row is None:
        return None
    exp = row.expires_at if row.expires_at.tzinfo else row.expires_at.replace(tzinfo=timezone.utc)
    if exp <= datetime.now(timezone.utc):
        return None
    return row.session_id


def display_frame(frame: dict[str, Any]) -> dict[str, Any]:
    out = {k: frame.get(k) for k in DISPLAY_KEYS}
    out["display"] = frame.get("live", {}).get("display")
    return out


@router.get("/display/{token}/session")
def display_session(token: str, db: SessionDep, manager: ManagerDep) -> dict[str, Any]:
    """Read-only, for the patient display: the session its token was issued for, without patient identity."""
    session_id = display_token_session(db, token)
    if session_id is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "display link expired or unknown")
    s = db.get(TrainingSession, session_id)
    assert s is not None
    live = manager.status(session_id)
    definition = manager.protocols.protocols.get(s.protocol)
    phases = []
    if definition is not None:
        phases = [{"name": p.name, "title": p.title, "duration_s": p.duration_s, "patient_view": p.patient_view}
                  for p in definition.phases(definition.parse_params(s.params))]
    return {"session_id": session_id, "protocol": s.protocol, "state": live["state"] if live else s.state,
            "phase": live["phase"] if live else s.phase, "phases": phases}


@router.websocket("/ws/sessions/{session_id}")
async def live_ws(websocket: WebSocket, session_id: int) -> None:
    app = websocket.app
    token = websocket.query_params.get("token")
    display_only = False
    with app.state.session_factory() as db:
        allowed = False
        if token:
            auth = authenticate_token(db, app.state.settings, token)
            if auth is not None:
                allowed = True
            elif display_token_session(db, token) == session_id:
                allowed, display_only = True, True
        else:
            cookie = websocket.cookies.get(SESSION_COOKIE)
            origin = websocket.headers.get("origin")
            host = websocket.headers.get("host")
            same_origin = origin is None or origin.split("://", 1)[-1] == host
            if cookie and same_origin and authenticate_token(db, app.state.settings, cookie) is not None:
                allowed = True
        exists = db.get(TrainingSession, session_id) is not None
    # accept, then close with a reason code: a close before accept reaches a browser as a bare 1006, which a client
    # cannot tell from a network drop
    await websocket.accept()
    if not allowed or not exists:
        await websocket.close(code=4401 if not allowed else 4404)
        return
    hub = app.state.live_hub
    q = hub.subscribe(session_id)
    try:
        while True:
            try:
                frame = await asyncio.wait_for(q.get(), timeout=5.0)
            except asyncio.TimeoutError:
                await websocket.send_json({"type": "heartbeat", "session_id": session_id})
                continue
            await websocket.send_json(display_frame(frame) if display_only else frame)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        hub.unsubscribe(session_id, q)

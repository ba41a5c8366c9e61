"""The live WebSocket, its tickets, and the patient display's read-only view of its one session.

Authentication of ``WS /ws/sessions/{id}``, in this order:

* ``?ticket=``: a single-use ticket from ``POST /ws-ticket`` (valid 30 s, one connection), what the dashboard
  uses, so that the login token never appears in a URL (URLs end up in logs and browser history);
* ``?token=``: a login token (scripts; kept for compatibility, the access log redacts it) or a patient-display
  token of that session (read-only frames without patient identity);
* the session cookie, only from the same origin, scheme included (``Origin`` must be ``http(s)://<Host>``).

Every open socket is registered in the live hub with its credential; when the credential ends (logout, password
change, deactivation, display-link expiry) the socket is closed with code 4401 and the reason ("session ended",
"link expired"), at once for revocations through the API and within :data:`backend.api.live.RECHECK_S` seconds
otherwise (the hub's watcher asks :func:`still_valid`).  Opening a live view is audited (``live_view``,
``display_view``).

Messages: ``{"type": "channels", ...}`` first (the session's channel descriptors, once the run has started),
then ``{"type": "frame", ...}`` and ``{"type": "heartbeat"}`` (docs/frontend.md, "Live messages").
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Any

from fastapi import APIRouter, HTTPException, Request, WebSocket, WebSocketDisconnect, status
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.api.deps import SESSION_COOKIE, CurrentUser, ManagerDep, SessionDep, authenticate_token
from backend.api.deps import _is_trusted  # the same proxy test as client_of
from backend.api.live import (
    CLOSE_SEND_FAILED,
    ENDED_STATES,
    LINK_EXPIRED,
    SESSION_ENDED,
    TICKET_TTL_S,
    LiveClosed,
    LiveConnection,
    is_channels,
)
from backend.api.routes.audit import audit_read
from backend.api.schemas.common import DbId
from backend.core.security import token_hash
from backend.core.settings import Settings
from backend.storage.models import AuthSession, DisplayToken, TrainingSession

router = APIRouter(tags=["live"])

#: a viewer with no message for this long gets a heartbeat (s)
HEARTBEAT_S = 5.0

#: what a patient display may see of a frame (no patient identity, no raw device data beyond what it shows)
DISPLAY_KEYS = ("type", "session_id", "t_s", "wall_time_s", "sample_wall_time_s", "state", "phase",
                "phase_elapsed_s", "phase_duration_s", "patient_view", "display")


def _aware(dt: datetime) -> datetime:
    return dt if dt.tzinfo else dt.replace(tzinfo=timezone.utc)


def expired_display_link(app: Any, token: str, session_id: int) -> bool:
    """Blocking: whether ``token`` is this session's display link that has expired (the display then says
    "Link expired", as it does when the link expires while it is open, not "not authenticated")."""
    with app.state.session_factory() as db:
        row = db.scalar(select(DisplayToken).where(DisplayToken.token_hash == token_hash(token)))
        return row is not None and row.session_id == session_id and \
            _aware(row.expires_at) <= datetime.now(timezone.utc)


def display_token_row(db: Session, token: str) -> DisplayToken | None:
    """The display token's row while it has not expired."""
    row = db.scalar(select(DisplayToken).where(DisplayToken.token_hash == token_hash(token)))
    if row is None or _aware(row.expires_at) <= datetime.now(timezone.utc):
        return None
    return row


def display_token_session(db: Session, token: str) -> int | None:
    row = display_token_row(db, token)
    return row.session_id if row is not None else None


#: what the patient display may show of a VO2 session's live part: the 20 s average and its goal (issue 18, found 9)
DISPLAY_VO2_KEYS = ("average_ml_min", "reference_ml_min")


def display_frame(frame: Mapping[str, Any]) -> dict[str, Any]:
    out = {k: frame.get(k) for k in DISPLAY_KEYS}
    live = frame.get("live") or {}
    out["display"] = live.get("display")
    vo2 = live.get("vo2")
    if isinstance(vo2, dict):
        out["vo2"] = {k: vo2.get(k) for k in DISPLAY_VO2_KEYS}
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
        # kind and role let the display word the phase for the patient and keep baseline (A) phases free of feedback
        phases = [{"name": p.name, "title": p.title, "duration_s": p.duration_s, "patient_view": p.patient_view,
                   "kind": p.kind, "role": p.role}
                  for p in definition.phases(definition.parse_params(s.params))]
    return {"session_id": session_id, "protocol": s.protocol, "state": live["state"] if live else s.state,
            "phase": live["phase"] if live else s.phase, "phases": phases}


class TicketOut(BaseModel):
    ticket: str
    expires_in_s: float


@router.post("/ws-ticket", response_model=TicketOut, status_code=201)
def ws_ticket(principal: CurrentUser, request: Request) -> TicketOut:
    """A single-use ticket for one live WebSocket of the caller (``?ticket=``), valid 30 s; it belongs to the
    caller's login session, and ends with it."""
    ticket = request.app.state.live_hub.tickets.issue(principal.id, principal.auth.id)
    return TicketOut(ticket=ticket, expires_in_s=TICKET_TTL_S)


@dataclass
class Grant:
    """Who may watch: a login (user and auth session) or a display token, with its hard deadline."""

    user_id: int | None
    auth_session_id: int | None = None
    display_token_id: int | None = None
    expires_at: float | None = None

    @property
    def display_only(self) -> bool:
        return self.display_token_id is not None


def _auth_grant(auth: Any) -> Grant:  # an AuthSession row or the auth cache's AuthInfo
    return Grant(user_id=auth.user_id, auth_session_id=auth.id, expires_at=_aware(auth.expires_at).timestamp())


def _auth_session_alive(row: AuthSession | None, settings: Settings, now: datetime) -> bool:
    return (row is not None and not row.revoked and row.user.active and now < _aware(row.expires_at)
            and now - _aware(row.last_seen_at) <= timedelta(seconds=settings.session_idle_timeout_s))


def same_origin(websocket: WebSocket, settings: Settings) -> bool:
    """``Origin`` is this server's own origin, scheme included (``https://host`` for ``wss``).  No Origin at all
    (not a browser) passes: the check is against other pages in a browser, which always send one."""
    origin = websocket.headers.get("origin")
    if origin is None:
        return True
    scheme = "https" if websocket.url.scheme == "wss" else "http"
    forwarded = websocket.headers.get("x-forwarded-proto")
    peer = websocket.client.host if websocket.client else ""
    if forwarded and settings.trusted_proxies and _is_trusted(peer, settings.trusted_proxies):
        scheme = "https" if forwarded.split(",")[0].strip().lower() in ("https", "wss") else "http"
    host = websocket.headers.get("host", "")
    return bool(host) and origin.lower() == f"{scheme}://{host}".lower()


def authorize(websocket: WebSocket, session_id: int) -> tuple[Grant | None, bool]:
    """Blocking (runs in a worker thread): the grant of this handshake or None, and whether the session exists.
    Audits the opening of the view."""
    app = websocket.app
    settings: Settings = app.state.settings
    params = websocket.query_params
    grant: Grant | None = None
    with app.state.session_factory() as db:
        now = datetime.now(timezone.utc)
        ticket = params.get("ticket")
        token = params.get("token")
        if ticket:
            t = app.state.live_hub.tickets.redeem(ticket)
            row = db.get(AuthSession, t.auth_session_id) if t is not None else None
            if t is not None and _auth_session_alive(row, settings, now):
                assert row is not None
                grant = _auth_grant(row)
        elif token:
            auth = authenticate_token(db, settings, token)
            if auth is not None:
                grant = _auth_grant(auth)
            else:
                row = display_token_row(db, token)
                if row is not None and row.session_id == session_id:
                    grant = Grant(user_id=None, display_token_id=row.id,
                                  expires_at=_aware(row.expires_at).timestamp())
        else:
            cookie = websocket.cookies.get(SESSION_COOKIE)
            if cookie and same_origin(websocket, settings):
                auth = authenticate_token(db, settings, cookie)
                if auth is not None:
                    grant = _auth_grant(auth)
        exists = db.get(TrainingSession, session_id) is not None
        if grant is not None and exists:
            if grant.display_only:
                audit_read(db, websocket, None, "display_view", "session", session_id,
                           dedup_key=grant.display_token_id, display_token_id=grant.display_token_id)
            else:
                audit_read(db, websocket, grant.user_id, "live_view", "session", session_id,
                           via="ticket" if ticket else "token" if token else "cookie")
            db.commit()
    return grant, exists


def still_valid(app: Any, conns: list[LiveConnection]) -> list[tuple[LiveConnection, str]]:
    """Blocking (the hub's watcher runs it in a thread): the open sockets whose credential has ended, and why."""
    settings: Settings = app.state.settings
    auth_ids = {c.auth_session_id for c in conns if c.auth_session_id is not None}
    display_ids = {c.display_token_id for c in conns if c.display_token_id is not None}
    now = datetime.now(timezone.utc)
    with app.state.session_factory() as db:
        alive_auth = {r.id for r in db.scalars(select(AuthSession).where(AuthSession.id.in_(auth_ids)))
                      if _auth_session_alive(r, settings, now)} if auth_ids else set()
        alive_display = {r.id for r in db.scalars(select(DisplayToken).where(DisplayToken.id.in_(display_ids)))
                         if _aware(r.expires_at) > now} if display_ids else set()
    ended = []
    for c in conns:
        if c.display_token_id is not None and c.display_token_id not in alive_display:
            ended.append((c, LINK_EXPIRED))
        elif c.auth_session_id is not None and c.auth_session_id not in alive_auth:
            ended.append((c, SESSION_ENDED))
    return ended


def end_of_stream(frame: Any) -> bool:
    """Whether ``frame`` is a session's final frame (a ``frame`` message in an ended state)."""
    return isinstance(frame, Mapping) and frame.get("type", "frame") == "frame" and frame.get("state") in ENDED_STATES


def end_message(session_id: int, frame: Mapping[str, Any]) -> dict[str, Any]:
    """``{"type": "end", "session_id", "state", "reason", "results"}``: sent once after the final frame."""
    return {"type": "end", "session_id": session_id, "state": frame.get("state"), "reason": frame.get("reason"),
            "results": f"/api/v1/sessions/{session_id}/results"}


@router.websocket("/ws/sessions/{session_id}")
async def live_ws(websocket: WebSocket, session_id: DbId) -> None:
    app = websocket.app
    grant, exists = await run_in_threadpool(authorize, websocket, session_id)
    # accept, then close with a reason code: a close before accept reaches a browser as a bare 1006, which a client
    # cannot tell from a network drop
    await websocket.accept()
    if grant is None or not exists:
        reason = "not authenticated" if grant is None else "no such session"
        token = websocket.query_params.get("token")
        if grant is None and token and await run_in_threadpool(expired_display_link, app, token, session_id):
            reason = LINK_EXPIRED  # expired before the display connected (or reconnected)
        await websocket.close(code=4401 if grant is None else 4404, reason=reason)
        return
    hub = app.state.live_hub
    q = hub.subscribe(session_id)
    conn = LiveConnection(session_id=session_id, queue=q, user_id=grant.user_id,
                          auth_session_id=grant.auth_session_id, display_token_id=grant.display_token_id,
                          expires_at=grant.expires_at)
    hub.register(conn, lambda conns: still_valid(app, conns))
    hub.expire()  # a credential that ends while the handshake ran
    if grant.display_only:
        q.variant, q.transform = "display", display_frame
    # the hub's fan-out writes frames to this socket itself while this handler has nothing queued (hub.direct);
    # what it queues (descriptors, the first and the final frame, a slow viewer's backlog) this handler sends
    q.sender = websocket.send_text
    sent_end = False
    try:
        while True:
            # a heartbeat after HEARTBEAT_S without any message, counted from the last send (the hub's direct sends
            # to this socket included)
            frame = await q.get(timeout=max(0.05, HEARTBEAT_S - (time.monotonic() - q.last_sent)))
            if frame is None:
                if time.monotonic() - q.last_sent < HEARTBEAT_S - 0.05:
                    continue  # frames went out directly meanwhile: no silence to fill
                await _send(q, websocket.send_json({"type": "heartbeat", "session_id": session_id}))
                continue
            # the channel descriptors (first message) carry no patient identity: a display gets them as they are;
            # the text is encoded once per message for every viewer (hub.encoded), not once per viewer
            if grant.display_only and not is_channels(frame):
                text = hub.encoded.text(frame, "display", display_frame)
            else:
                text = hub.encoded.text(frame)
            await _send(q, websocket.send_text(text))
            if not sent_end and end_of_stream(frame):
                # the end-of-stream message, once, after the session's final frame: a client needs no polling to
                # know that nothing more comes (the socket stays open; the results are ready at ``results``)
                sent_end = True
                await _send(q, websocket.send_json(end_message(session_id, frame)))
    except LiveClosed as closed:
        if closed.code != CLOSE_SEND_FAILED:  # a failed send: the client is gone, nothing to close
            try:
                await websocket.close(code=closed.code, reason=closed.reason)
            except RuntimeError:  # the client went first
                pass
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        q.sender = None
        hub.unregister(conn)
        hub.unsubscribe(session_id, q)


async def _send(q: Any, send: Any) -> None:
    """The handler's own send (``send`` is its coroutine): the viewer is busy meanwhile, so that the hub's direct
    fan-out never writes a frame ahead of one this handler is sending."""
    q.busy = True
    try:
        await send
    finally:
        q.busy = False
        q.last_sent = time.monotonic()


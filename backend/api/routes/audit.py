"""The audit log: reading it (``GET /audit``, admin only, filters and keyset paging) and auditing reads.

Reads of patient data are audited like writes (who, when, from where, what), but the dashboard reads a session
every few seconds while it is shown; :func:`audit_read` therefore writes one entry per user, action and target per
:data:`READ_DEDUP_S` (the first read of a stretch is what an auditor needs; the count of suppressed repeats is
not kept).  The de-duplication is in memory per app: a restart audits the next read again.
"""

from __future__ import annotations

import threading
import time
from datetime import datetime, timezone
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request
from pydantic import BaseModel
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.requests import HTTPConnection

from backend.api.deps import Admin, SessionDep, audit
from backend.api.schemas.common import DB_ID_MAX, UtcDateTime
from backend.storage.models import AuditEntry, User

router = APIRouter(tags=["audit"])

#: one audit entry per (user, action, target) for reads repeated within this many seconds
READ_DEDUP_S = 300.0
_MAX_REMEMBERED = 50_000
_dedup_lock = threading.Lock()


def audit_read(db: Session, request: HTTPConnection, user_id: int | None, action: str, target_type: str,
               target_id: int | None, *, dedup_key: Any = None, **detail: Any) -> bool:
    """Audit a read unless the same one was audited less than :data:`READ_DEDUP_S` ago; True when written.
    The caller commits (as with :func:`backend.api.deps.audit`)."""
    state = request.app.state
    key = (user_id, action, target_type, target_id, dedup_key)
    now = time.monotonic()
    with _dedup_lock:
        seen: dict[Any, float] | None = getattr(state, "audit_read_seen", None)
        if seen is None:
            seen = state.audit_read_seen = {}
        last = seen.get(key)
        if last is not None and now - last < READ_DEDUP_S:
            return False
        if len(seen) >= _MAX_REMEMBERED:
            old = [k for k, t in seen.items() if now - t >= READ_DEDUP_S]
            for k in old or list(seen)[: _MAX_REMEMBERED // 2]:
                del seen[k]
        seen[key] = now
    audit(db, request, user_id, action, target_type, target_id, **detail)  # type: ignore[arg-type]
    return True


def _utc(dt: datetime, name: str) -> datetime:
    """Naive means UTC (as stored); aware values are converted (SQLite compares the stored text).  A time whose
    UTC is outside years 1-9999 (``0001-01-01T00:00+01:00``) is a 422 for that field."""
    try:
        return dt.replace(tzinfo=timezone.utc) if dt.tzinfo is None else dt.astimezone(timezone.utc)
    except OverflowError:
        raise HTTPException(422, [{"loc": ["query", name], "msg": "outside the years 1 to 9999 in UTC",
                                   "type": "value_error"}]) from None


class AuditOut(BaseModel):
    id: int
    at: UtcDateTime
    user_id: int | None
    username: str | None
    action: str
    target_type: str | None
    target_id: int | None
    client: str | None
    detail: dict[str, Any]


class AuditPage(BaseModel):
    entries: list[AuditOut]
    #: pass as ``before_id`` for the next (older) page; null on the last page
    next_before_id: int | None


@router.get("/audit", response_model=AuditPage)
def read_audit(principal: Admin, request: Request, db: SessionDep,
               user_id: int | None = Query(None, ge=1, le=DB_ID_MAX),
               action: list[str] | None = Query(None, max_length=64, description="one or more actions (repeat)"),
               target_type: str | None = Query(None, max_length=32),
               target_id: int | None = Query(None, ge=0, le=DB_ID_MAX),
               client: str | None = Query(None, max_length=64),
               since: datetime | None = Query(None, description="entries at or after (RFC 3339)"),
               until: datetime | None = Query(None, description="entries before (RFC 3339)"),
               before_id: int | None = Query(None, ge=1, le=DB_ID_MAX, description="page: entries older than"),
               limit: int = Query(100, ge=1, le=1000)) -> AuditPage:
    """The audit log, newest first, filtered; keyset pages of ``limit`` entries (``next_before_id``)."""
    stmt = select(AuditEntry, User.username).outerjoin(User, User.id == AuditEntry.user_id)
    if user_id is not None:
        stmt = stmt.where(AuditEntry.user_id == user_id)
    if action:
        stmt = stmt.where(AuditEntry.action.in_(action))
    if target_type is not None:
        stmt = stmt.where(AuditEntry.target_type == target_type)
    if target_id is not None:
        stmt = stmt.where(AuditEntry.target_id == target_id)
    if client is not None:
        stmt = stmt.where(AuditEntry.client == client)
    if since is not None:
        stmt = stmt.where(AuditEntry.at >= _utc(since, "since"))
    if until is not None:
        stmt = stmt.where(AuditEntry.at < _utc(until, "until"))
    if before_id is not None:
        stmt = stmt.where(AuditEntry.id < before_id)
    rows = db.execute(stmt.order_by(AuditEntry.id.desc()).limit(limit + 1)).all()
    more = len(rows) > limit
    rows = rows[:limit]
    if audit_read(db, request, principal.id, "audit_read", "audit", None):  # who read the log (once per 5 min)
        db.commit()
    entries = [AuditOut(id=a.id, at=a.at, user_id=a.user_id, username=name, action=a.action,
                        target_type=a.target_type, target_id=a.target_id, client=a.client, detail=a.detail or {})
               for a, name in rows]
    return AuditPage(entries=entries, next_before_id=entries[-1].id if more and entries else None)

"""``GET /sessions/{id}/wait?timeout=S``: the session once it has ended, or after ``S`` seconds (API_CONTRACT.md,
"Added"): a script waits for its session without polling.

The wait holds neither a worker thread nor a pooled database connection: it is a coroutine that looks at the
session manager's in-memory status every :data:`POLL_S` and reads the database only briefly (once at the start,
once at the end, in a worker thread).  "Ended" means recorded: the runner reports its end state at once (a
person who pressed Stop sees it), then computes the results, and the recorder stores them, with what the session
learnt about its patient, a moment later; the wait returns only after that (``ended_at`` set), so a script that
starts the next protocol on the answer finds the patient updated (between the end and its recording the wait
holds a worker thread, as ``GET .../results`` does).  It does not take an admission slot either
(``app._unqueued``): a slot held for minutes would starve every other request.  At most :data:`MAX_WAITERS`
waits run at once (503 beyond).
"""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, HTTPException, Query, Request, status
from starlette.concurrency import run_in_threadpool

from backend.api.deps import ManagerDep, Operator
from backend.api.routes.audit import audit_read
from backend.api.routes.sessions import session_out
from backend.api.schemas.common import DbId
from backend.api.schemas.sessions import SessionOut
from backend.domain.runner.lifecycle import ENDED, SessionState
from backend.services.session_manager import SessionManager
from backend.storage.models import TrainingSession

router = APIRouter(prefix="/sessions", tags=["sessions"])

#: how often a waiting request looks at the session's state (s)
POLL_S = 0.1
#: the longest wait one request may ask for (s)
MAX_TIMEOUT_S = 600.0
#: waits running at once (each is a coroutine and a timer: cheap, but bounded)
MAX_WAITERS = 256
_waiters = 0


def _read(manager: SessionManager, request: Request, user_id: int, session_id: int, audit: bool) -> SessionOut:
    with manager.factory() as db:
        s = db.get(TrainingSession, session_id)
        if s is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no session {session_id}")
        if audit and audit_read(db, request, user_id, "session_read", "session", session_id,
                                patient_id=s.patient_id):
            db.commit()
        return session_out(s, manager)


def _ended(state: str) -> bool:
    try:
        return SessionState(state) in ENDED
    except ValueError:
        return False


@router.get("/{session_id}/wait", response_model=SessionOut)
async def wait_for_session(session_id: DbId, principal: Operator, request: Request, manager: ManagerDep,
                           timeout: float = Query(30.0, ge=0.0, le=MAX_TIMEOUT_S,
                                                  description="seconds to wait at most")) -> SessionOut:
    """The session when it has ended (completed, aborted, faulted, interrupted), or as it is after ``timeout``
    seconds; a session that has already ended is answered at once."""
    global _waiters
    if _waiters >= MAX_WAITERS:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "too many waits at once; poll GET /sessions/{id}",
                            headers={"Retry-After": "1"})
    _waiters += 1
    try:
        out = await run_in_threadpool(_read, manager, request, principal.id, session_id, True)
        deadline = time.monotonic() + timeout
        while not _ended(out.state) and time.monotonic() < deadline:
            await asyncio.sleep(min(POLL_S, max(deadline - time.monotonic(), 0.0)))
            live = manager.status(session_id)
            if live is not None and not _ended(live["state"]) and time.monotonic() < deadline:
                continue  # running, in memory: no database read
            out = await run_in_threadpool(_read, manager, request, principal.id, session_id, False)
        left = deadline - time.monotonic()
        if _ended(out.state) and out.ended_at is None and left > 0.0:
            # ended in memory, not yet recorded: the runner's results, then the recorder (as GET .../results)
            await run_in_threadpool(manager.wait, session_id, left)
            out = await run_in_threadpool(_read, manager, request, principal.id, session_id, False)
        return out
    finally:
        _waiters -= 1

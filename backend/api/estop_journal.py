"""The e-stop's record, written after the action, off the request path, and never lost.

Why: ``POST /estop`` used to write its session events and audit entry through the request's pooled connection
before answering, so a burst that held the pool delayed the answer (59 s measured) and, with it, the latching.
Now the route acts first (``SessionManager.estop``) and hands an :class:`EstopRecord` to this journal:

1. a writer thread appends the record to a journal file (``var/estop_journal.jsonl``, fsync'ed): a crash after
   this point loses nothing;
2. it writes the session events (kind ``estop``) and the audit entry through an engine of its own (no pool: it
   never queues behind requests), retrying with back-off while the database is busy or unreachable;
3. it appends a ``done`` line.  At start-up :meth:`EstopJournal.replay` writes every record that has no
   ``done`` line and is not in the database yet (matched by its ``record_id``), then empties the file.

The same thread pool-free engine answers the e-stop's authentication when the auth cache does not know the
token (:meth:`EstopJournal.validate_token`, in a small executor of its own, not the request threadpool).
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.api.auth_cache import AuthCache, AuthInfo
from backend.core.database import make_engine, make_session_factory
from backend.storage.models import AuditEntry, SessionEvent, TrainingSession

log = logging.getLogger(__name__)


@dataclass
class EstopRecord:
    """What happened at one press: who, from where, which sessions were stopped and which stations latched."""

    user_id: int | None
    client: str
    sessions: list[int]
    latched: list[str]
    at: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat())
    record_id: str = field(default_factory=lambda: uuid.uuid4().hex)


class EstopJournal:
    def __init__(self, url: str, journal_path: Path | None) -> None:
        self.engine = make_engine(url, dedicated=True)
        self.factory: sessionmaker[Session] = make_session_factory(self.engine)
        self.path = journal_path
        self._q: queue.Queue[EstopRecord | None] = queue.Queue()
        self._idle = threading.Condition()
        self._pending = 0
        self._closing = False
        self._thread: threading.Thread | None = None
        self._start_lock = threading.Lock()
        self._file_lock = threading.Lock()
        #: the e-stop's cold authentication (token not in the auth cache): never the request threadpool
        self.auth_executor = ThreadPoolExecutor(max_workers=2, thread_name_prefix="estop-auth")
        self.written = 0
        self.retries = 0

    # -- the request side ------------------------------------------------------------------------------------
    def submit(self, record: EstopRecord) -> None:
        """Queue a record (returns at once)."""
        with self._idle:
            self._pending += 1
        self._q.put(record)
        self._ensure_thread()

    def validate_token(self, cache: AuthCache, token_hash: str, idle_timeout_s: float) -> AuthInfo | None:
        """Blocking: check a token against the database through this journal's own connection."""
        return cache.validate_own_session(token_hash, idle_timeout_s, self.factory)

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until every record queued so far is in the database (tests, shutdown)."""
        with self._idle:
            return self._idle.wait_for(lambda: self._pending == 0, timeout)

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued (within ``timeout``; what is not written stays in the journal file for the
        next start), then stop the thread."""
        self.flush(timeout)
        self._closing = True
        self._q.put(None)
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.auth_executor.shutdown(wait=False, cancel_futures=True)
        self.engine.dispose()

    # -- start-up --------------------------------------------------------------------------------------------
    def replay(self) -> int:
        """Write the records a previous run journalled but did not get into the database; returns how many."""
        if self.path is None or not self.path.exists():
            return 0
        records: dict[str, EstopRecord] = {}
        done: set[str] = set()
        for line in self.path.read_text().splitlines():
            try:
                obj = json.loads(line)
            except ValueError:
                continue  # a line torn by a crash while it was written: the record had not been acted on yet
            if "done" in obj:
                done.add(obj["done"])
            elif "record_id" in obj:
                records[obj["record_id"]] = EstopRecord(**obj)
        todo = [r for rid, r in records.items() if rid not in done]
        if todo:
            with self.factory() as db:
                known = {(e.detail or {}).get("record_id") for e in db.scalars(
                    select(AuditEntry).where(AuditEntry.action == "estop"))}
            todo = [r for r in todo if r.record_id not in known]
            for r in todo:
                self._write(r)
            log.warning("e-stop journal: %d record(s) from a previous run written now", len(todo))
        with self._file_lock:
            self.path.write_text("")
        return len(todo)

    # -- the writer thread -----------------------------------------------------------------------------------
    def _ensure_thread(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        with self._start_lock:
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="estop-journal", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        while True:
            record = self._q.get()
            if record is None:
                return
            try:
                self._append(asdict(record))
                delay = 0.05
                while True:
                    try:
                        self._write(record)
                        break
                    except Exception:  # busy or unreachable database: the record waits, never dropped
                        self.retries += 1
                        if self._closing:
                            log.error("e-stop record %s not written before shutdown; kept in %s for the next start",
                                      record.record_id, self.path)
                            break
                        log.warning("e-stop record %s: database write failed, retrying in %.2f s",
                                    record.record_id, delay, exc_info=True)
                        time.sleep(delay)
                        delay = min(delay * 2, 2.0)
            finally:
                with self._idle:
                    self._pending -= 1
                    self._idle.notify_all()

    def _write(self, r: EstopRecord) -> None:
        at = datetime.fromisoformat(r.at)
        with self.factory() as db, db.begin():
            present = set(db.scalars(select(TrainingSession.id).where(TrainingSession.id.in_(r.sessions))))
            for sid in r.sessions:
                if sid in present:
                    db.add(SessionEvent(session_id=sid, at=at, kind="estop", message="emergency stop",
                                        user_id=r.user_id, data={"record_id": r.record_id}))
            db.add(AuditEntry(at=at, user_id=r.user_id, action="estop", client=r.client,
                              detail={"sessions": r.sessions, "latched": r.latched, "record_id": r.record_id}))
        self.written += 1
        self._append({"done": r.record_id})

    def _append(self, obj: dict[str, Any]) -> None:
        if self.path is None:
            return
        line = json.dumps(obj, separators=(",", ":")) + "\n"
        with self._file_lock:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
            try:
                os.write(fd, line.encode())
                os.fsync(fd)
            finally:
                os.close(fd)

"""In-memory cache of validated login tokens, so that authenticating a request takes no database connection.

Why: every authenticated request used to read its auth session and write the sliding idle clock through a
pooled connection; ~60 parallel requests then wedged the pool for its whole timeout and held the e-stop off
for a minute.  Now a token validated against the database is trusted from memory for ``ttl_s`` seconds (then
read again), its idle clock slides in memory, and the new ``last_seen_at`` values are written in batches by
one background thread.

What stays exact:
- the absolute expiry and the idle timeout are checked on every request against the cached times;
- logout, revocation, deactivation, role changes, and direct edits of ``auth_sessions``/``users`` made through
  the ORM in this process invalidate at once: :func:`invalidate_token`, :func:`invalidate_auth`,
  :func:`invalidate_user` and :func:`invalidate_all` can be called explicitly, and ORM hooks below call them
  for attribute changes, bulk ``update``/``delete`` statements and deletions (again after the commit, so that
  a validation racing the change cannot re-cache the old row);
- changes made outside this process (another service process, raw SQL) are seen within ``ttl_s``.

The e-stop may use a stale entry (past ``ttl_s``, still inside its idle and absolute limits, not invalidated):
pressing stop is always safe, and it must not wait for the database.
"""

from __future__ import annotations

import logging
import threading
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Any, Callable

from sqlalchemy import Engine, event, select, update
from sqlalchemy.orm import Session, sessionmaker

from backend.storage.models import AuthSession, User

log = logging.getLogger(__name__)

#: the database's ``last_seen_at`` is only rewritten when it is older than this (as before the cache)
TOUCH_GRANULARITY_S = 15.0


@dataclass(frozen=True)
class UserInfo:
    """What a request may read of its user (a snapshot: no ORM object is shared between threads)."""

    id: int
    username: str
    role: str
    active: bool


@dataclass(frozen=True)
class AuthInfo:
    """A validated login session (the attributes of :class:`AuthSession` that requests use)."""

    id: int
    user_id: int
    token_hash: str
    csrf_token: str
    expires_at: datetime
    user: UserInfo


@dataclass
class _Entry:
    auth: AuthInfo
    last_seen: datetime  # the sliding idle clock, in memory
    stored_last_seen: datetime  # what the database holds (or will, once the pending write is flushed)
    checked_at: float  # monotonic time of the last database validation


def _aware(dt: datetime) -> datetime:
    return dt if dt.tzinfo else dt.replace(tzinfo=timezone.utc)


class AuthCache:
    """Validated tokens of one database (engine); bounded (least recently used entries go first)."""

    def __init__(self, engine: Engine, *, ttl_s: float = 5.0, flush_s: float = 5.0, max_entries: int = 20_000,
                 now: Callable[[], datetime] = lambda: datetime.now(timezone.utc),
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        #: weak: the registry below is keyed by the engine, and a strong reference from its value would keep
        #: every engine (and its pool) of the process alive forever
        self._engine = weakref.ref(engine)
        self.ttl_s = ttl_s
        self.flush_s = flush_s
        self.max_entries = max_entries
        self._now = now
        self._monotonic = monotonic
        self._lock = threading.Lock()
        self._entries: OrderedDict[str, _Entry] = OrderedDict()
        self._pending: dict[int, datetime] = {}  # auth id -> last_seen_at to write
        self._generation = 0  # bumped by every invalidation: a validation that raced one does not store
        self.stats = {"hits": 0, "stale_hits": 0, "misses": 0, "flushes": 0, "flush_errors": 0, "written": 0}

    # -- lookups ---------------------------------------------------------------------------------------------
    def get(self, token_hash: str, idle_timeout_s: float, *, allow_stale: bool = False) -> AuthInfo | None:
        """The cached, still valid session of a token, sliding its idle clock; None on a miss or once the
        entry is older than ``ttl_s`` (unless ``allow_stale``: the e-stop).  Takes no database connection."""
        with self._lock:
            entry = self._entries.get(token_hash)
            if entry is None:
                self.stats["misses"] += 1
                return None
            stale = self._monotonic() - entry.checked_at > self.ttl_s
            if stale and not allow_stale:
                self.stats["misses"] += 1
                return None
            now = self._now()
            if not self._alive(entry, now, idle_timeout_s):
                del self._entries[token_hash]
                self._pending.pop(entry.auth.id, None)
                return None
            self._touch(entry, now)
            self._entries.move_to_end(token_hash)
            self.stats["stale_hits" if stale else "hits"] += 1
            return entry.auth

    def validate(self, db: Session, token_hash: str, idle_timeout_s: float) -> AuthInfo | None:
        """Read the token's session from the database, check it, cache it and slide its idle clock."""
        with self._lock:
            generation = self._generation
            previous = self._entries.get(token_hash)
        row = db.scalar(select(AuthSession).where(AuthSession.token_hash == token_hash))
        if row is None or row.revoked or not row.user.active:
            self._drop(token_hash)
            return None
        stored = _aware(row.last_seen_at)
        user = UserInfo(row.user.id, row.user.username, row.user.role, row.user.active)
        auth = AuthInfo(row.id, row.user_id, row.token_hash, row.csrf_token, _aware(row.expires_at), user)
        with self._lock:
            # the idle clock may have slid in memory past what is stored (pending batch write)
            last_seen = max(stored, self._pending.get(row.id, stored),
                            previous.last_seen if previous is not None and previous.auth.id == row.id else stored)
            entry = _Entry(auth, last_seen, stored, self._monotonic())
            now = self._now()
            if not self._alive(entry, now, idle_timeout_s):
                self._entries.pop(token_hash, None)
                self._pending.pop(row.id, None)
                return None
            self._touch(entry, now)
            if generation == self._generation:
                self._entries[token_hash] = entry
                self._entries.move_to_end(token_hash)
                while len(self._entries) > self.max_entries:
                    self._entries.popitem(last=False)
            _flusher.ensure_running()
        return auth

    def authenticate(self, db: Session, token_hash: str, idle_timeout_s: float) -> AuthInfo | None:
        """From memory when fresh, else from the database (``db``, whose connection is only taken then)."""
        return self.get(token_hash, idle_timeout_s) or self.validate(db, token_hash, idle_timeout_s)

    def validate_own_session(self, token_hash: str, idle_timeout_s: float,
                             factory: sessionmaker[Session] | None = None) -> AuthInfo | None:
        """:meth:`validate` with a short-lived session of its own, closed (connection returned) before
        returning."""
        with (factory or self._session)() as db:
            return self.validate(db, token_hash, idle_timeout_s)

    def _session(self) -> Session:
        engine = self._engine()
        if engine is None:
            raise RuntimeError("the database engine of this auth cache is gone")
        return Session(engine, expire_on_commit=False)

    @staticmethod
    def _alive(entry: _Entry, now: datetime, idle_timeout_s: float) -> bool:
        return now < entry.auth.expires_at and now - entry.last_seen <= timedelta(seconds=idle_timeout_s)

    def _touch(self, entry: _Entry, now: datetime) -> None:
        entry.last_seen = now
        if (now - entry.stored_last_seen).total_seconds() > TOUCH_GRANULARITY_S:
            self._pending[entry.auth.id] = now
            entry.stored_last_seen = now

    # -- invalidation ----------------------------------------------------------------------------------------
    def _drop(self, token_hash: str) -> None:
        with self._lock:
            self._generation += 1
            entry = self._entries.pop(token_hash, None)
            if entry is not None:
                self._pending.pop(entry.auth.id, None)

    def invalidate_token(self, token_hash: str) -> None:
        self._drop(token_hash)

    def invalidate_where(self, pred: Callable[[AuthInfo], bool]) -> None:
        with self._lock:
            self._generation += 1
            for key in [k for k, e in self._entries.items() if pred(e.auth)]:
                entry = self._entries.pop(key)
                self._pending.pop(entry.auth.id, None)

    def clear(self) -> None:
        with self._lock:
            self._generation += 1
            self._entries.clear()
            self._pending.clear()

    def __len__(self) -> int:
        return len(self._entries)

    # -- the idle clock's batched writes ---------------------------------------------------------------------
    def flush(self) -> int:
        """Write the pending ``last_seen_at`` values in one transaction; kept for the next try on failure."""
        with self._lock:
            batch, self._pending = self._pending, {}
        if not batch or self._engine() is None:
            return 0
        try:
            with self._session() as db:
                db.info[_FLUSH_KEY] = True  # this bulk update is ours: the ORM hook must not empty the cache
                with db.begin():
                    db.execute(update(AuthSession), [{"id": k, "last_seen_at": v} for k, v in batch.items()])
        except Exception:  # a busy or unreachable database: keep the values, retry next round
            log.warning("could not write %d idle-clock refresh(es); retrying", len(batch), exc_info=True)
            with self._lock:
                for k, v in batch.items():
                    if k not in self._pending or self._pending[k] < v:
                        self._pending[k] = v
                self.stats["flush_errors"] += 1
            return 0
        with self._lock:
            self.stats["flushes"] += 1
            self.stats["written"] += len(batch)
        return len(batch)


class _Flusher:
    """One daemon thread for every cache of the process: flushes each one every ``flush_s``."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._wake = threading.Event()

    def ensure_running(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="auth-touch-flush", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        last: dict[int, float] = {}
        while True:
            self._wake.wait(0.5)
            self._wake.clear()
            now = time.monotonic()
            for cache in list(_caches.values()):
                if now - last.get(id(cache), 0.0) >= cache.flush_s:
                    last[id(cache)] = now
                    try:
                        cache.flush()
                    except Exception:  # never let the thread die
                        log.exception("idle-clock flush failed")


_flusher = _Flusher()
_caches: weakref.WeakKeyDictionary[Engine, AuthCache] = weakref.WeakKeyDictionary()
_caches_lock = threading.Lock()


def for_engine(engine: Engine, **options: Any) -> AuthCache:
    """The cache of one database (created on first use with ``options``; later calls return the same one)."""
    with _caches_lock:
        cache = _caches.get(engine)
        if cache is None:
            cache = _caches[engine] = AuthCache(engine, **options)
        return cache


def caches() -> list[AuthCache]:
    with _caches_lock:
        return list(_caches.values())


# -- what other parts call -----------------------------------------------------------------------------------
def invalidate_token(token_hash: str) -> None:
    """Forget a token (logout, revocation): its next request is checked against the database."""
    for c in caches():
        c.invalidate_token(token_hash)


def invalidate_auth(auth_id: int) -> None:
    """Forget one login session by its ``auth_sessions.id``."""
    for c in caches():
        c.invalidate_where(lambda a: a.id == auth_id)


def invalidate_user(user_id: int) -> None:
    """Forget every session of a user (deactivation, role or password change, "log out everywhere")."""
    for c in caches():
        c.invalidate_where(lambda a: a.user_id == user_id)


def invalidate_all() -> None:
    for c in caches():
        c.clear()


# -- ORM hooks: changes made through SQLAlchemy in this process invalidate by themselves ---------------------
_PENDING_KEY = "auth_cache_invalidate"
_FLUSH_KEY = "auth_cache_flush"
_WATCHED_TABLES = {AuthSession.__tablename__, User.__tablename__}


def _remember(session: Session | None, what: tuple[str, Any]) -> None:
    if session is not None:
        session.info.setdefault(_PENDING_KEY, set()).add(what)


def _apply(what: tuple[str, Any]) -> None:
    kind, key = what
    if kind == "auth":
        invalidate_auth(key)
    elif kind == "user":
        invalidate_user(key)
    else:
        invalidate_all()


def _on_auth_change(target: AuthSession, *_: Any) -> None:
    if target.id is not None:
        invalidate_auth(target.id)
        _remember(Session.object_session(target), ("auth", target.id))


def _on_user_change(target: User, *_: Any) -> None:
    if target.id is not None:
        invalidate_user(target.id)
        _remember(Session.object_session(target), ("user", target.id))


for _attr in (AuthSession.revoked, AuthSession.expires_at, AuthSession.last_seen_at, AuthSession.token_hash,
              AuthSession.csrf_token, AuthSession.user_id):
    event.listen(_attr, "set", _on_auth_change)
for _attr in (User.active, User.role, User.username, User.password_hash):
    event.listen(_attr, "set", _on_user_change)


@event.listens_for(Session, "do_orm_execute")
def _on_bulk(state: Any) -> None:
    """Bulk ``update``/``delete`` of the watched tables: forget everything (rare, and never on a request
    path)."""
    if not (state.is_update or state.is_delete):
        return
    table = getattr(state.statement, "table", None)
    if getattr(table, "name", None) in _WATCHED_TABLES:
        if state.session.info.get(_FLUSH_KEY):
            return
        invalidate_all()
        _remember(state.session, ("all", None))


@event.listens_for(Session, "after_flush")
def _on_flush(session: Session, _ctx: Any) -> None:
    for obj in session.deleted:
        if isinstance(obj, AuthSession):
            _on_auth_change(obj)
        elif isinstance(obj, User):
            _on_user_change(obj)


@event.listens_for(Session, "after_commit")
def _after_commit(session: Session) -> None:
    for what in session.info.pop(_PENDING_KEY, ()):
        _apply(what)


@event.listens_for(Session, "after_rollback")
def _after_rollback(session: Session) -> None:
    session.info.pop(_PENDING_KEY, None)



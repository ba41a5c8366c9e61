"""Database engine and sessions.  The only place that knows about SQLite specifics (pragmas)."""

from __future__ import annotations

from typing import Iterator

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine.interfaces import DBAPIConnection
from sqlalchemy.pool import ConnectionPoolEntry, NullPool, QueuePool
from sqlalchemy.orm import Session, sessionmaker


def make_engine(url: str, *, pool_size: int = 40, max_overflow: int = 10, pool_timeout_s: float = 3.0,
                dedicated: bool = False) -> Engine:
    """Create the engine.  SQLite: WAL, ``synchronous=NORMAL``, foreign keys on, busy timeout.

    The pool is bounded and a checkout waits at most ``pool_timeout_s`` (SQLAlchemy's default of 30 s let a burst
    wedge every worker thread for half a minute; the API answers the ``TimeoutError`` with 503 and Retry-After).
    ``dedicated``: no pool at all (a fresh connection per use), for the few paths that must never queue behind
    requests for a pooled connection (the e-stop's record and its cold authentication).
    """
    is_sqlite = url.startswith("sqlite")
    kwargs: dict = {}
    if is_sqlite:
        kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
    if dedicated:
        kwargs["poolclass"] = NullPool
    elif not url.startswith("sqlite:///:memory:") and url != "sqlite://":
        kwargs.update(poolclass=QueuePool, pool_size=pool_size, max_overflow=max_overflow, pool_timeout=pool_timeout_s,
                      pool_pre_ping=not is_sqlite)
    engine = create_engine(url, **kwargs)
    if is_sqlite:

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: DBAPIConnection, _record: ConnectionPoolEntry) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

    return engine


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    with factory() as db:
        yield db

"""Issue 11, "the service never wedges and the E-STOP never waits": auth cache, pool timeout 503, admission
queue, rate limits, the e-stop path without the pool, its journal, and the manager's e-stop without its
lock."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event, select

from backend.api import auth_cache
from backend.api.estop_journal import EstopJournal, EstopRecord
from backend.api.load_control import AdmissionLimit
from backend.core.security import token_hash
from backend.core.settings import Settings
from backend.storage.models import AuditEntry, AuthSession, SessionEvent
from tests.conftest import PASSWORDS
from tests.async_helpers import run_async


def _checkouts(app) -> list[int]:  # noqa: ANN001
    """A counter of pooled-connection checkouts of the app's engine."""
    n = [0]

    @event.listens_for(app.state.engine, "checkout")
    def _count(*_: Any) -> None:
        n[0] += 1

    return n


def _token(h: dict[str, str]) -> str:
    return h["Authorization"].split(" ", 1)[1]


# ------------------------------------------------------------------------------------------------- auth cache
def test_cached_token_takes_no_pooled_connection(client, app, login) -> None:  # noqa: ANN001
    h = login("researcher")
    assert client.get("/api/v1/users/me", headers=h).status_code == 200  # validated and cached
    n = _checkouts(app)
    for _ in range(20):
        assert client.get("/api/v1/users/me", headers=h).json()["username"] == "researcher"
    assert n[0] == 0  # before the cache: one checkout (and up to one commit) per request


def test_idle_clock_slides_in_memory_and_is_written_in_batches(client, app, login) -> None:  # noqa: ANN001
    h = login("clinician")
    cache = app.state.auth_cache
    assert client.get("/api/v1/users/me", headers=h).status_code == 200
    later = datetime.now(timezone.utc) + timedelta(seconds=60)
    cache._now = lambda: later  # a minute later: past the 15 s granularity of the stored clock
    assert client.get("/api/v1/users/me", headers=h).status_code == 200
    with app.state.session_factory() as db:
        stored = db.scalar(select(AuthSession.last_seen_at).where(AuthSession.token_hash == token_hash(_token(h))))
    assert abs((auth_cache._aware(stored) - later).total_seconds()) > 30  # not written on the request path
    assert cache.flush() == 1
    with app.state.session_factory() as db:
        stored = db.scalar(select(AuthSession.last_seen_at).where(AuthSession.token_hash == token_hash(_token(h))))
    assert abs((auth_cache._aware(stored) - later).total_seconds()) < 1


def test_idle_timeout_enforced_from_memory(client, app, login, settings) -> None:  # noqa: ANN001
    h = login("clinician")
    cache = app.state.auth_cache
    assert client.get("/api/v1/users/me", headers=h).status_code == 200
    idle = settings.session_idle_timeout_s
    cache._now = lambda: datetime.now(timezone.utc) + timedelta(seconds=idle + 5)
    assert client.get("/api/v1/users/me", headers=h).status_code == 401


def test_revocation_through_the_orm_invalidates_at_once(client, app, login) -> None:  # noqa: ANN001
    h = login("researcher")
    assert client.get("/api/v1/users/me", headers=h).status_code == 200
    with app.state.session_factory() as db:
        db.scalar(select(AuthSession).where(AuthSession.token_hash == token_hash(_token(h)))).revoked = True
        db.commit()
    assert client.get("/api/v1/users/me", headers=h).status_code == 401


def test_invalidate_user_and_token_functions(client, app, login) -> None:  # noqa: ANN001
    h = login("researcher")
    assert client.get("/api/v1/users/me", headers=h).status_code == 200
    cache = app.state.auth_cache
    digest = token_hash(_token(h))
    assert cache.get(digest, 3600) is not None
    auth_cache.invalidate_token(digest)
    assert cache.get(digest, 3600) is None
    assert client.get("/api/v1/users/me", headers=h).status_code == 200  # read again from the database
    user_id = cache.get(digest, 3600).user_id
    auth_cache.invalidate_user(user_id)
    assert cache.get(digest, 3600) is None


def test_stale_entry_is_revalidated_after_ttl(client, app, login) -> None:  # noqa: ANN001
    h = login("researcher")
    assert client.get("/api/v1/users/me", headers=h).status_code == 200
    cache = app.state.auth_cache
    digest = token_hash(_token(h))
    t = [time.monotonic()]
    cache._monotonic = lambda: t[0]
    assert cache.get(digest, 3600) is not None
    t[0] += cache.ttl_s + 1
    assert cache.get(digest, 3600) is None  # past the TTL: the database is read again
    assert cache.get(digest, 3600, allow_stale=True) is not None  # the e-stop may still use it


def test_a_validation_racing_an_invalidation_does_not_cache_the_old_row(app, login, client) -> None:  # noqa: ANN001
    h = login("researcher")
    cache = app.state.auth_cache
    digest = token_hash(_token(h))
    cache.clear()
    with app.state.session_factory() as db:
        real_scalar = db.scalar

        def scalar_then_invalidate(*a: Any, **kw: Any) -> Any:
            row = real_scalar(*a, **kw)
            auth_cache.invalidate_token(digest)  # a logout committed while this validation read the old row
            return row

        db.scalar = scalar_then_invalidate  # type: ignore[method-assign]
        assert cache.validate(db, digest, 3600) is not None
    assert cache.get(digest, 3600) is None


# ---------------------------------------------------------------------------------------- overload answers
@pytest.fixture
def tight_settings(settings: Settings) -> Settings:
    return settings.model_copy(update={"db_pool_size": 1, "db_max_overflow": 0, "db_pool_timeout_s": 0.2})


def test_pool_exhausted_answers_503_with_retry_after(tight_settings, login) -> None:  # noqa: ANN001
    from backend.api.app import create_app

    app = create_app(tight_settings)
    with TestClient(app) as c:
        r = c.post("/api/v1/auth/login", json={"username": "clinician", "password": PASSWORDS["clinician"]})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        c.cookies.clear()
        assert c.get("/api/v1/users/me", headers=h).status_code == 200  # the token is now in the auth cache
        held = app.state.engine.connect()  # the pool's only connection, held by "someone else"
        try:
            t0 = time.monotonic()
            r = c.get("/api/v1/patients", headers=h)
            assert r.status_code == 503 and r.headers["retry-after"] == "2", r.text
            assert time.monotonic() - t0 < 5  # the old pool waited 30 s and then answered 500
            # the e-stop neither waits for nor needs the pool (cached token) and is recorded meanwhile
            r = c.post("/api/v1/estop", headers=h)
            assert r.status_code == 200, r.text
            assert app.state.estop_journal.flush(10)
            # a token the cache does not know: checked through the journal's own connection
            auth_cache.invalidate_all()
            assert c.post("/api/v1/estop", headers=h).status_code == 200
            assert app.state.estop_journal.flush(10)
            assert c.get("/health").status_code == 200  # its own connection too
        finally:
            held.close()
        with app.state.session_factory() as db:
            assert len(db.scalars(select(AuditEntry).where(AuditEntry.action == "estop")).all()) == 2


def _asgi_call(app, path: str = "/x") -> asyncio.Future:  # noqa: ANN001
    sent: list[dict] = []

    async def receive() -> dict:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(msg: dict) -> None:
        sent.append(msg)

    async def go() -> list[dict]:
        await app({"type": "http", "path": path, "method": "GET", "headers": []}, receive, send)
        return sent

    return asyncio.ensure_future(go())


def test_admission_queue_bounded_and_timed_out_with_503() -> None:
    async def scenario() -> None:
        release = asyncio.Event()
        entered: list[str] = []

        async def slow_app(scope, receive, send) -> None:  # noqa: ANN001
            entered.append(scope["path"])
            await release.wait()
            await send({"type": "http.response.start", "status": 200, "headers": []})
            await send({"type": "http.response.body", "body": b"ok"})

        lim = AdmissionLimit(slow_app, max_concurrent=1, max_queued=1, queue_timeout_s=0.3,
                             exempt=lambda p: p == "/estop")
        first = _asgi_call(lim, "/a")
        await asyncio.sleep(0.01)
        queued = _asgi_call(lim, "/b")
        await asyncio.sleep(0.01)
        full = await _asgi_call(lim, "/c")  # the queue (1) is full: refused at once
        assert full[0]["status"] == 503 and (b"retry-after", b"1") in full[0]["headers"]
        estop = _asgi_call(lim, "/estop")  # exempt: enters although the slot is taken
        await asyncio.sleep(0.01)
        assert entered == ["/a", "/estop"]
        timed_out = await queued  # waited 0.3 s for the slot
        assert timed_out[0]["status"] == 503
        release.set()
        assert (await first)[0]["status"] == 200 and (await estop)[0]["status"] == 200
        assert lim.active == 0
        # a waiter is handed the slot when the holder finishes
        release.clear()
        a, b = _asgi_call(lim, "/a2"), None
        await asyncio.sleep(0.01)
        b = _asgi_call(lim, "/b2")
        await asyncio.sleep(0.01)
        release.set()
        assert (await a)[0]["status"] == 200 and (await b)[0]["status"] == 200
        assert lim.active == 0 and lim.stats.rejected_full == 1 and lim.stats.rejected_timeout == 1

    run_async(scenario)



def test_session_creation_rate_limited_per_client_with_429(settings, patient_id) -> None:  # noqa: ANN001
    from backend.api.app import create_app

    app = create_app(settings.model_copy(update={"rate_limit_session_create": "3/minute"}))
    with TestClient(app) as c:
        r = c.post("/api/v1/auth/login", json={"username": "clinician", "password": PASSWORDS["clinician"]})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        c.cookies.clear()
        pid = c.post("/api/v1/patients", json={"code": "RL1"}, headers=h).json()["id"]
        body = {"patient_id": pid, "protocol": "device_check", "params": {"duration_s": 1}, "clock": "fast"}
        codes = [c.post("/api/v1/sessions", json=body, headers=h).status_code for _ in range(4)]
        assert codes == [201, 201, 201, 429]
        r = c.post("/api/v1/sessions", json=body, headers=h)
        assert r.status_code == 429 and 1 <= int(r.headers["retry-after"]) <= 60
        assert c.get("/api/v1/sessions", headers=h).status_code == 200  # reads are not limited


def test_rate_limit_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="rate limit"):
        Settings(rate_limit_expensive="lots")
    with pytest.raises(ValueError, match="api_threads"):
        Settings(api_threads=8, api_max_concurrent=8)


# ----------------------------------------------------------------------------------------- e-stop path
def test_estop_answers_without_a_worker_thread(client, app, login, patient_id) -> None:  # noqa: ANN001
    """Every worker thread busy: the e-stop still answers (it runs on the event loop, like its
    dependencies)."""
    h = login("researcher")
    assert client.get("/api/v1/users/me", headers=h).status_code == 200
    gate = threading.Event()
    answers: list[Any] = []
    try:
        assert client.portal.call(_occupy_all_threads, gate) > 0  # type: ignore[union-attr]
        th = threading.Thread(target=lambda: answers.append(client.post("/api/v1/estop", headers=h)), daemon=True)
        th.start()
        th.join(10)
        assert answers, "the e-stop waited for a worker thread"
        assert answers[0].status_code == 200 and answers[0].json()["stopped_sessions"] == []
    finally:
        gate.set()


async def _occupy_all_threads(gate: threading.Event) -> int:
    import anyio
    import anyio.to_thread

    limiter = anyio.to_thread.current_default_thread_limiter()
    n = int(limiter.total_tokens)

    async def hold() -> None:
        await anyio.to_thread.run_sync(gate.wait)

    loop = asyncio.get_running_loop()
    for _ in range(n):
        loop.create_task(hold())
    await asyncio.sleep(0.05)
    assert limiter.borrowed_tokens == n
    return n


def test_estop_journal_replays_what_a_crash_left(tmp_path: Path, settings) -> None:  # noqa: ANN001
    path = tmp_path / "estop_journal.jsonl"
    rec = EstopRecord(user_id=None, client="test", sessions=[], latched=["bench"])
    done = EstopRecord(user_id=None, client="test", sessions=[], latched=["ndt"])
    lines = [json.dumps(rec.__dict__), json.dumps(done.__dict__), json.dumps({"done": done.record_id}), '{"torn']
    path.write_text("\n".join(lines) + "\n")
    journal = EstopJournal(settings.resolved_database_url(), path)
    try:
        assert journal.replay() == 1
        assert path.read_text() == ""
        journal.submit(EstopRecord(user_id=None, client="test", sessions=[], latched=[]))
        assert journal.flush(10)
    finally:
        journal.close()
    with EstopJournal(settings.resolved_database_url(), None).factory() as db:
        ids = [e.detail["record_id"] for e in db.scalars(select(AuditEntry).where(AuditEntry.action == "estop"))]
    assert rec.record_id in ids and done.record_id not in ids and len(ids) == 2
    # a second replay of the same file (already in the database) writes nothing twice
    path.write_text(json.dumps(rec.__dict__) + "\n")
    journal = EstopJournal(settings.resolved_database_url(), path)
    try:
        assert journal.replay() == 0
    finally:
        journal.close()


def test_estop_journal_retries_until_the_database_takes_it(tmp_path: Path, settings) -> None:  # noqa: ANN001
    journal = EstopJournal(settings.resolved_database_url(), tmp_path / "j.jsonl")
    real = journal._write
    fails = [3]

    def flaky(r: EstopRecord) -> None:
        if fails[0]:
            fails[0] -= 1
            raise RuntimeError("database is locked")
        real(r)

    journal._write = flaky  # type: ignore[method-assign]
    try:
        journal.submit(EstopRecord(user_id=None, client="t", sessions=[], latched=[]))
        assert journal.flush(10) and journal.retries == 3 and journal.written == 1
    finally:
        journal.close()


def test_estop_events_recorded_for_stopped_sessions(client, app, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    body = {"patient_id": patient_id, "protocol": "device_check", "params": {"duration_s": 60}, "clock": "realtime"}
    sid = client.post("/api/v1/sessions", json=body, headers=h).json()["id"]
    app.state.manager.realtime_in_process = False  # a thread runner: no process spawn in this test
    assert client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code == 200
    r = client.post("/api/v1/estop", headers=login("researcher"))
    out = r.json()
    assert out["stopped_sessions"] == [sid] and out["session_states"] == {str(sid): "aborted"}
    assert out["acted_ms"] < 5000
    assert app.state.estop_journal.flush(10)
    with app.state.session_factory() as db:
        ev = db.scalars(select(SessionEvent).where(SessionEvent.session_id == sid,
                                                   SessionEvent.kind == "estop")).all()
    assert len(ev) == 1 and ev[0].data["record_id"]


def test_manager_estop_does_not_wait_for_its_lock(app) -> None:  # noqa: ANN001
    """A start holds the manager's lock through database reads and a process spawn; the e-stop must not
    wait."""
    manager = app.state.manager

    class Runner:
        done = False
        stopped = False

        def estop(self, user_id: int | None) -> None:
            self.stopped = True

    early = Runner()
    manager.runners[101] = early
    taken, release = threading.Event(), threading.Event()
    late = Runner()

    def starter() -> None:
        with manager._lock:
            taken.set()
            release.wait(5)
            manager.runners[102] = late  # registered by a start that passed its latch check before the e-stop

    th = threading.Thread(target=starter)
    th.start()
    assert taken.wait(5)
    t0 = time.monotonic()
    stopped = manager.estop(None)
    assert time.monotonic() - t0 < 0.5
    assert stopped == [101] and early.stopped and "bench" in manager.latches
    release.set()
    th.join(5)
    deadline = time.monotonic() + 5
    while not late.stopped and time.monotonic() < deadline:
        time.sleep(0.01)
    assert late.stopped  # the sweep under the lock, once it was free
    del manager.runners[101], manager.runners[102]


@pytest.mark.parametrize(("method", "path", "rule"), [
    ("POST", "/api/v1/design/arx", "design"), ("POST", "/api/v1/design/rst", "design"),
    ("POST", "/api/v1/gait/analyze", "gait"), ("GET", "/api/v1/sessions/7/samples.csv", "export"),
    ("GET", "/api/v1/sessions/7/report.pdf", "export"), ("GET", "/api/v1/sessions/7/export/bids", "export"),
    ("POST", "/api/v1/sessions", "session_create"),
    ("GET", "/api/v1/sessions", None), ("GET", "/api/v1/sessions/7", None), ("POST", "/api/v1/sessions/7/start", None),
    ("POST", "/api/v1/estop", None), ("GET", "/api/v1/design/arx", None),
])
def test_expensive_routes_are_the_rate_limited_ones(method: str, path: str, rule: str | None) -> None:
    from backend.api.load_control import rate_rules

    matched = [r.name for r in rate_rules("/api/v1", "30/minute", "60/minute")
               if method in r.methods and r.pattern.match(path)]
    assert matched == ([rule] if rule else [])


def test_auth_cache_registry_does_not_keep_engines_alive() -> None:
    """One cache per engine, found by the engine; the cache must not keep its engine (and pool) alive."""
    import gc
    import weakref

    from backend.core.database import make_engine

    engine = make_engine("sqlite://")
    cache = auth_cache.for_engine(engine)
    assert auth_cache.for_engine(engine) is cache
    ref = weakref.ref(engine)
    del engine, cache
    gc.collect()
    assert ref() is None


def test_health_probe_thread_ends_with_the_app(settings) -> None:  # noqa: ANN001
    from backend.api.app import create_app

    with TestClient(create_app(settings)) as c:
        assert c.get("/health").json()["db"] == "ok"
        assert c.get("/api/v1/health").status_code == 200
        assert any(t.name.startswith("health-db") for t in threading.enumerate())
        probe = c.app.state.db_probe  # type: ignore[attr-defined]
    deadline = time.monotonic() + 5
    while any(t in threading.enumerate() for t in probe.executor._threads) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not any(t in threading.enumerate() for t in probe.executor._threads)


def test_startup_freezes_the_heap_once_per_process(settings) -> None:  # noqa: ANN001
    """A full collection must not traverse the ~240 000 objects alive at start (bench_load: 100-490 ms GIL
    pauses under a burst with 500 WebSockets): the first app start freezes them and raises the young
    generation's threshold; a later one does not again.
    In a fresh interpreter, so that no earlier test's app did it first."""
    import subprocess
    import sys

    from backend.api.app import GC_THRESHOLDS

    code = (
        "import gc, sys\n"
        "from fastapi.testclient import TestClient\n"
        "from backend.api.app import create_app, freeze_startup_heap\n"
        "from backend.core.settings import Settings\n"
        "s = Settings(database_url=sys.argv[1], var_dir=sys.argv[2], secret_key='x', viser_enabled=False)\n"
        "before = gc.get_freeze_count()\n"
        "with TestClient(create_app(s)):\n"
        "    during = gc.get_freeze_count()\n"
        "print(before, during, freeze_startup_heap(), gc.get_threshold()[0])\n"
    )
    out = subprocess.run([sys.executable, "-c", code, settings.resolved_database_url(), str(settings.var_dir)],
                         capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stderr[-2000:]
    before, during, again, young = out.stdout.split()
    assert int(before) == 0
    assert int(during) > 10_000  # the imported modules and the app at least
    assert again == "False"  # once per process
    assert int(young) == GC_THRESHOLDS[0] > 700  # requests in flight are not promoted every 700 allocations


def test_protocol_catalog_is_built_once(client, login, monkeypatch) -> None:  # noqa: ANN001
    """``GET /protocols`` built pydantic's JSON Schema of every protocol on every call (16 ms of CPU, a third of
    the service's CPU under a burst); now once per app, the same answer each time."""
    from backend.domain.protocols.base import ProtocolDefinition

    calls = [0]
    original = ProtocolDefinition.params_schema

    def counting(self: Any) -> dict[str, Any]:
        calls[0] += 1
        return original(self)

    monkeypatch.setattr(ProtocolDefinition, "params_schema", counting)
    h = login("researcher")
    first = client.get("/api/v1/protocols", headers=h)
    n = calls[0]
    second = client.get("/api/v1/protocols", headers=h)
    assert first.status_code == second.status_code == 200
    assert first.json() == second.json() and n == len(first.json()) > 0
    assert calls[0] == n  # not built again

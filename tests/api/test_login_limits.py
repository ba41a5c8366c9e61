"""Issue 11: login limits per user and per client, atomic; no lock-out of a clinician's usual client; the audit's
client address (trusted proxies only); the same whitespace rule for passwords at login and in ``create-user``."""

from __future__ import annotations

import io
from concurrent.futures import ThreadPoolExecutor

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from backend.api.routes.auth import DEVICE_COOKIE, LoginLimiter
from backend.storage.models import AuditEntry, User
from tests.conftest import PASSWORDS

LOGIN = "/api/v1/auth/login"


def _try(client: TestClient, username: str, password: str, **kw) -> int:  # noqa: ANN003
    return client.post(LOGIN, json={"username": username, "password": password}, **kw).status_code


def test_parallel_guesses_get_no_more_than_the_limit_verified(client) -> None:  # noqa: ANN001
    with ThreadPoolExecutor(16) as pool:
        codes = list(pool.map(lambda i: _try(client, "clinician", f"guess-{i}"), range(40)))
    assert codes.count(401) == 5, codes  # login_max_failures; the old check-then-record let 18-19 through
    assert codes.count(429) == 35


def test_an_attacker_cannot_lock_a_clinician_out_of_their_usual_browser(app) -> None:  # noqa: ANN001
    with TestClient(app) as usual, TestClient(app) as attacker:
        assert _try(usual, "clinician", PASSWORDS["clinician"]) == 200
        assert usual.cookies.get(DEVICE_COOKIE, path="/api/v1/auth")  # the device cookie of that login
        for i in range(8):
            _try(attacker, "clinician", f"guess-{i}")
        assert _try(attacker, "clinician", PASSWORDS["clinician"]) == 429  # unknown clients are locked out
        assert _try(usual, "clinician", PASSWORDS["clinician"]) == 200  # the usual browser is not
        # a device cookie is bound to its username: it does not unlock another account
        for i in range(5):
            _try(attacker, "researcher", f"guess-{i}")
        assert _try(usual, "researcher", PASSWORDS["researcher"]) == 429


def test_a_known_script_address_keeps_its_own_limit(app) -> None:  # noqa: ANN001
    with TestClient(app) as script:
        assert _try(script, "researcher", PASSWORDS["researcher"]) == 200
        script.cookies.clear()  # a script keeps no cookies: known by its address, which logged in before
        for i in range(4):
            assert _try(script, "researcher", f"typo-{i}") == 401
        assert _try(script, "researcher", PASSWORDS["researcher"]) == 200
        for i in range(5):
            assert _try(script, "researcher", f"typo-{i}") == 401
        assert _try(script, "researcher", PASSWORDS["researcher"]) == 429  # its own 5 failures count


def test_one_client_guessing_many_usernames_is_limited(client, settings) -> None:  # noqa: ANN001
    limit = settings.login_max_failures_per_client
    codes = [_try(client, f"user{i % 7}", "nope") for i in range(limit + 3)]
    assert codes[:limit] == [401] * limit and set(codes[limit:]) == {429}
    r = client.post(LOGIN, json={"username": "admin", "password": "x"})
    assert r.status_code == 429 and int(r.headers["Retry-After"]) > 0
    for _ in range(20):
        assert client.post(LOGIN, json={"username": "admin", "password": "x"}).status_code == 429
    with client.app.state.session_factory() as db:  # refusals audited once per username and client per 5 min
        limited = db.scalars(select(AuditEntry).where(AuditEntry.action == "login_rate_limited")).all()
    refused = {f"user{i % 7}" for i in range(limit, limit + 3)} | {"admin"}
    assert sorted(a.detail["username"] for a in limited) == sorted(refused)


def test_limiter_window_and_release() -> None:
    lim = LoginLimiter()
    keys = [("user", "a"), 2]
    r1 = lim.reserve([tuple(keys)], 10, now=0.0)
    r2 = lim.reserve([tuple(keys)], 10, now=1.0)
    assert not isinstance(r1, float) and not isinstance(r2, float)
    assert lim.reserve([tuple(keys)], 10, now=2.0) == pytest.approx(8.0)  # frees when the first one ages out
    lim.release(r2)  # that login succeeded
    assert not isinstance(lim.reserve([tuple(keys)], 10, now=3.0), float)
    assert not isinstance(lim.reserve([tuple(keys)], 10, now=10.5), float)  # r1 left the window


def test_limiter_forgets_keys_nobody_tries_again(monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setattr("backend.api.routes.auth.PRUNE_ABOVE_KEYS", 100)
    lim = LoginLimiter()
    for i in range(150):
        lim.reserve([(("user", f"u{i}"), 5)], 10, now=float(i) / 100)
    lim.reserve([(("user", "late"), 5)], 10, now=100.0)  # all the others left the window long ago
    assert len(lim._failures) == 1


def test_audit_client_ignores_forwarded_for_unless_the_peer_is_a_trusted_proxy(settings, app) -> None:  # noqa: ANN001
    from backend.api.app import create_app

    with TestClient(app) as c:
        c.post(LOGIN, json={"username": "admin", "password": "wrong"}, headers={"X-Forwarded-For": "10.9.9.9"})
        with app.state.session_factory() as db:
            assert db.scalars(select(AuditEntry.client)).all() == ["testclient"]  # the real peer
    proxied = create_app(settings.model_copy(update={"trusted_proxies": ["203.0.113.0/24"]}))
    with TestClient(proxied, client=("203.0.113.5", 4000)) as c:
        c.post(LOGIN, json={"username": "admin", "password": "wrong"},
               headers={"X-Forwarded-For": "6.6.6.6, 198.51.100.7, 203.0.113.9"})
    with TestClient(proxied, client=("192.0.2.1", 4000)) as c:  # not the proxy: the header is not believed
        c.post(LOGIN, json={"username": "admin", "password": "wrong"}, headers={"X-Forwarded-For": "10.1.1.1"})
    with proxied.state.session_factory() as db:
        clients = db.scalars(select(AuditEntry.client).order_by(AuditEntry.id)).all()
    # the rightmost address the trusted proxy appended, not what the client prepended (6.6.6.6)
    assert clients[-2:] == ["198.51.100.7", "192.0.2.1"]


def test_create_user_treats_password_whitespace_as_login_does(settings, client, monkeypatch) -> None:  # noqa: ANN001
    from backend import cli

    monkeypatch.setattr("sys.stdin", io.StringIO("  padded-password-1  \n"))
    rc = cli.main(["create-user", "padded", "--role", "researcher", "--password-stdin", "--db",
                   settings.database_url])
    assert rc == 0
    assert _try(client, "padded", "  padded-password-1  ") == 200  # what was typed
    assert _try(client, "padded", "padded-password-1") == 200  # login strips: so did create-user
    monkeypatch.setattr("sys.stdin", io.StringIO("   short   \n"))
    assert cli.main(["create-user", "short", "--role", "researcher", "--password-stdin", "--db",
                     settings.database_url]) == 2
    with client.app.state.session_factory() as db:
        assert db.scalar(select(User).where(User.username == "short")) is None

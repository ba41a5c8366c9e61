"""Auth: login/logout, cookie vs bearer, CSRF, timeouts, rate limit, roles; users."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

from sqlalchemy import select

from backend.storage.models import AuditEntry, AuthSession
from tests.conftest import PASSWORDS


def test_health_needs_no_auth(client) -> None:  # noqa: ANN001
    r = client.get("/api/v1/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["db"] == "ok" and body["version"]


def test_every_other_route_needs_auth(client, app) -> None:  # noqa: ANN001
    open_paths = {"/api/v1/health", "/api/v1/auth/login", "/api/v1/display/{token}/session"}
    checked = 0
    for path, ops in app.openapi()["paths"].items():
        if not path.startswith("/api/v1") or path in open_paths:
            continue
        url = path.replace("{session_id}", "1").replace("{patient_id}", "1").replace("{name}", "bench")
        for m in ops:
            r = client.request(m.upper(), url, json={})
            assert r.status_code == 401, (m, url, r.status_code)
            checked += 1
    assert checked >= 20


def test_login_bad_credentials_401_and_audited(client, app) -> None:  # noqa: ANN001
    r = client.post("/api/v1/auth/login", json={"username": "admin", "password": "wrong"})
    assert r.status_code == 401
    r = client.post("/api/v1/auth/login", json={"username": "nobody", "password": "wrong"})
    assert r.status_code == 401
    with app.state.session_factory() as db:
        actions = [a.action for a in db.scalars(select(AuditEntry))]
    assert actions.count("login_failed") == 2


def test_login_validation_422(client) -> None:  # noqa: ANN001
    r = client.post("/api/v1/auth/login", json={"username": "admin"})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "password"]
    r = client.post("/api/v1/auth/login", json={"username": "admin", "password": "x", "extra": 1})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "extra"]


def test_login_rate_limit(client) -> None:  # noqa: ANN001
    for _ in range(5):
        assert client.post("/api/v1/auth/login", json={"username": "clinician", "password": "nope"}).status_code == 401
    r = client.post("/api/v1/auth/login", json={"username": "clinician", "password": PASSWORDS["clinician"]})
    assert r.status_code == 429 and "Retry-After" in r.headers


def test_bearer_and_cookie_sessions_and_csrf(client) -> None:  # noqa: ANN001
    r = client.post("/api/v1/auth/login", json={"username": "clinician", "password": PASSWORDS["clinician"]})
    assert r.status_code == 200
    body = r.json()
    assert body["token_type"] == "bearer" and body["user"]["role"] == "clinician"
    set_cookie = r.headers.get_list("set-cookie")
    session_cookie = next(c for c in set_cookie if c.startswith("rehabloop_session="))
    assert "HttpOnly" in session_cookie and "SameSite=strict" in session_cookie
    # the cookie alone authenticates reads
    assert client.get("/api/v1/users/me").json()["username"] == "clinician"
    # a cookie-authenticated write without the CSRF header is refused
    r = client.post("/api/v1/patients", json={"code": "C1"})
    assert r.status_code == 403 and "CSRF" in r.json()["detail"]
    r = client.post("/api/v1/patients", json={"code": "C1"}, headers={"X-CSRF-Token": "wrong"})
    assert r.status_code == 403
    r = client.post("/api/v1/patients", json={"code": "C1"}, headers={"X-CSRF-Token": body["csrf_token"]})
    assert r.status_code == 201
    # bearer for scripts needs no CSRF token
    client.cookies.clear()
    h = {"Authorization": f"Bearer {body['access_token']}"}
    assert client.post("/api/v1/patients", json={"code": "C2"}, headers=h).status_code == 201
    # logout revokes the token server-side
    assert client.post("/api/v1/auth/logout", headers=h).status_code == 204
    assert client.get("/api/v1/users/me", headers=h).status_code == 401


def test_idle_and_absolute_timeouts(client, app, login) -> None:  # noqa: ANN001
    h = login("researcher")
    assert client.get("/api/v1/users/me", headers=h).status_code == 200
    with app.state.session_factory() as db:
        auth = db.scalars(select(AuthSession)).all()[-1]
        auth.last_seen_at = datetime.now(timezone.utc) - timedelta(hours=1)
        db.commit()
    assert client.get("/api/v1/users/me", headers=h).status_code == 401  # idle
    login2 = client.post("/api/v1/auth/login", json={"username": "admin", "password": PASSWORDS["admin"]})
    h2 = {"Authorization": f"Bearer {login2.json()['access_token']}"}
    client.cookies.clear()
    with app.state.session_factory() as db:
        auth = db.scalars(select(AuthSession).order_by(AuthSession.id)).all()[-1]
        auth.expires_at = datetime.now(timezone.utc) - timedelta(seconds=1)
        db.commit()
    assert client.get("/api/v1/users/me", headers=h2).status_code == 401  # absolute


def test_users_admin_only(client, login) -> None:  # noqa: ANN001
    new = {"username": "ana", "password": "long-enough-pw", "role": "clinician"}
    assert client.post("/api/v1/users", json=new, headers=login("clinician")).status_code == 403
    assert client.post("/api/v1/users", json=new, headers=login("researcher")).status_code == 403
    r = client.post("/api/v1/users", json=new, headers=login("admin"))
    assert r.status_code == 201 and r.json()["role"] == "clinician"
    assert client.post("/api/v1/users", json=new, headers=login("admin")).status_code == 409
    bad = client.post("/api/v1/users", json={**new, "username": "bo", "password": "short", "role": "boss"},
                      headers=login("admin"))
    assert bad.status_code == 422
    assert {tuple(e["loc"]) for e in bad.json()["detail"]} == {("body", "username"), ("body", "password"),
                                                               ("body", "role")}
    r = client.post("/api/v1/auth/login", json={"username": "ana", "password": "long-enough-pw"})
    assert r.status_code == 200
    assert client.get("/api/v1/users", headers=login("admin")).status_code == 200
    assert client.get("/api/v1/users", headers=login("researcher")).status_code == 403


def test_body_size_limit(client, login) -> None:  # noqa: ANN001
    big = "x" * (21 * 1024 * 1024)
    r = client.post("/api/v1/patients", content=big, headers={**login("clinician"), "Content-Type": "application/json"})
    assert r.status_code == 413

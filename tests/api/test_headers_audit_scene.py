"""Issue 11: security headers, tokens kept out of the access log, audited reads and ``GET /audit``, and the viser
3D view behind a per-start secret path with an Origin check."""

from __future__ import annotations

import asyncio
import logging
import socket

import httpx
import pytest
from sqlalchemy import select

from backend.api.security_headers import REDACTED, install_log_redaction, redact
from backend.storage.models import AuditEntry
from tests.api.test_sessions import create


def test_security_headers_on_the_dashboard_the_display_and_the_api(client, login, patient_id) -> None:  # noqa: ANN001
    r = client.get("/")
    csp = r.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "frame-ancestors 'none'" in csp and "'unsafe-inline'" not in csp
    assert r.headers["x-frame-options"] == "DENY"
    assert r.headers["x-content-type-options"] == "nosniff" and r.headers["referrer-policy"] == "no-referrer"
    d = client.get("/display/some-token")
    assert "frame-ancestors 'self'" in d.headers["content-security-policy"]
    assert d.headers["x-frame-options"] == "SAMEORIGIN"
    p = client.get(f"/api/v1/patients/{patient_id}", headers=login("clinician"))
    assert p.status_code == 200 and p.headers["cache-control"] == "no-store"
    assert p.headers["x-content-type-options"] == "nosniff"
    refused = client.get("/api/v1/patients")
    assert refused.status_code == 401 and refused.headers["cache-control"] == "no-store"
    js = client.get("/static/js/app.js")
    assert js.status_code == 200 and js.headers["x-content-type-options"] == "nosniff"
    assert "no-store" not in js.headers.get("cache-control", "")  # static files stay cacheable


def test_tokens_are_redacted_from_uvicorn_logs(caplog) -> None:  # noqa: ANN001
    install_log_redaction()
    install_log_redaction()  # idempotent
    assert sum(type(f).__name__ == "RedactSecrets" for f in logging.getLogger("uvicorn.access").filters) == 1
    with caplog.at_level(logging.INFO):
        # the shapes uvicorn writes: the access line, and the WebSocket line of its error logger
        logging.getLogger("uvicorn.access").info('%s - "%s %s HTTP/%s" %d', "127.0.0.1:5000", "GET",
                                                 "/api/v1/ws/sessions/3?token=SECRET1&x=1", "1.1", 101)
        logging.getLogger("uvicorn.error").info('%s - "WebSocket %s" [accepted]', ("127.0.0.1", 5000),
                                                "/api/v1/ws/sessions/3?ticket=SECRET2")
        logging.getLogger("uvicorn.access").info('%s - "%s %s HTTP/%s" %d', "127.0.0.1:5000", "GET",
                                                 "/api/v1/display/SECRET3/session", "1.1", 200)
    text = caplog.text
    assert "SECRET" not in text and text.count(REDACTED) == 3 and "&x=1" in text
    assert redact("/display/abc?token=def") == f"/display/{REDACTED}?token={REDACTED}"


def test_session_event_and_live_reads_are_audited_once_per_stretch(client, app, login,  # noqa: ANN001
                                                                   patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id)
    for _ in range(3):  # the live page polls: one entry per user and session per 5 min
        assert client.get(f"/api/v1/sessions/{s['id']}", headers=h).status_code == 200
        assert client.get(f"/api/v1/sessions/{s['id']}/events", headers=h).status_code == 200
    client.get(f"/api/v1/sessions/{s['id']}", headers=login("researcher"))
    tok = client.post(f"/api/v1/sessions/{s['id']}/display-token", headers=h).json()["token"]
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={tok}") as ws:
        ws.close()
    with app.state.session_factory() as db:
        rows = db.scalars(select(AuditEntry).where(AuditEntry.target_type == "session")).all()
    actions = sorted((a.action, a.user_id is not None) for a in rows)
    assert actions == [("display_view", False), ("session_events_read", True), ("session_read", True),
                       ("session_read", True)]
    assert all(a.target_id == s["id"] for a in rows)
    assert {a.detail.get("patient_id") for a in rows if a.action == "session_read"} == {patient_id}


def test_audit_log_api_admin_only_filters_and_pages(client, login, patient_id) -> None:  # noqa: ANN001
    admin = login("admin")
    assert client.get("/api/v1/audit", headers=login("clinician")).status_code == 403
    assert client.get("/api/v1/audit").status_code == 401
    for _ in range(3):
        client.post("/api/v1/auth/login", json={"username": "admin", "password": "wrong-pw"})
    page = client.get("/api/v1/audit", params={"action": "login_failed", "limit": 2}, headers=admin).json()
    assert [e["action"] for e in page["entries"]] == ["login_failed"] * 2 and page["next_before_id"]
    older = client.get("/api/v1/audit", params={"action": "login_failed", "limit": 2,
                                                "before_id": page["next_before_id"]}, headers=admin).json()
    assert len(older["entries"]) == 1 and older["next_before_id"] is None
    ids = [e["id"] for e in page["entries"] + older["entries"]]
    assert ids == sorted(ids, reverse=True)  # newest first, no entry twice
    both = client.get("/api/v1/audit", params=[("action", "login"), ("action", "patient_create")],
                      headers=admin).json()["entries"]
    assert {e["action"] for e in both} == {"login", "patient_create"}
    assert all(e["username"] for e in both)
    mine = client.get("/api/v1/audit", params={"target_type": "patient", "target_id": patient_id},
                      headers=admin).json()["entries"]
    assert [e["action"] for e in mine] == ["patient_create"]
    future = client.get("/api/v1/audit", params={"since": "2100-01-01T00:00:00Z"}, headers=admin).json()
    assert future["entries"] == []
    past = client.get("/api/v1/audit", params={"until": "2000-01-01T00:00:00+02:00"}, headers=admin).json()
    assert past["entries"] == []
    bad = client.get("/api/v1/audit", params={"limit": 0, "since": "yesterday"}, headers=admin)
    assert bad.status_code == 422 and {e["loc"][-1] for e in bad.json()["detail"]} == {"limit", "since"}
    for name, edge in (("since", "0001-01-01T00:00:00+01:00"), ("until", "9999-12-31T23:59:59-01:00")):
        bad = client.get("/api/v1/audit", params={name: edge}, headers=admin)  # was a 500 (OverflowError)
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", name]


# --------------------------------------------------------------------------------------------- the 3D view
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def scene():  # noqa: ANN201
    from backend.api.scene import LiveScene

    s = LiveScene("127.0.0.1", _free_port())
    yield s
    s.stop()


def _ws_outcome(url: str, origin: str | None) -> str:
    import viser
    import websockets

    async def main() -> str:
        try:
            async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                                          origin=origin, open_timeout=5) as ws:  # type: ignore[arg-type]
                await asyncio.wait_for(ws.recv(), 5)
                return "scene"
        except websockets.InvalidStatus as exc:
            return str(exc.response.status_code)

    from tests.api.test_live_ws import run_async

    return run_async(main)


def test_viser_scene_needs_the_secret_path_and_its_own_origin(scene) -> None:  # noqa: ANN001
    base = f"http://127.0.0.1:{scene.port}"
    assert len(scene.secret) >= 40 and scene.url == f"{base}/{scene.secret}/"
    assert httpx.get(f"{base}/", timeout=5).status_code == 404  # the page without the secret
    assert httpx.get(f"{base}/index.html", timeout=5).status_code == 404
    assert httpx.get(f"{base}/{scene.secret[:-1]}/", timeout=5).status_code == 404
    page = httpx.get(scene.url, timeout=5)
    assert page.status_code == 200 and "<html" in page.text[:2000].lower()
    ws = f"ws://127.0.0.1:{scene.port}"
    assert _ws_outcome(f"{ws}/", None) == "404"  # an unauthenticated client gets no scene
    assert _ws_outcome(f"{ws}/{scene.secret}", "http://evil.example") == "403"  # another page, even with it
    assert _ws_outcome(f"{ws}/{scene.secret}", f"http://127.0.0.1:{_free_port()}") == "403"  # another port
    assert _ws_outcome(f"{ws}/{scene.secret}", f"http://localhost:{scene.port}") == "scene"  # the view itself


def test_scene_api_hands_the_secret_path_to_logged_in_users_only(client, app, login, scene) -> None:  # noqa: ANN001
    assert client.get("/api/v1/scene").status_code == 401
    app.state.scene = scene
    try:
        info = client.get("/api/v1/scene", headers=login("researcher")).json()
    finally:
        app.state.scene = None
    assert info["enabled"] and info["path"] == f"/{scene.secret}/" and info["url"] == scene.url
    csp = client.get("/").headers["content-security-policy"]
    assert "frame-src localhost:8081 127.0.0.1:8081" in csp  # the configured port while no scene runs
    with app.state.session_factory() as db:
        assert db.scalars(select(AuditEntry.action).where(AuditEntry.action == "scene_view")).all() == ["scene_view"]

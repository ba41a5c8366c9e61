"""Issue 11: revocation reaches open live sockets; WebSocket tickets; the cookie's same-origin check with scheme.

Each close must come before the first heartbeat (sent after 5 s without frames): that is the "within 5 s" of the
issue, checked by order rather than by a clock."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import pytest
from sqlalchemy import select, update
from starlette.websockets import WebSocketDisconnect

from backend.storage.models import AuditEntry, AuthSession, DisplayToken
from tests.api.test_sessions import create
from tests.conftest import PASSWORDS


def _login(client, role: str) -> tuple[dict[str, str], str]:  # noqa: ANN001
    r = client.post("/api/v1/auth/login", json={"username": role, "password": PASSWORDS[role]})
    assert r.status_code == 200, r.text
    client.cookies.clear()
    token = r.json()["access_token"]
    return {"Authorization": f"Bearer {token}"}, token


def _closed_with(ws) -> WebSocketDisconnect:  # noqa: ANN001
    """The next message must be the close (not a heartbeat, which would mean >= 5 s without it)."""
    with pytest.raises(WebSocketDisconnect) as exc:
        msg = ws.receive_json()
        pytest.fail(f"got {msg} instead of the close")
    return exc.value


@pytest.fixture
def fast_recheck(app):  # noqa: ANN001, ANN201
    app.state.live_hub.recheck_s = 0.2  # the watcher's period; 2 s in service
    return app


def test_logout_closes_the_users_open_socket(client, login, patient_id) -> None:  # noqa: ANN001
    h, token = _login(client, "clinician")
    s = create(client, h, patient_id)
    other_h, other_token = _login(client, "clinician")  # a second login of the same user stays open
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={token}") as ws:
        with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={other_token}") as ws2:
            assert client.post("/api/v1/auth/logout", headers=h).status_code == 204
            closed = _closed_with(ws)
            assert closed.code == 4401 and closed.reason == "session ended"
            assert client.get(f"/api/v1/sessions/{s['id']}", headers=other_h).status_code == 200
            ws2.close()


def test_password_change_ends_every_login_and_its_sockets(client, patient_id) -> None:  # noqa: ANN001
    h, token = _login(client, "researcher")
    h2, _ = _login(client, "researcher")
    s = create(client, h, patient_id)
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={token}") as ws:
        r = client.post("/api/v1/users/me/password", headers=h2,
                        json={"current_password": PASSWORDS["researcher"], "new_password": "a-new-password-2"})
        assert r.status_code == 204, r.text
        closed = _closed_with(ws)
        assert closed.code == 4401 and closed.reason.startswith("session ended")
    assert client.get("/api/v1/users/me", headers=h).status_code == 401
    assert client.get("/api/v1/users/me", headers=h2).status_code == 401
    assert client.post("/api/v1/auth/login", json={"username": "researcher", "password": "a-new-password-2"}
                       ).status_code == 200


def test_password_change_checks_the_current_password(client) -> None:  # noqa: ANN001
    h, _ = _login(client, "researcher")
    r = client.post("/api/v1/users/me/password", headers=h,
                    json={"current_password": "wrong", "new_password": "a-new-password-2"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "current_password"]
    r = client.post("/api/v1/users/me/password", headers=h, json={"current_password": "x", "new_password": "short"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "new_password"]
    assert client.get("/api/v1/users/me", headers=h).status_code == 200


def test_deactivation_closes_sockets_and_reactivation_does_not_revive_tokens(client, login,  # noqa: ANN001
                                                                             patient_id) -> None:  # noqa: ANN001
    admin = login("admin")
    h, token = _login(client, "clinician")
    s = create(client, h, patient_id)
    uid = client.get("/api/v1/users/me", headers=h).json()["id"]
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={token}") as ws:
        r = client.patch(f"/api/v1/users/{uid}", json={"active": False}, headers=admin)
        assert r.status_code == 200 and r.json()["active"] is False
        closed = _closed_with(ws)
        assert closed.code == 4401 and "deactivated" in closed.reason
    assert client.patch(f"/api/v1/users/{uid}", json={"active": True}, headers=admin).status_code == 200
    assert client.get("/api/v1/users/me", headers=h).status_code == 401  # the old login stays dead
    assert client.post("/api/v1/auth/login", json={"username": "clinician", "password": PASSWORDS["clinician"]}
                       ).status_code == 200


def test_admin_password_reset_and_role_change(client, login) -> None:  # noqa: ANN001
    admin = login("admin")
    h, _ = _login(client, "researcher")
    uid = client.get("/api/v1/users/me", headers=h).json()["id"]
    r = client.patch(f"/api/v1/users/{uid}", json={"role": "clinician"}, headers=admin)
    assert r.status_code == 200 and r.json()["role"] == "clinician"
    assert client.get("/api/v1/users/me", headers=h).json()["role"] == "clinician"  # no stale cached role
    assert client.patch(f"/api/v1/users/{uid}", json={"password": "reset-password-9"}, headers=admin).status_code == 200
    assert client.get("/api/v1/users/me", headers=h).status_code == 401
    me = client.get("/api/v1/users/me", headers=admin).json()["id"]
    assert client.patch(f"/api/v1/users/{me}", json={"active": False}, headers=admin).status_code == 409
    assert client.patch(f"/api/v1/users/{uid}", json={"role": "boss"}, headers=admin).status_code == 422
    assert client.patch(f"/api/v1/users/{uid}", json={"active": False}, headers=h).status_code == 401
    assert client.patch("/api/v1/users/999999", json={"active": False}, headers=admin).status_code == 404


def test_revocation_outside_the_api_reaches_the_socket_through_the_watcher(client, app, fast_recheck,  # noqa: ANN001
                                                                            patient_id) -> None:  # noqa: ANN001
    h, token = _login(client, "clinician")
    s = create(client, h, patient_id)
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={token}") as ws:
        with app.state.session_factory() as db:  # e.g. another process, or an operator in the database
            db.execute(update(AuthSession).values(revoked=True))
            db.commit()
        closed = _closed_with(ws)
        assert closed.code == 4401 and closed.reason == "session ended"


def test_display_socket_is_closed_when_its_link_expires(client, app, fast_recheck, login,  # noqa: ANN001
                                                        patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id)
    tok = client.post(f"/api/v1/sessions/{s['id']}/display-token", headers=h).json()["token"]
    with app.state.session_factory() as db:  # expires one second from now: the in-memory deadline closes it
        db.execute(update(DisplayToken).values(expires_at=datetime.now(timezone.utc) + timedelta(seconds=1)))
        db.commit()
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={tok}") as ws:
        closed = _closed_with(ws)
        assert closed.code == 4401 and closed.reason == "link expired"
    tok2 = client.post(f"/api/v1/sessions/{s['id']}/display-token", headers=h).json()["token"]
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={tok2}") as ws:
        with app.state.session_factory() as db:  # shortened in the database after the socket opened
            db.execute(update(DisplayToken).values(expires_at=datetime.now(timezone.utc) - timedelta(seconds=1)))
            db.commit()
        closed = _closed_with(ws)
        assert closed.code == 4401 and closed.reason == "link expired"
    # a display that (re)connects after its link expired is told so too, not "not authenticated"
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={tok2}") as ws:
        closed = _closed_with(ws)
        assert closed.code == 4401 and closed.reason == "link expired"
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id'] + 1}?token={tok2}") as ws:  # not its session
        closed = _closed_with(ws)
        assert closed.code == 4401 and closed.reason == "not authenticated"


def test_ws_ticket_is_single_use_and_ends_with_its_login(client, app, patient_id) -> None:  # noqa: ANN001
    h, _ = _login(client, "clinician")
    s = create(client, h, patient_id)
    r = client.post("/api/v1/ws-ticket", headers=h)
    assert r.status_code == 201 and 0 < r.json()["expires_in_s"] <= 30
    ticket = r.json()["ticket"]
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?ticket={ticket}") as ws:
        assert client.post("/api/v1/auth/logout", headers=h).status_code == 204
        assert _closed_with(ws).code == 4401  # a ticket's socket belongs to the login that asked for it
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?ticket={ticket}") as ws:  # used already
        assert _closed_with(ws).code == 4401
    h, _ = _login(client, "clinician")
    unused = client.post("/api/v1/ws-ticket", headers=h).json()["ticket"]
    app.state.live_hub.tickets._tickets = {k: type(t)(t.user_id, t.auth_session_id, 0.0)
                                           for k, t in app.state.live_hub.tickets._tickets.items()}
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?ticket={unused}") as ws:  # expired
        assert _closed_with(ws).code == 4401
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?ticket=forged") as ws:
        assert _closed_with(ws).code == 4401
    with app.state.session_factory() as db:
        views = db.scalars(select(AuditEntry).where(AuditEntry.action == "live_view")).all()
    assert len(views) == 1 and views[0].target_id == s["id"] and views[0].detail["via"] == "ticket"


def test_cookie_socket_needs_the_same_origin_scheme_included(client, patient_id, login) -> None:  # noqa: ANN001
    s = create(client, login("clinician"), patient_id)
    r = client.post("/api/v1/auth/login", json={"username": "clinician", "password": PASSWORDS["clinician"]})
    assert r.status_code == 200  # the client now holds the session cookie
    url = f"/api/v1/ws/sessions/{s['id']}"
    for origin in ("https://testserver", "http://evil.example", "http://testserver.evil.example"):
        with client.websocket_connect(url, headers={"origin": origin}) as ws:
            assert _closed_with(ws).code == 4401, origin
    with client.websocket_connect(url, headers={"origin": "http://testserver"}) as ws:
        ws.close()  # accepted: no close came first


def test_unknown_session_is_4404_after_auth(client, login) -> None:  # noqa: ANN001
    _, token = _login(client, "clinician")
    with client.websocket_connect(f"/api/v1/ws/sessions/999999?token={token}") as ws:
        assert _closed_with(ws).code == 4404

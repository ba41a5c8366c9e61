"""Bad input everywhere gets a 4xx that can be encoded, never a 500: ids past 64 bits, NaN and Infinity,
subnormal numbers, LIKE wildcards, oversized chunked bodies, repeated query parameters; 405 lists every
method; timestamps carry their time zone; the pause/abort policy for researchers."""

from __future__ import annotations

import json
from datetime import datetime

import pytest
from fastapi.testclient import TestClient

from tests.api.test_sessions import create

BIG_IDS = [2**63, 2**64, 10**30]


@pytest.mark.parametrize("big", BIG_IDS)
def test_ids_past_64_bits_are_422_in_path_and_query(client, login, big) -> None:  # noqa: ANN001
    h = login("admin")
    for method, url in [("GET", f"/api/v1/sessions/{big}"), ("GET", f"/api/v1/sessions/{big}/events"),
                        ("POST", f"/api/v1/sessions/{big}/abort"), ("GET", f"/api/v1/patients/{big}"),
                        ("PATCH", f"/api/v1/patients/{big}"), ("GET", f"/api/v1/sessions?patient_id={big}"),
                        ("POST", f"/api/v1/alarms/{big}/ack"),
                        ("POST", f"/api/v1/sessions/{big}/alarms/ack")]:
        body = {"notes": "x"} if method == "PATCH" else (
            {"code": "A"} if url.endswith("alarms/ack") else None)
        r = client.request(method, url, headers=h, json=body)
        assert r.status_code == 422, (method, url, r.status_code, r.text)
    r = client.post("/api/v1/sessions", json={"patient_id": big, "protocol": "device_check"}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "patient_id"]


def test_largest_64_bit_id_is_404(client, login) -> None:  # noqa: ANN001
    h = login("admin")
    assert client.get(f"/api/v1/sessions/{2**63 - 1}", headers=h).status_code == 404
    assert client.get(f"/api/v1/patients/{2**63 - 1}", headers=h).status_code == 404


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_are_422_that_encode(client, login, patient_id, token) -> None:  # noqa: ANN001
    """The default handler echoed the NaN back and failed to encode it (500)."""
    h = {**login("clinician"), "Content-Type": "application/json"}
    for url, raw in [("/api/v1/patients", f'{{"code": "NAN1", "body_mass_kg": {token}}}'),
                     (f"/api/v1/patients/{patient_id}", f'{{"max_work_rate_w": {token}}}'),
                     ("/api/v1/sessions", f'{{"patient_id": {patient_id}, "protocol": "device_check", '
                                          f'"params": {{"duration_s": {token}}}}}'),
                     ("/api/v1/sessions", f'{{"patient_id": {patient_id}, "protocol": "vo2_control", '
                                          f'"params": {{"design_model": "custom", "custom_model": '
                                          f'{{"A": [1, {token}], "B": [0.5], "k": 1}}}}}}')]:
        method = "PATCH" if url.count("/") == 4 else "POST"
        r = client.request(method, url, content=raw, headers=h)
        assert r.status_code == 422, (url, r.status_code, r.text)
        body = json.loads(r.text)  # strict JSON: no NaN in the answer
        assert body["detail"] and all("loc" in d and "msg" in d for d in body["detail"])
        assert token not in r.text.replace("finite", "")


def test_subnormal_and_zero_refused_for_positive_quantities(
        client, login, patient_id) -> None:  # noqa: ANN001
    """A subnormal maximal work rate passed gt=0 and a SET ran with a 0 W target."""
    h = login("clinician")
    for value in (5e-324, 1e-310, 0.0, 1e-300):
        r = client.patch(f"/api/v1/patients/{patient_id}", json={"max_work_rate_w": value}, headers=h)
        assert r.status_code == 422, (value, r.text)
        r = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": "set",
                                                  "clock": "fast", "params": {"max_work_rate_w": value}},
                        headers=h)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "params", "max_work_rate_w"]


def test_booleans_are_not_numbers(client, login, patient_id) -> None:  # noqa: ANN001
    """Pydantic's lax mode read ``false`` as 0.0 (Schemathesis: a schema-violating request accepted)."""
    h = login("clinician")
    r = client.post("/api/v1/patients", json={"code": "BOOL1", "body_weight_support_pct": False}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "body_weight_support_pct"]
    r = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": "device_check",
                                              "params": {"duration_s": True}}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "params", "duration_s"]


def test_like_wildcards_in_q_are_literal(client, login) -> None:  # noqa: ANN001
    h = login("clinician")
    for code in ("AB_1", "ABX1", "CD-2"):
        assert client.post("/api/v1/patients", json={"code": code}, headers=h).status_code == 201
    codes = lambda q: sorted(p["code"] for p in client.get("/api/v1/patients", params={"q": q},  # noqa: E731
                                                            headers=h).json())
    assert codes("B_1") == ["AB_1"]
    assert codes("%") == []
    assert codes("_") == ["AB_1"]
    assert codes("\\") == []
    assert codes("ab") == ["ABX1", "AB_1"]


def test_repeated_scalar_query_parameter_is_422(client, login) -> None:  # noqa: ANN001
    r = client.get("/api/v1/patients?q=A&q=B", headers=login("clinician"))
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "q"]


def test_oversized_chunked_body_is_413(settings) -> None:  # noqa: ANN001
    from backend.api.app import create_app

    app = create_app(settings.model_copy(update={"max_body_bytes": 2048}))

    def chunks():  # noqa: ANN202 - no Content-Length: sent chunked
        for _ in range(8):
            yield b" " * 1024

    with TestClient(app) as c:
        r = c.post("/api/v1/auth/login", content=chunks(), headers={"Content-Type": "application/json"})
        assert r.status_code == 413, r.text
        assert "2048" in r.json()["detail"]
        big = b'{"username": "admin", "password": "' + b"x" * 4096 + b'"}'
        assert c.post("/api/v1/auth/login", content=big,
                      headers={"Content-Type": "application/json"}).status_code == 413


def test_405_allow_lists_every_method_of_the_path(client, login) -> None:  # noqa: ANN001
    r = client.delete("/api/v1/patients", headers=login("admin"))
    assert r.status_code == 405
    assert {m.strip() for m in r.headers["allow"].split(",")} >= {"GET", "POST"}
    r = client.put("/api/v1/sessions/1", headers=login("admin"))
    assert r.status_code == 405 and "GET" in r.headers["allow"]


def test_timestamps_carry_their_time_zone(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id)
    patient = client.get(f"/api/v1/patients/{patient_id}", headers=h).json()
    events = client.get(f"/api/v1/sessions/{s['id']}/events", headers=h).json()
    token = client.post(f"/api/v1/sessions/{s['id']}/display-token", headers=h).json()
    for value in (s["created_at"], patient["created_at"], patient["updated_at"], events[0]["at"],
                  token["expires_at"],
                  client.get(f"/api/v1/sessions/{s['id']}", headers=h).json()["created_at"]):
        assert datetime.fromisoformat(value).utcoffset() is not None, value


def test_alarm_times_carry_their_time_zone(client, login, patient_id) -> None:  # noqa: ANN001
    import time

    h = login("clinician")
    s = create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 60})
    assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=h).status_code == 200
    assert client.post("/api/v1/estop", headers=h).status_code == 200
    deadline = time.monotonic() + 10
    while not (alarms := client.get("/api/v1/alarms", headers=h).json()) and time.monotonic() < deadline:
        time.sleep(0.05)  # the e-stop's events are written right after the action
    assert alarms and all(datetime.fromisoformat(a["at"]).utcoffset() is not None for a in alarms)


def test_researcher_commands_only_own_sessions(client, login, patient_id) -> None:  # noqa: ANN001
    """Policy: a researcher may start/pause/resume/advance/abort only the sessions they created; clinicians
    and admins any; the e-stop stays open to everyone."""
    hc, hr = login("clinician"), login("researcher")
    theirs = create(client, hc, patient_id)
    for name in ("start", "pause", "resume", "advance", "abort"):
        r = client.post(f"/api/v1/sessions/{theirs['id']}/{name}", headers=hr)
        assert r.status_code == 403 and "created" in r.json()["detail"], (name, r.text)
    own = create(client, hr, patient_id)
    assert client.post(f"/api/v1/sessions/{own['id']}/abort", headers=hr).status_code == 200
    other_own = create(client, hr, patient_id)
    assert client.post(f"/api/v1/sessions/{other_own['id']}/abort", headers=hc).status_code == 200
    assert client.post(f"/api/v1/sessions/{theirs['id']}/abort", headers=login("admin")).status_code == 200
    assert client.post("/api/v1/estop", headers=hr).status_code == 200


def test_live_socket_with_an_id_past_64_bits_is_refused(client, login) -> None:  # noqa: ANN001
    """It overflowed in the database driver (OverflowError out of the socket handler)."""
    from starlette.websockets import WebSocketDisconnect

    token = login("admin")["Authorization"][7:]
    with pytest.raises(WebSocketDisconnect) as closed:
        with client.websocket_connect(f"/api/v1/ws/sessions/{2**64}?token={token}") as ws:
            ws.receive_json()
    assert closed.value.code == 1008

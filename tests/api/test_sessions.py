"""Sessions over the API: create/validate, lifecycle incl. 409s, results, events, samples CSV, e-stop, re-arm,
display tokens, protocols and presets."""

from __future__ import annotations

import csv
import io
import time

import pytest
from starlette.websockets import WebSocketDisconnect


def wait_state(client, h, sid, states, timeout=20.0):  # noqa: ANN001, ANN201
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = client.get(f"/api/v1/sessions/{sid}", headers=h).json()
        if body["state"] in states:
            return body
        time.sleep(0.02)
    raise AssertionError(f"session {sid} never reached {states}: {body}")


def create(client, h, patient_id, **kw):  # noqa: ANN001, ANN003, ANN201
    body = {"patient_id": patient_id, "protocol": "device_check", "clock": "fast", "params": {"duration_s": 5},
            **kw}
    r = client.post("/api/v1/sessions", json=body, headers=h)
    assert r.status_code == 201, r.text
    return r.json()


def test_protocols_and_presets(client, login) -> None:  # noqa: ANN001
    h = login("researcher")
    protos = {p["id"]: p for p in client.get("/api/v1/protocols", headers=h).json()}
    dc = protos["device_check"]
    assert dc["params_schema"]["properties"]["duration_s"]["maximum"] == 600
    assert [p["name"] for p in dc["phases"]] == ["tare", "stream"]
    presets = {p["id"]: p for p in client.get("/api/v1/presets", headers=h).json()}
    assert "device_check" in presets["bench"]["protocols"]


def test_fast_device_check_end_to_end(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("researcher")
    s = create(client, h, patient_id, seed=5)
    assert s["state"] == "created" and s["seed"] == 5 and s["preset"] == "bench"
    assert client.get(f"/api/v1/sessions/{s['id']}/results", headers=h).status_code == 409
    assert client.post(f"/api/v1/sessions/{s['id']}/pause", headers=h).status_code == 409
    r = client.post(f"/api/v1/sessions/{s['id']}/start", headers=h)
    assert r.status_code == 200
    assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=h).status_code == 409
    done = wait_state(client, h, s["id"], {"completed"})
    assert done["t_s"] == pytest.approx(7.0)
    res = client.get(f"/api/v1/sessions/{s['id']}/results", headers=h).json()
    assert res["pass"] is True and res["station"] == "bench"
    lc = next(c for c in res["channels"] if c["channel"] == "left_force_lb")
    assert abs(lc["offset"]) < 0.02 and 0.01 < lc["noise_sd"] < 0.03
    events = client.get(f"/api/v1/sessions/{s['id']}/events", headers=h).json()
    msgs = [e["message"] for e in events]
    assert msgs[:3] == ["created", "start", "phase tare started"]
    assert events[1]["username"] == "researcher"
    # samples back as CSV, merged on time
    r = client.get(f"/api/v1/sessions/{s['id']}/samples.csv?channels=left_force_lb,mocap.LASI_x_mm", headers=h)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0] == ["t_s", "load_cells.left_force_lb", "mocap.LASI_x_mm"]
    forces = [float(x[1]) for x in rows[1:] if x[1]]
    markers = [float(x[2]) for x in rows[1:] if x[2]]
    assert 390 <= len(forces) <= 425  # 7 s at 60 Hz, isolated dropouts
    assert 650 <= len(markers) <= 705
    times = [float(x[0]) for x in rows[1:]]
    assert times == sorted(times)
    r = client.get(f"/api/v1/sessions/{s['id']}/samples.csv?channels=nope", headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "channels"]
    chans = client.get(f"/api/v1/sessions/{s['id']}/channels", headers=h).json()
    left = next(c for c in chans if c["stream"] == "load_cells" and c["name"] == "left_force_lb")
    assert left["unit"] == "lb" and left["rate_hz"] == 60.0
    # the producer's descriptor is stored with the recording (migration 0002), so the results page colours by side
    assert left["side"] == "left" and left["role"] == "force"


def test_create_validation(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("researcher")
    bad = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": "device_check",
                                                "params": {"duration_s": 0, "bogus": 1}}, headers=h)
    assert bad.status_code == 422
    assert {tuple(e["loc"]) for e in bad.json()["detail"]} == {("body", "params", "duration_s"),
                                                               ("body", "params", "bogus")}
    r = client.post("/api/v1/sessions", json={"patient_id": 999, "protocol": "device_check"}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "patient_id"]
    r = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": "nope"}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "protocol"]
    r = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": "device_check",
                                              "preset": "nope"}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "preset"]
    r = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": "device_check",
                                              "clock": "slow"}, headers=h)
    assert r.status_code == 422
    assert client.get("/api/v1/sessions/999", headers=h).status_code == 404
    assert client.post("/api/v1/sessions/999/start", headers=h).status_code == 404


def test_realtime_pause_resume_advance_abort(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 60})
    client.post(f"/api/v1/sessions/{s['id']}/start", headers=h)
    assert client.post(f"/api/v1/sessions/{s['id']}/resume", headers=h).status_code == 409
    r = client.post(f"/api/v1/sessions/{s['id']}/pause", headers=h)
    assert r.status_code == 200
    wait_state(client, h, s["id"], {"paused"})
    assert client.post(f"/api/v1/sessions/{s['id']}/resume", headers=h).status_code == 200
    wait_state(client, h, s["id"], {"running"})
    assert client.post(f"/api/v1/sessions/{s['id']}/advance", headers=h).status_code == 200
    deadline = time.monotonic() + 5
    while client.get(f"/api/v1/sessions/{s['id']}", headers=h).json()["phase"] != "stream":
        assert time.monotonic() < deadline
        time.sleep(0.02)
    r = client.post(f"/api/v1/sessions/{s['id']}/abort", json={"reason": "patient tired"}, headers=h)
    assert r.status_code == 200
    body = wait_state(client, h, s["id"], {"aborted"})
    assert body["reason"] == "patient tired"
    res = client.get(f"/api/v1/sessions/{s['id']}/results", headers=h).json()
    assert res["partial"] is True
    kinds = [(e["kind"], e["message"]) for e in client.get(f"/api/v1/sessions/{s['id']}/events", headers=h).json()]
    for expected in [("command", "pause"), ("command", "resume"), ("command", "advance"), ("command", "abort")]:
        assert expected in kinds
    assert client.post(f"/api/v1/sessions/{s['id']}/abort", headers=h).status_code == 409


def test_abort_before_start(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id)
    assert client.post(f"/api/v1/sessions/{s['id']}/abort", headers=h).json()["state"] == "aborted"
    assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=h).status_code == 409


def test_estop_aborts_running_sessions_and_latches_until_rearm(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id, clock="realtime", params={"duration_s": 60})
    client.post(f"/api/v1/sessions/{s['id']}/start", headers=h)
    wait_state(client, h, s["id"], {"running"})
    r = client.post("/api/v1/estop", headers=login("researcher"))  # any user can press it
    assert r.status_code == 200 and s["id"] in r.json()["stopped_sessions"]
    body = wait_state(client, h, s["id"], {"aborted"})
    assert body["reason"] == "estop"
    # the e-stop acts first and writes its record just after (backend/api/estop_journal.py): wait for it
    deadline = time.monotonic() + 5.0
    while True:
        events = client.get(f"/api/v1/sessions/{s['id']}/events", headers=h).json()
        if any(e["kind"] == "estop" for e in events) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert any(e["kind"] == "estop" and e["username"] == "researcher" for e in events)
    # latched: a new session on that station cannot start before a person re-arms it
    s2 = create(client, h, patient_id)
    r = client.post(f"/api/v1/sessions/{s2['id']}/start", headers=h)
    assert r.status_code == 409 and "re-arm" in r.json()["detail"]
    stations = {st["name"]: st for st in client.get("/api/v1/stations", headers=h).json()}
    assert stations["bench"]["latched"] is True
    assert client.post("/api/v1/stations/bench/rearm", headers=login("researcher")).status_code == 403
    assert client.post("/api/v1/stations/bench/rearm", headers=h).status_code == 200
    assert client.post("/api/v1/stations/bench/rearm", headers=h).status_code == 409
    assert client.post(f"/api/v1/sessions/{s2['id']}/start", headers=h).status_code == 200
    wait_state(client, h, s2["id"], {"completed"})


def test_display_token_scoped_and_read_only(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id)
    other = create(client, h, patient_id)
    r = client.post(f"/api/v1/sessions/{s['id']}/display-token", headers=h)
    assert r.status_code == 201
    tok = r.json()["token"]
    assert r.json()["url"] == f"/display/{tok}"
    view = client.get(f"/api/v1/display/{tok}/session").json()
    assert view["session_id"] == s["id"] and "patient_id" not in view and "code" not in str(view)
    assert client.get("/api/v1/display/not-a-token/session").status_code == 401
    # a display token is no login: it opens nothing else
    dh = {"Authorization": f"Bearer {tok}"}
    assert client.get(f"/api/v1/sessions/{s['id']}", headers=dh).status_code == 401
    assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=dh).status_code == 401
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={tok}"):
        pass
    with pytest.raises(WebSocketDisconnect):  # refused before it is accepted
        with client.websocket_connect(f"/api/v1/ws/sessions/{other['id']}?token={tok}") as ws:
            ws.receive_json()


def test_alarm_acknowledgement_is_recorded(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id)
    r = client.post(f"/api/v1/sessions/{s['id']}/alarms/ack", json={"code": "watchdog", "t_s": 3.25}, headers=h)
    assert r.status_code == 201 and r.json()["acknowledged"] is True
    ev = client.get(f"/api/v1/sessions/{s['id']}/events", headers=h).json()[-1]
    assert ev["kind"] == "alarm_ack" and ev["username"] == "clinician" and ev["data"] == {"code": "watchdog",
                                                                                          "t_s": 3.25}
    bad = client.post(f"/api/v1/sessions/{s['id']}/alarms/ack", json={"code": "", "t_s": -1}, headers=h)
    assert bad.status_code == 422 and {tuple(e["loc"]) for e in bad.json()["detail"]} == {("body", "code"),
                                                                                        ("body", "t_s")}
    assert client.post("/api/v1/sessions/999/alarms/ack", json={"code": "x"}, headers=h).status_code == 404


def test_a_started_session_lists_the_phases_it_stored(client, login, patient_id, monkeypatch) -> None:  # noqa: ANN001
    """Issue 12, item 6: once started, a session's phases are the ones its start document stored
    (``sessions.start_doc``), not what today's protocol code would plan; before its start, today's plan."""
    from backend.domain.protocols.base import Phase
    from backend.domain.protocols.device_check import DeviceCheck

    h = login("researcher")
    s = create(client, h, patient_id, params={"tare_s": 1, "duration_s": 2})
    assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=h).status_code == 200
    wait_state(client, h, s["id"], {"completed"})
    # "completed" comes from the runner in memory; the recorder stores the run (start document first, results last)
    # from its own thread just after: wait for the results, so that the start document is surely stored
    deadline = time.monotonic() + 20
    while client.get(f"/api/v1/sessions/{s['id']}/results", headers=h).status_code != 200:
        assert time.monotonic() < deadline, "the run was never recorded"
        time.sleep(0.05)
    monkeypatch.setattr(DeviceCheck, "phases", lambda self, params: [Phase("changed", "Changed since", 1.0)])
    phases = client.get(f"/api/v1/sessions/{s['id']}", headers=h).json()["phases"]
    assert [(p["name"], p["duration_s"], p["kind"]) for p in phases] == [("tare", 1.0, "tare"),
                                                                          ("stream", 2.0, "stream")]
    fresh = create(client, h, patient_id)
    assert [p["name"] for p in fresh["phases"]] == ["changed"]


def test_results_versions_in_the_openapi_document(client) -> None:  # noqa: ANN001
    doc = client.get("/api/v1/openapi.json").json()
    paths, schemas = doc["paths"], doc["components"]["schemas"]
    ok = paths["/api/v1/sessions/{session_id}/reanalyze"]["post"]["responses"]
    assert ok["201"]["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/ReanalysisOut"}
    assert {"403", "404", "409", "503"} <= set(ok)
    listed = paths["/api/v1/sessions/{session_id}/results/versions"]["get"]["responses"]["200"]
    assert listed["content"]["application/json"]["schema"]["items"] == {
        "$ref": "#/components/schemas/ResultVersionOut"}
    one = paths["/api/v1/sessions/{session_id}/results/versions/{version}"]["get"]["responses"]
    assert one["200"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/ResultVersionDetailOut"}
    assert {"version", "analysis_version", "results"} <= set(schemas["ReanalysisOut"]["properties"])
    assert schemas["ResultVersionOut"]["properties"]["created_at"]["format"] == "date-time"


def test_session_list_filters_by_protocol_and_state(client, login, patient_id) -> None:  # noqa: ANN001
    """Issue 18 (found 8, 14): the trends and the previous-visit comparison ask for one protocol's completed
    sessions; ``?protocol=`` was silently ignored before, an unknown protocol is a 422 naming the field."""
    h = login("clinician")
    done = create(client, h, patient_id)
    client.post(f"/api/v1/sessions/{done['id']}/start", headers=h)
    wait_state(client, h, done["id"], {"completed"})
    waiting = create(client, h, patient_id)
    base = f"/api/v1/sessions?patient_id={patient_id}"
    ids = [s["id"] for s in client.get(f"{base}&protocol=device_check", headers=h).json()]
    assert done["id"] in ids and waiting["id"] in ids
    assert client.get(f"{base}&protocol=aba_gait", headers=h).json() == []
    completed = client.get(f"{base}&protocol=device_check&state=completed", headers=h).json()
    assert [s["id"] for s in completed] == [done["id"]]
    r = client.get(f"{base}&protocol=no_such_protocol", headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "protocol"]
    assert client.get(f"{base}&state=finished", headers=h).status_code == 422

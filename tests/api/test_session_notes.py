"""Issue 18 "clinician event markers": a note during a session ("patient stumbled") is stored as a session event at
the session's time, with who; refused (409) when the session does not run."""

from __future__ import annotations

from tests.api.test_sessions import create, wait_state


def test_a_note_is_an_event_at_the_session_time(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 2})
    assert client.post(f"/api/v1/sessions/{s['id']}/notes", json={"text": "too early"}, headers=h).status_code == 409
    client.post(f"/api/v1/sessions/{s['id']}/start", headers=h)
    wait_state(client, h, s["id"], {"running"})
    r = client.post(f"/api/v1/sessions/{s['id']}/notes", json={"text": "patient stumbled"}, headers=h)
    assert r.status_code == 201, r.text
    note = r.json()
    assert note["kind"] == "note" and note["username"] == "clinician" and note["t_s"] >= 0
    assert client.post(f"/api/v1/sessions/{s['id']}/notes", json={"text": ""}, headers=h).status_code == 422
    wait_state(client, h, s["id"], {"completed"})
    events = client.get(f"/api/v1/sessions/{s['id']}/events", headers=h).json()
    assert [e["message"] for e in events if e["kind"] == "note"] == ["patient stumbled"]
    assert client.post(f"/api/v1/sessions/{s['id']}/notes", json={"text": "late"}, headers=h).status_code == 409

"""``GET /sessions/{id}/wait?timeout=S`` (API_CONTRACT "Added"): the session once it has ended, or after S seconds;
authenticated, bounded, audited like a read."""

from __future__ import annotations

import time

from backend.storage.models import AuditEntry
from tests.api.test_sessions import create


def test_wait_returns_the_ended_session_or_after_the_timeout(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("researcher")
    s = create(client, h, patient_id, params={"tare_s": 0.5, "duration_s": 1})
    # not started: the answer comes after the timeout, with the session as it is
    t0 = time.monotonic()
    r = client.get(f"/api/v1/sessions/{s['id']}/wait", params={"timeout": 0.4}, headers=h)
    assert r.status_code == 200 and r.json()["state"] == "created"
    assert time.monotonic() - t0 >= 0.4
    assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=h).status_code == 200
    r = client.get(f"/api/v1/sessions/{s['id']}/wait", params={"timeout": 60}, headers=h)
    assert r.status_code == 200 and r.json()["state"] == "completed", r.json()
    # already ended: answered at once
    t0 = time.monotonic()
    assert client.get(f"/api/v1/sessions/{s['id']}/wait", headers=h).json()["state"] == "completed"
    assert time.monotonic() - t0 < 5.0
    with client.app.state.session_factory() as db:
        assert db.query(AuditEntry).filter_by(action="session_read", target_id=s["id"]).count() >= 1


def test_wait_is_bounded_and_needs_a_user(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    s = create(client, h, patient_id)
    r = client.get(f"/api/v1/sessions/{s['id']}/wait", params={"timeout": 601}, headers=h)
    assert r.status_code == 422 and "timeout" in r.text
    assert client.get("/api/v1/sessions/999999/wait", params={"timeout": 0}, headers=h).status_code == 404
    assert client.get(f"/api/v1/sessions/{s['id']}/wait", params={"timeout": 0}).status_code == 401



def test_wait_returns_once_the_end_is_recorded_with_what_the_patient_learnt(client, login) -> None:  # noqa: ANN001
    """The runner says "completed" at once, then computes its results (the VO2 model's breath fit: seconds of CPU)
    and the recorder stores them; the wait answers after both, so a script that creates the next protocol on
    that answer finds the model on the patient (the race a browser test of the clinician's views met)."""
    h = login("clinician")
    pid = client.post("/api/v1/patients", headers=h, json={
        "code": "WAIT-1", "body_mass_kg": 72, "max_work_rate_w": 98, "vo2_peak_ml_min": 3456}).json()["id"]
    r = client.post("/api/v1/sessions", headers=h, json={
        "patient_id": pid, "protocol": "vo2_identification", "clock": "fast", "preset": "vo2_sa", "seed": 1,
        "params": {"rest_s": 20, "passive_s": 60, "prbs_s": 420, "discard_s": 20, "settle_s": 10,
                   "passive_vo2_window_s": 40}})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code == 200
    done = client.get(f"/api/v1/sessions/{sid}/wait", params={"timeout": 180}, headers=h).json()
    assert done["state"] == "completed" and done["ended_at"] is not None, done
    # no wait, no retry: the patient's record already has the model the identification stored
    assert "vo2_model" in client.get(f"/api/v1/patients/{pid}", headers=h).json()["models"]

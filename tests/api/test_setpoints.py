"""``POST /sessions/{id}/setpoint`` (issue 16: the clinician's live "throttle"): a realtime fes_cadence session in
its own process gets the set point down the command pipe, applies it at its next tick (the controller's recorded
reference moves), records it as a session event with the user, and shows it in the live frames; 422 naming the
field for a value outside the declared bounds or an unknown name, 409 unless the session is running or paused,
403 for a researcher on someone else's session."""

from __future__ import annotations

import time

import numpy as np

from tests.api.test_sessions import create, wait_state

THROTTLE = {"session": "tracking", "reference": "throttle", "level_rpm": 15.0, "rest_s": 0.5, "track_s": 60.0}


def _post(client, h, sid, name, value):  # noqa: ANN001, ANN202
    return client.post(f"/api/v1/sessions/{sid}/setpoint", json={"name": name, "value": value}, headers=h)


def test_a_live_set_point_reaches_a_realtime_session_in_its_process(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    token = h["Authorization"].split()[1]
    s = create(client, h, patient_id, protocol="fes_cadence", clock="realtime", preset="fes_trike_empty",
               params=THROTTLE)
    sid = s["id"]
    assert _post(client, h, sid, "reference_rpm", 20.0).status_code == 409  # not started yet
    manager = client.app.state.manager
    with client.websocket_connect(f"/api/v1/ws/sessions/{sid}?token={token}") as ws:
        assert client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code == 200
        assert type(manager.runners[sid]).__name__ == "ProcessRunner"  # the realtime path: its own process
        body = wait_state(client, h, sid, {"running"})
        deadline = time.monotonic() + 20
        while body["phase"] != "track":  # the RST design is done and the controller engaged
            assert time.monotonic() < deadline, body
            time.sleep(0.05)
            body = client.get(f"/api/v1/sessions/{sid}", headers=h).json()
        # out of bounds or unknown: 422 at the field, nothing queued
        r = _post(client, h, sid, "reference_rpm", 57.0)
        assert r.status_code == 422, r.text
        (err,) = r.json()["detail"]
        assert err["loc"] == ["body", "value"] and "within 0-56 rpm" in err["msg"]
        r = _post(client, h, sid, "speed", 20.0)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "name"]
        assert "accepted: reference_rpm" in r.json()["detail"][0]["msg"]
        r = _post(client, h, sid, "reference_rpm", 25.0)
        assert r.status_code == 200, r.text
        assert r.json()["state"] == "running"
        # the live frames show the new value
        seen = None
        deadline = time.monotonic() + 10
        while seen != 25.0:
            assert time.monotonic() < deadline, seen
            msg = ws.receive_json()
            if msg["type"] == "frame" and msg["live"].get("setpoints"):
                (sp,) = msg["live"]["setpoints"]
                assert (sp["name"], sp["unit"], sp["low"], sp["high"]) == ("reference_rpm", "rpm", 0.0, 56.0)
                seen = sp["value"]
    time.sleep(1.0)  # a few 5 Hz control steps on 25 rpm
    # paused still takes it (applied at the next tick of the paused loop)
    assert client.post(f"/api/v1/sessions/{sid}/pause", headers=h).status_code == 200
    wait_state(client, h, sid, {"paused"})
    assert _post(client, h, sid, "reference_rpm", 18.0).status_code == 200
    assert client.post(f"/api/v1/sessions/{sid}/resume", headers=h).status_code == 200
    time.sleep(1.0)
    assert client.post(f"/api/v1/sessions/{sid}/abort", headers=h).status_code == 200
    wait_state(client, h, sid, {"aborted"})
    assert _post(client, h, sid, "reference_rpm", 20.0).status_code == 409  # ended
    events = client.get(f"/api/v1/sessions/{sid}/events", headers=h).json()
    sets = [e for e in events if e["kind"] == "command" and e["message"].startswith("setpoint")]
    assert [(e["message"], e["username"], e["data"]) for e in sets] == [
        ("setpoint reference_rpm = 25 rpm", "clinician", {"setpoint": "reference_rpm", "value": 25.0}),
        ("setpoint reference_rpm = 18 rpm", "clinician", {"setpoint": "reference_rpm", "value": 18.0})]
    # the controller's recorded reference moved 15 -> 25 -> 18 rpm, after each command's session time
    rows = client.get(f"/api/v1/sessions/{sid}/samples.csv?channels=ctrl_cadence.reference_rpm", headers=h).text
    data = np.array([[float(x) for x in line.split(",")] for line in rows.splitlines()[1:] if line.split(",")[1]])
    t, ref = data[:, 0], data[:, 1]
    assert [float(v) for v in ref[np.r_[True, np.diff(ref) != 0]]] == [15.0, 25.0, 18.0]
    t25 = float(t[np.argmax(ref == 25.0)])
    assert sets[0]["t_s"] <= t25 <= sets[0]["t_s"] + 0.2 + 1e-6  # the next 5 Hz control step
    res = client.get(f"/api/v1/sessions/{sid}/results", headers=h).json()
    assert [s["to_rpm"] for s in res["steps"]][:1] == [25.0]


def test_who_may_set_and_what(client, login, patient_id) -> None:  # noqa: ANN001
    hc, hr = login("clinician"), login("researcher")
    theirs = create(client, hc, patient_id, protocol="fes_cadence", clock="realtime", preset="fes_trike_empty",
                    params=THROTTLE)
    assert client.post(f"/api/v1/sessions/{theirs['id']}/start", headers=hc).status_code == 200
    wait_state(client, hc, theirs["id"], {"running"})
    r = _post(client, hr, theirs["id"], "reference_rpm", 20.0)
    assert r.status_code == 403 and "created by someone else" in r.json()["detail"]
    # bad bodies: 422 before anything else
    r = client.post(f"/api/v1/sessions/{theirs['id']}/setpoint", json={"name": "reference_rpm", "value": "fast"},
                    headers=hc)
    assert r.status_code == 422
    r = client.post(f"/api/v1/sessions/{theirs['id']}/setpoint", json={"name": "reference_rpm", "value": True},
                    headers=hc)
    assert r.status_code == 422
    assert client.post(f"/api/v1/sessions/{theirs['id']}/abort", headers=hc).status_code == 200
    wait_state(client, hc, theirs["id"], {"aborted"})
    # a researcher on their own session: allowed; a protocol that declares none: 422 naming the field
    own = create(client, hr, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 60})
    assert client.post(f"/api/v1/sessions/{own['id']}/start", headers=hr).status_code == 200
    wait_state(client, hr, own["id"], {"running"})
    r = _post(client, hr, own["id"], "reference_rpm", 20.0)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "name"]
    assert "none with these parameters" in r.json()["detail"][0]["msg"]
    assert client.post(f"/api/v1/sessions/{own['id']}/abort", headers=hr).status_code == 200
    wait_state(client, hr, own["id"], {"aborted"})
    assert _post(client, hr, 999_999, "reference_rpm", 20.0).status_code == 404

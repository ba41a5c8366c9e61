"""The LSL bridge through the API (issue 13's "done means"): an admin configures a station with the ``lsl`` driver,
``rehabloop device-emulator`` is its device app, the connection check passes, a realtime ``device_check`` runs on
it in its own session process to completion with results; while a session runs the connection check answers
with that session's own stream health (carried from its process in the live frames); the device app restarts,
the next session finds it again, and a pulled plug (the emulator killed) faults that session safely: ``faulted``
with an alarm, the station latched."""

from __future__ import annotations

import os
import time

import pytest

from backend.services import stations as stations_service
from tests.api.test_sessions import create, wait_state
from tests.integration.lsl_helpers import emulator

A = "/api/v1/stations"


@pytest.mark.slow
def test_lsl_station_through_the_api_runs_and_a_pulled_plug_faults(client, login, patient_id,  # noqa: ANN001
                                                                   monkeypatch) -> None:  # noqa: ANN001
    name = f"LSL bench {os.getpid()}"
    ha, hc = login("admin"), login("clinician")
    with emulator("bench", "bench", 6, name=name) as (_, proc):
        r = client.post(A, headers=ha, json={"name": name, "kind": "bench", "driver": "lsl", "source_id": name,
                                              "options": {"transport_ms": 100.0, "device_timeout_ms": 1000.0}})
        assert r.status_code == 201, r.text
        # the check runs in the station's own thread (HealthChecks): "checking" until it has measured
        deadline = time.monotonic() + 30
        while True:
            health = client.get(f"{A}/{name}/health", headers=hc).json()
            if health["checked"] or time.monotonic() > deadline:
                break
            assert "checking the connection" in health["problems"][0], health
        assert health["ready"] is True and health["problems"] == [], health
        assert {s["name"] for s in health["streams"] if s["connected"]} >= {"load_cells", "mocap"}
        s = create(client, hc, patient_id, station=name, clock="realtime", params={"tare_s": 0.5, "duration_s": 1.5})
        assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=hc).status_code == 200
        done = wait_state(client, hc, s["id"], {"completed", "faulted", "aborted"}, timeout=40)
        assert done["state"] == "completed", done
        res = client.get(f"/api/v1/sessions/{s['id']}/results", headers=hc).json()
        assert (res.get("results") or res)["pass"] is True, res
    # the device app restarts between sessions (a new process, the same source id): the next session finds it
    with emulator("bench", "bench", 6, name=name) as (_, proc):
        # the pulled plug: a long session, the emulator killed while it runs
        s2 = create(client, hc, patient_id, station=name, clock="realtime", params={"tare_s": 0.5, "duration_s": 30})
        assert client.post(f"/api/v1/sessions/{s2['id']}/start", headers=hc).status_code == 200
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:  # running in its process, on the device's samples (not only started)
            body = client.get(f"/api/v1/sessions/{s2['id']}", headers=hc).json()
            if body["state"] != "running" or (body["phase"] == "stream" and body["phase_elapsed_s"] > 0.3):
                break
            time.sleep(0.05)
        assert body["state"] == "running", body
        # the connection check while it runs: the session's own inlets' health (its live frames, ~1 Hz, carried
        # from the session process), not a second probe beside it
        probes: list[str] = []
        real_probe = stations_service.driver_probe
        monkeypatch.setattr(stations_service, "driver_probe",
                            lambda driver: (probes.append(driver), real_probe(driver))[1])
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            live = client.get(f"{A}/{name}/health", headers=hc).json()
            if live.get("session_id") == s2["id"] and all(h["measured_rate_hz"] for h in live["streams"]):
                break  # the first report may come before the streams' first samples
            time.sleep(0.1)
        assert live.get("session_id") == s2["id"] and live["ready"] is True, live
        by = {h["name"]: h for h in live["streams"]}
        assert by["load_cells"]["measured_rate_hz"] == pytest.approx(60.0, rel=0.1), by
        assert by["mocap"]["measured_rate_hz"] == pytest.approx(100.0, rel=0.1), by
        for h in by.values():
            assert h["connected"] and h["jitter_ms"] is not None and h["clock_offset_s"] is not None, h
            assert h["last_sample_age_s"] is not None and h["last_sample_age_s"] < 1.0, h
        assert probes == []
        monkeypatch.undo()
        proc.kill()
        ended = wait_state(client, hc, s2["id"], {"completed", "faulted", "aborted"}, timeout=20)
    assert ended["state"] == "faulted", ended
    assert "device_error" in (ended["reason"] or "") or "watchdog" in (ended["reason"] or ""), ended
    events = client.get(f"/api/v1/sessions/{s2['id']}/events", headers=hc).json()
    assert any(e["kind"] == "alarm" for e in events), events
    # the latch comes with the session's stop document, after its results (the state is faulted before that)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        row = next(r for r in client.get(A, headers=hc).json() if r["name"] == name)
        if row["latched"]:
            break
        time.sleep(0.05)
    assert row["latched"] is True, (ended["reason"], row)

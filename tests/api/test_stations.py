"""Stations as configured instances (issue 13, items 1 and 4; API_CONTRACT.md "Added"): the default
configuration, admin CRUD with field-level 422s, roles, audit; one running session per station (409 naming the
holder) and two stations at once; a station's own stop, latch and re-arm; the connection check and a start
refused naming the stream."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Iterator, Sequence

import pytest

from backend.domain.devices import station_config
from backend.domain.devices.base import ActuatorSpec, StationInfo
from backend.domain.devices.registry import LimitedStation
from backend.domain.devices.station_config import ActuatorLimit, StationConfig, StreamHealth, apply_limits, assess
from tests.api.test_sessions import create, wait_state

A = "/api/v1/stations"
CONTRACT_FIELDS = {"name", "kind", "driver", "preset", "source_id", "enabled", "state", "session_id"}
RT = {"clock": "realtime", "params": {"tare_s": 0.5, "duration_s": 60}}


def _audit_actions(client, login) -> list[str]:  # noqa: ANN001
    page = client.get("/api/v1/audit", params={"target_type": "station", "limit": 100}, headers=login("admin"))
    assert page.status_code == 200, page.text
    return [e["action"] for e in page.json()["entries"]]


def test_default_configuration_one_sim_station_per_kind(client, login, patient_id) -> None:  # noqa: ANN001
    rows = client.get(A, headers=login("researcher")).json()
    by_name = {r["name"]: r for r in rows}
    assert set(by_name) == {"bench", "ndt", "lokomat", "lokomat_vo2", "fes_trike", "sckafo"}
    for r in rows:
        assert CONTRACT_FIELDS <= set(r), r
        assert (r["kind"], r["driver"], r["state"], r["enabled"], r["latched"]) == (r["name"], "sim", "ready", True,
                                                                                    False)
    assert "aba_gait" in by_name["ndt"]["protocols"]
    # a session that names no station gets the default station of its protocol's kind
    h = login("clinician")
    assert create(client, h, patient_id)["station"] == "bench"
    s = client.post("/api/v1/sessions", headers=h, json={"patient_id": patient_id, "protocol": "aba_gait",
                                                         "clock": "fast", "params": {}})
    assert s.status_code == 201 and s.json()["station"] == "ndt", s.text
    r = client.post("/api/v1/sessions", headers=h, json={"patient_id": patient_id, "protocol": "device_check",
                                                         "clock": "fast", "station": "nowhere"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "station"], r.text
    r = client.post("/api/v1/sessions", headers=h, json={"patient_id": patient_id, "protocol": "aba_gait",
                                                         "clock": "fast", "station": "lokomat"})
    assert r.status_code == 422 and "does not run aba_gait" in r.text
    # a session recorded before revision 0004 has no station: it starts on the default station of its preset's kind
    from backend.storage.models import TrainingSession

    old = create(client, h, patient_id, preset="ndt_patient_1")
    with client.app.state.session_factory() as db:
        db.get(TrainingSession, old["id"]).station = None
        db.commit()
    assert client.post(f"/api/v1/sessions/{old['id']}/start", headers=h).status_code == 200
    assert client.app.state.manager.session_station[old["id"]] == "ndt"
    wait_state(client, h, old["id"], {"completed"})
    # with nothing configured, the defaults come back at the next start
    store = client.app.state.manager.station_store
    for name in store.names():
        assert client.delete(f"{A}/{name}", headers=login("admin")).status_code == 204
    assert client.get(A, headers=h).json() == []
    r = client.post("/api/v1/sessions", headers=h, json={"patient_id": patient_id, "protocol": "device_check",
                                                         "clock": "fast"})
    assert r.status_code == 422 and "no enabled station of kind bench" in r.text
    store.load()
    assert len(client.get(A, headers=h).json()) == 6


def test_crud_roles_and_audit(client, login, patient_id) -> None:  # noqa: ANN001
    body = {"name": "NDT 2", "kind": "ndt", "driver": "sim", "location": "gym, room 2", "preset": "ndt_patient_2"}
    assert client.post(A, json=body, headers=login("clinician")).status_code == 403
    assert client.post(A, json=body, headers=login("researcher")).status_code == 403
    ha = login("admin")
    r = client.post(A, json=body, headers=ha)
    assert r.status_code == 201, r.text
    assert r.json()["state"] == "ready" and r.json()["location"] == "gym, room 2"
    assert client.post(A, json=body, headers=ha).status_code == 409  # the name is taken
    assert client.get(f"{A}/NDT 2", headers=login("researcher")).json()["preset"] == "ndt_patient_2"
    # a session on it gets its virtual patient
    s = create(client, login("clinician"), patient_id, protocol="aba_gait", params={}, station="NDT 2")
    assert (s["station"], s["preset"]) == ("NDT 2", "ndt_patient_2")
    assert client.patch(f"{A}/NDT 2", json={"location": "room 3"}, headers=login("clinician")).status_code == 403
    assert client.patch(f"{A}/NDT 2", json={"location": "room 3"}, headers=ha).json()["location"] == "room 3"
    put = client.put(f"{A}/NDT 2", json={**body, "location": "room 4"}, headers=ha)
    assert put.status_code == 200 and put.json()["location"] == "room 4", put.text
    # disabled: offline, no new session on it
    assert client.post(f"{A}/NDT 2/disable", headers=ha).json()["state"] == "offline"
    r = client.post("/api/v1/sessions", headers=ha, json={"patient_id": patient_id, "protocol": "aba_gait",
                                                          "clock": "fast", "station": "NDT 2"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "station"], r.text
    assert client.post(f"{A}/NDT 2/enable", headers=ha).json()["state"] == "ready"
    assert client.delete(f"{A}/NDT 2", headers=login("clinician")).status_code == 403
    assert client.delete(f"{A}/NDT 2", headers=ha).status_code == 204
    assert client.get(f"{A}/NDT 2", headers=ha).status_code == 404
    actions = _audit_actions(client, login)
    assert actions.count("station_create") == 1 and actions.count("station_update") == 4
    assert "station_delete" in actions


#: (a change of a valid body, where the 422 points)
INVALID = [
    ({"kind": "rocket"}, ["body", "kind"]),
    ({"name": "no/slash"}, ["body", "name"]),
    ({"driver": "telepathy"}, ["body", "driver"]),
    ({"preset": "lokomat_s1"}, ["body", "preset"]),
    ({"streams": [{"stream": "ropes", "device_name": "NDT"}]}, ["body", "streams", "0", "stream"]),
    ({"streams": [{"stream": "load_cells", "device_name": "NDT",
                   "channels": [{"channel": "nope_lb", "device_channel": "c1", "device_unit": "N"}]}]},
     ["body", "streams", "0", "channels", "0", "channel"]),
    ({"limits": [{"actuator": "left_motor_rate_khz", "low": 0.0, "high": 1e6, "safe_value": 0.0}]},
     ["body", "limits", "0", "high"]),
    ({"limits": [{"actuator": "left_motor_rate_khz", "low": 0.0, "high": 1.0, "safe_value": 2.0}]},
     ["body", "limits", "0"]),
    ({"enabled": 1.5}, ["body", "enabled"]),
]


def test_validation_is_a_field_level_422_and_a_station_only_narrows_limits(client, login) -> None:  # noqa: ANN001
    ha = login("admin")
    for change, loc in INVALID:
        r = client.post(A, json={"name": "NDT 3", "kind": "ndt", **change}, headers=ha)
        assert r.status_code == 422, (change, r.text)
        assert loc in [[str(p) for p in d["loc"]] for d in r.json()["detail"]], (change, r.json())
    assert client.get(f"{A}/NDT 3", headers=ha).status_code == 404  # nothing stored
    r = client.patch(f"{A}/ndt", json={"limits": [{"actuator": "left_motor_rate_khz", "low": 0.0, "high": 0.5,
                                                   "safe_value": 0.0}]}, headers=ha)
    assert r.status_code == 200, r.text
    assert r.json()["limits"][0]["high"] == 0.5
    r = client.patch(f"{A}/ndt", json={"limits": [{"actuator": "left_motor_rate_khz", "low": -11.0, "high": 0.5,
                                                   "safe_value": 0.0}]}, headers=ha)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "limits", "0", "low"], r.text
    r = client.put(f"{A}/ndt", json={"name": "other", "kind": "ndt"}, headers=ha)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "name"]


@pytest.mark.slow
def test_one_session_per_station_two_stations_at_once_own_stop_and_rearm(client, login, patient_id) -> None:  # noqa: ANN001
    ha, hc, hr = login("admin"), login("clinician"), login("researcher")
    assert client.post(A, json={"name": "Bench 2", "kind": "bench"}, headers=ha).status_code == 201
    first = create(client, hc, patient_id, **RT)
    other = create(client, hr, patient_id, station="Bench 2", **RT)
    waiting = create(client, hr, patient_id, station="bench", **RT)
    assert client.post(f"/api/v1/sessions/{first['id']}/start", headers=hc).status_code == 200
    assert client.post(f"/api/v1/sessions/{other['id']}/start", headers=hr).status_code == 200
    wait_state(client, hc, first["id"], {"running"})
    wait_state(client, hr, other["id"], {"running"})  # two stations, two sessions at once
    # the busy station: 409 naming the session and the user, at creation (station named) and at start
    r = client.post("/api/v1/sessions", headers=hr, json={"patient_id": patient_id, "protocol": "device_check",
                                                          "station": "bench", **RT})
    assert r.status_code == 409 and f"session {first['id']}" in r.json()["detail"], r.text
    assert "clinician" in r.json()["detail"]
    r = client.post(f"/api/v1/sessions/{waiting['id']}/start", headers=hr)
    assert r.status_code == 409 and f"session {first['id']}" in r.json()["detail"] and "clinician" in r.text
    rows = {s["name"]: s for s in client.get(A, headers=hr).json()}
    assert (rows["bench"]["state"], rows["bench"]["session_id"]) == ("in_use", first["id"])
    assert rows["bench"]["holder"]["username"] == "clinician"
    assert (rows["Bench 2"]["state"], rows["Bench 2"]["session_id"]) == ("in_use", other["id"])
    # a station in use keeps its kind and driver
    r = client.patch(f"{A}/bench", json={"preset": "bench"}, headers=ha)
    assert r.status_code == 409 and f"session {first['id']}" in r.text
    # the station's own stop (open to every user): that session ends, that station latches, the other goes on
    stop = client.post(f"{A}/bench/stop", headers=hr)
    assert stop.status_code == 200, stop.text
    assert stop.json()["stopped_sessions"] == [first["id"]] and stop.json()["latched"] is True
    assert wait_state(client, hc, first["id"], {"aborted"})["reason"] == "estop"
    assert client.get(f"/api/v1/sessions/{other['id']}", headers=hr).json()["state"] == "running"
    rows = {s["name"]: s for s in client.get(A, headers=hr).json()}
    assert (rows["bench"]["state"], rows["bench"]["latch_reason"]) == ("latched", "station stop")
    assert rows["Bench 2"]["state"] == "in_use"
    r = client.post(f"/api/v1/sessions/{waiting['id']}/start", headers=hr)
    assert r.status_code == 409 and "re-arm" in r.json()["detail"]
    events = client.get(f"/api/v1/sessions/{first['id']}/events", headers=hc).json()
    assert any(e["kind"] == "estop" and e["message"] == "station bench stopped" and e["username"] == "researcher"
               for e in events)
    assert client.post(f"{A}/bench/rearm", headers=hr).status_code == 403
    assert client.post(f"{A}/bench/rearm", headers=hc).status_code == 200
    assert client.post(f"{A}/bench/rearm", headers=hc).status_code == 409
    assert client.post(f"{A}/Bench 2/rearm", headers=hc).status_code == 409  # never latched
    assert client.post(f"{A}/nowhere/rearm", headers=hc).status_code == 404
    assert client.post(f"/api/v1/sessions/{waiting['id']}/start", headers=hr).status_code == 200
    for sid in (waiting["id"], other["id"]):
        assert client.post(f"/api/v1/sessions/{sid}/abort", headers=hc).status_code == 200
        wait_state(client, hc, sid, {"aborted"})
    assert "station_stop" in _audit_actions(client, login)
    # the global e-stop latches every configured station
    client.post("/api/v1/estop", headers=hr)
    assert all(s["latched"] for s in client.get(A, headers=hr).json())


class _FakeStation:
    def __init__(self, info: StationInfo) -> None:
        self.info = info

    def stop(self) -> None:
        pass


@pytest.fixture
def fake_driver(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, Any]]:
    """A driver ``fake`` whose probe reports what the test puts in ``report`` (a real driver's connection check)."""
    state: dict[str, Any] = {"report": [], "lock": None, "under_lock": []}

    def probe(config: StationConfig, info: StationInfo) -> Sequence[StreamHealth]:
        if state["lock"] is not None:  # a probe takes seconds: never under the manager's lock
            state["under_lock"].append(state["lock"]._is_owned())
        return state["report"]

    monkeypatch.setitem(station_config._DRIVERS, "fake", lambda config, info, patient: _FakeStation(info))
    monkeypatch.setitem(station_config._PROBES, "fake", probe)
    yield state


def test_health_of_sim_and_real_stations_and_a_start_refused_naming_the_stream(
        client, login, patient_id, fake_driver) -> None:  # noqa: ANN001
    hr = login("researcher")
    sim = client.get(f"{A}/bench/health", headers=hr).json()
    assert sim["ready"] is True and sim["problems"] == []
    assert {(s["name"], s["expected_rate_hz"], s["measured_rate_hz"], s["connected"]) for s in sim["streams"]} == {
        ("load_cells", 60.0, 60.0, True), ("mocap", 100.0, 100.0, True)}
    assert client.get(f"{A}/nowhere/health", headers=hr).status_code == 404
    assert client.post(A, json={"name": "Lab bench", "kind": "bench", "driver": "fake"},
                       headers=login("admin")).status_code == 201
    fake_driver["report"] = [StreamHealth(name="load_cells", expected_rate_hz=60.0, measured_rate_hz=59.8,
                                          connected=True, last_sample_age_s=0.01, channel_count=2)]
    h = client.get(f"{A}/Lab bench/health", headers=hr).json()
    assert h["ready"] is False and h["problems"] == ["stream 'mocap' is not connected"], h
    assert {s["name"]: s["connected"] for s in h["streams"]} == {"load_cells": True, "mocap": False}
    hc = login("clinician")
    fake_driver["lock"] = client.app.state.manager._lock
    # a real station runs only in realtime; a start with a missing stream is refused naming it
    r = client.post("/api/v1/sessions", headers=hc, json={"patient_id": patient_id, "protocol": "device_check",
                                                          "station": "Lab bench", "clock": "fast"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "clock"]
    s = create(client, hc, patient_id, station="Lab bench", **RT)
    assert s["preset"] is None
    r = client.post(f"/api/v1/sessions/{s['id']}/start", headers=hc)
    assert r.status_code == 409 and "'mocap' is not connected" in r.json()["detail"], r.text
    # a wrong stream: the wrong rate, the wrong channels
    fake_driver["report"] = [
        StreamHealth(name="load_cells", expected_rate_hz=60.0, measured_rate_hz=30.0, connected=True),
        StreamHealth(name="mocap", expected_rate_hz=100.0, measured_rate_hz=100.0, connected=True, channel_count=9)]
    r = client.post(f"/api/v1/sessions/{s['id']}/start", headers=hc)
    assert r.status_code == 409, r.text
    assert "'load_cells' runs at 30 Hz, expected 60 Hz" in r.text and "'mocap' has 9 channels, expected 12" in r.text
    assert client.get(f"/api/v1/sessions/{s['id']}", headers=hc).json()["state"] == "created"
    assert fake_driver["under_lock"] == [False, False]  # both starts probed outside the manager's lock


def test_parallel_health_requests_share_one_check_and_hold_no_worker(client, login, fake_driver,  # noqa: ANN001
                                                                     monkeypatch) -> None:  # noqa: ANN001
    """An LSL probe holds its thread for seconds.  Twice as many parallel health requests as the service admits at
    once (``api_max_concurrent``, 8), while the station's probe is blocked, answer "checking" within 0.25 s each,
    share one probe, and leave room for other requests (before: 8 blocked probes held every admitted slot, and
    every other request was answered 503 after its second in the queue)."""
    release = threading.Event()
    calls: list[int] = []

    def slow(config: StationConfig, info: StationInfo) -> Sequence[StreamHealth]:
        calls.append(1)
        release.wait(30)
        return [StreamHealth(name=n, expected_rate_hz=r, measured_rate_hz=r, connected=True, last_sample_age_s=0.01,
                             channel_count=c) for n, r, c in (("load_cells", 60.0, 2), ("mocap", 100.0, 12))]

    monkeypatch.setitem(station_config._PROBES, "fake", slow)
    assert client.post(A, json={"name": "Slow bench", "kind": "bench", "driver": "fake"},
                       headers=login("admin")).status_code == 201
    hr = login("researcher")
    try:
        with ThreadPoolExecutor(16) as pool:
            answers = list(pool.map(lambda _: client.get(f"{A}/Slow bench/health", headers=hr), range(16),
                                    timeout=20))
            assert client.get(A, headers=hr).status_code == 200  # another request, while the probe still blocks
        assert all(a.status_code == 200 for a in answers), {(a.status_code, a.text[:200]) for a in answers}
        bodies = [a.json() for a in answers]
        assert all(b["checked"] is False and b["checking"] is True
                   and "checking the connection" in b["problems"][0] for b in bodies), bodies[0]
        assert len(calls) == 1
    finally:
        release.set()
    for _ in range(100):  # each request waits at most 0.25 s for the check
        h = client.get(f"{A}/Slow bench/health", headers=hr).json()
        if h["checked"]:
            break
    assert h["ready"] is True and h["problems"] == [], h
    assert len(calls) == 1  # the result is reused while it is fresh


def test_assess_silence_and_unreported_drivers() -> None:
    info = StationInfo("k", "k", (station_config.StreamSpec("slow", 0.5, ()),
                                  station_config.StreamSpec("fast", 100.0, ())))
    config = StationConfig(name="x", kind="k", driver="fake")
    found = assess(config, info, [StreamHealth(name="slow", expected_rate_hz=0.5, connected=True,
                                               last_sample_age_s=4.5),
                                  StreamHealth(name="fast", expected_rate_hz=100.0, connected=True,
                                               last_sample_age_s=0.6)])
    # 2 periods of the slow one (4 s) are its watchdog; a fast one gets at least 0.5 s (chunks arrive late)
    assert found.problems == ["stream 'slow' is silent for 4.5 s", "stream 'fast' is silent for 0.6 s"]
    chunked = assess(config, info, [StreamHealth(name="slow", expected_rate_hz=0.5, connected=True),
                                    StreamHealth(name="fast", expected_rate_hz=100.0, connected=True,
                                                 last_sample_age_s=0.04)])
    assert chunked.ready, chunked.problems
    unknown = assess(config, info, None)
    assert (unknown.ready, unknown.checked) == (False, False)


def test_a_station_narrows_its_kind_limits() -> None:
    info = StationInfo("k", "k", (), (ActuatorSpec("rope", "kHz", 0.0, 2.0, safe_value=0.0),
                                      ActuatorSpec("belt", "m/s", 0.0, 3.0)))
    narrowed = apply_limits(info, (ActuatorLimit(actuator="rope", low=0.1, high=1.5, safe_value=0.2),))
    assert (narrowed.actuator("rope").low, narrowed.actuator("rope").high,
            narrowed.actuator("rope").safe_value) == (0.1, 1.5, 0.2)
    assert narrowed.actuator("belt") == info.actuator("belt")
    wrapped = LimitedStation(_FakeStation(info), (ActuatorLimit(actuator="rope", low=0.0, high=1.0,
                                                                safe_value=0.0),))
    assert wrapped.info.actuator("rope").high == 1.0 and wrapped.stop() is None

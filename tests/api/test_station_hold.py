"""One running session per station: a realtime session holds its station until it ends (paused included); a
second realtime start there is 409 naming the holder session and user, also when the starts race; fast-clock
sessions build their own simulated station and hold none."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

from tests.api.test_sessions import create, wait_state


def test_second_realtime_session_on_a_station_is_409_naming_the_holder(
        client, login, patient_id) -> None:  # noqa: ANN001
    hc, hr = login("clinician"), login("researcher")
    first = create(client, hc, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 60})
    second = create(client, hr, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 60})
    assert client.post(f"/api/v1/sessions/{first['id']}/start", headers=hc).status_code == 200
    wait_state(client, hc, first["id"], {"running"})
    r = client.post(f"/api/v1/sessions/{second['id']}/start", headers=hr)
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert f"session {first['id']}" in detail and "clinician" in detail and "bench" in detail
    # paused still holds the station
    assert client.post(f"/api/v1/sessions/{first['id']}/pause", headers=hc).status_code == 200
    wait_state(client, hc, first["id"], {"paused"})
    assert client.post(f"/api/v1/sessions/{second['id']}/start", headers=hr).status_code == 409
    # a fast-clock simulation holds no station: it runs beside the realtime one
    fast = create(client, hr, patient_id, clock="fast")
    assert client.post(f"/api/v1/sessions/{fast['id']}/start", headers=hr).status_code == 200
    wait_state(client, hr, fast["id"], {"completed"})
    # the holder ends: the station is free at once (its process may still be computing the results)
    assert client.post(f"/api/v1/sessions/{first['id']}/abort", headers=hc).status_code == 200
    wait_state(client, hc, first["id"], {"aborted"})
    assert client.post(f"/api/v1/sessions/{second['id']}/start", headers=hr).status_code == 200
    wait_state(client, hr, second["id"], {"running"})
    assert client.post(f"/api/v1/sessions/{second['id']}/abort", headers=hr).status_code == 200
    wait_state(client, hr, second["id"], {"aborted"})


def test_parallel_starts_on_one_station_admit_exactly_one(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    ids = [create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 60})["id"]
           for _ in range(6)]
    with ThreadPoolExecutor(len(ids)) as pool:
        codes = list(pool.map(lambda sid: client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code,
                              ids))
    assert sorted(codes) == [200] + [409] * (len(ids) - 1), codes
    winner = ids[codes.index(200)]
    manager = client.app.state.manager
    running = [sid for sid in ids if sid in manager.runners and not manager.runners[sid].done]
    assert running == [winner]
    assert client.post(f"/api/v1/sessions/{winner}/abort", headers=h).status_code == 200
    wait_state(client, h, winner, {"aborted"})

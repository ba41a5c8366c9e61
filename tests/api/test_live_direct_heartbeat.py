"""The live socket's heartbeat counts the hub's direct sends (issue 19): while frames reach a socket through the
fan-out, its handler sends no heartbeat; after HEARTBEAT_S without any message it does."""

from __future__ import annotations

import time

from backend.api.routes import live as live_route
from tests.api.test_sessions import create


def test_no_heartbeat_while_frames_go_out_directly_and_one_after_a_silence(client, login, patient_id,  # noqa: ANN001
                                                                           monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setattr(live_route, "HEARTBEAT_S", 0.4)
    h = login("clinician")
    token = h["Authorization"].split()[1]
    s = create(client, h, patient_id)
    hub = client.app.state.live_hub  # type: ignore[attr-defined]
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={token}") as ws:
        deadline = time.monotonic() + 5
        while not hub.clients.get(s["id"]) and time.monotonic() < deadline:
            time.sleep(0.01)
        (q,) = hub.clients[s["id"]]
        for i in range(12):  # 1.2 s of frames, three heartbeat periods
            hub.publish(s["id"], {"type": "frame", "session_id": s["id"], "i": i, "state": "running"})
            time.sleep(0.1)
        got = [ws.receive_json() for _ in range(12)]
        assert [m.get("i") for m in got] == list(range(12))  # frames only, no heartbeat between them
        assert q.direct_sent >= 10  # written by the fan-out itself
        assert ws.receive_json()["type"] == "heartbeat"  # the silence after them

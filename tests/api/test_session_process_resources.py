"""A realtime session's process gives its descriptors back when it ends (pipes, the process's sentinel): the
service runs session after session, and a soak hour of realtime sessions counted ~3 more open descriptors per
session before (``bench/bench_soak.py``: +16 per hour)."""

from __future__ import annotations

import os

from tests.api.test_sessions import create, wait_state


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _one_session(client, h, patient_id) -> None:  # noqa: ANN001
    s = create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 1})
    assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=h).status_code == 200
    wait_state(client, h, s["id"], {"completed"})
    runner = client.app.state.manager.runners.get(s["id"])
    if runner is not None:
        assert runner.wait(20)  # its receiver has finished: what it closes is closed


def test_realtime_sessions_give_their_descriptors_back(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    _one_session(client, h, patient_id)  # the first one creates what stays (the recorder's connections, ...)
    before = _open_fds()
    for _ in range(4):
        _one_session(client, h, patient_id)
    assert _open_fds() <= before + 1, f"{_open_fds() - before} descriptors more after 4 sessions"

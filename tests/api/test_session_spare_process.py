"""Realtime sessions start in the warm spare session process (imports done before Start), the spare is refilled
for the next one, and a spare that died is replaced by a fresh process, the session starting all the same."""

from __future__ import annotations

import os
import signal
import time

import pytest

from backend.services.process_runner import SPARES
from tests.api.test_sessions import create, wait_state


def _run(client, h, patient_id) -> object:  # noqa: ANN001
    s = create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 1})
    assert client.post(f"/api/v1/sessions/{s['id']}/start", headers=h).status_code == 200
    wait_state(client, h, s["id"], {"completed"})
    runner = client.app.state.manager.runners.get(s["id"])
    assert runner is not None and runner.wait(20)
    return runner


def _spare_ready(timeout_s: float = 20.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        spare = SPARES._spare
        if spare is not None and spare.proc.is_alive():
            return spare.proc.pid
        time.sleep(0.05)
    raise AssertionError("no spare session process")


@pytest.mark.slow
def test_realtime_sessions_run_in_the_warm_spare_and_survive_a_dead_one(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    pid = _spare_ready()  # the app's start-up spawned it
    first = _run(client, h, patient_id)
    assert first.warm_start and first.child_pid == pid  # type: ignore[attr-defined]
    pid2 = _spare_ready()  # refilled for the next session
    assert pid2 != pid
    assert _run(client, h, patient_id).warm_start  # type: ignore[attr-defined]
    os.kill(_spare_ready(), signal.SIGKILL)  # the spare dies while it waits
    deadline = time.monotonic() + 10
    while SPARES._spare is not None and SPARES._spare.proc.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    third = _run(client, h, patient_id)  # a fresh process: the session completes all the same
    assert not third.warm_start  # type: ignore[attr-defined]

"""The session process's real-time priority: a bounded setting, applied to its loop and, one below, its helpers."""

from __future__ import annotations

import os
import time

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from backend.core.settings import Settings
from tests.api.test_sessions import create, wait_state


@pytest.mark.parametrize("bad", [0, 1, 100])
def test_priority_is_bounded(bad: int) -> None:
    with pytest.raises(ValidationError, match="realtime_priority"):
        Settings(realtime_priority=bad)


def test_priority_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("REHABLOOP_REALTIME_PRIORITY", "80")
    assert Settings().realtime_priority == 80


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="needs Linux scheduling calls")
def test_session_loop_runs_at_the_configured_priority(settings: Settings, login) -> None:  # noqa: ANN001
    from backend.api.app import create_app

    app = create_app(settings.model_copy(update={"realtime_priority": 61}))
    with TestClient(app) as client:
        r = client.post("/api/v1/auth/login", json={"username": "clinician", "password": "clinician-password-1"})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        client.cookies.clear()
        pid = client.post("/api/v1/patients", json={"code": "PRIO"}, headers=h).json()["id"]
        s = create(client, h, pid, clock="realtime", params={"tare_s": 0.5, "duration_s": 30})
        client.post(f"/api/v1/sessions/{s['id']}/start", headers=h)
        wait_state(client, h, s["id"], {"running"})
        runner = app.state.manager.runners[s["id"]]
        deadline = time.monotonic() + 10
        while runner.realtime_priority is None:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        if not runner.realtime_priority:
            pytest.skip("this machine does not allow SCHED_FIFO")
        child = runner._proc.pid  # the loop runs in the child's main thread
        # FIFO, with SCHED_RESET_ON_FORK (a process the session starts begins at ordinary priority)
        assert os.sched_getscheduler(child) == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
        assert os.sched_getparam(child).sched_priority == 61
        helpers = [int(t) for t in os.listdir(f"/proc/{child}/task") if int(t) != child]
        fifo = [t for t in helpers if os.sched_getscheduler(t) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO]
        prios = {os.sched_getparam(t).sched_priority for t in fifo}
        assert 60 in prios  # the sender and listener, one below the loop
        client.post(f"/api/v1/sessions/{s['id']}/abort", headers=h)
        wait_state(client, h, s["id"], {"aborted"})

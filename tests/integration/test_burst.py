"""A burst of parallel authenticated requests against the real service (uvicorn in its own process, loopback)
with a realtime session running: no 500 and no hang (every answer 2xx/4xx/503), and the E-STOP, pressed
mid-burst, answers and aborts the session.  Before issue 11 the same burst wedged the pool for 30 s and
answered 40-80 of its requests with 500, and the e-stop came after 59 s."""

from __future__ import annotations

import threading
import time
from typing import Any

import httpx
import pytest

from bench._loadgen import ServerProcess, async_client, burst, request_mix
from tests.async_helpers import run_async

pytestmark = pytest.mark.slow

ALLOWED = {200, 201, 409, 422, 429, 503}


def test_burst_gets_real_answers_and_the_estop_acts_meanwhile() -> None:
    svc = ServerProcess()
    try:
        other = {"Authorization": f"Bearer {svc.login('bench2')}"}
        httpx.get(f"{svc.base}/users/me", headers=other, timeout=30).raise_for_status()
        sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": 300})
        svc.start(sid)
        assert svc.wait_live(sid, 90)["state"] == "running"
        pressed: dict[str, Any] = {}

        def press() -> None:
            time.sleep(0.1)  # in the middle of the burst
            t0 = time.monotonic()
            r = httpx.post(f"{svc.base}/estop", headers=other, timeout=60)
            pressed.update(status=r.status_code, seconds=time.monotonic() - t0, body=r.json())

        async def fire() -> list[Any]:
            async with async_client(100) as client:
                res = await burst(client, request_mix(svc.base, sid, svc.patient_id, 100), svc.h, timeout=60)
            return res.answers

        button = threading.Thread(target=press)
        button.start()
        answers = run_async(fire)
        button.join(60)

        statuses = sorted({a.status for a in answers})
        assert all(a.status in ALLOWED for a in answers), [(a.what, a.status, a.error) for a in answers
                                                            if a.status not in ALLOWED][:5]
        assert 500 not in statuses and 0 not in statuses
        assert all(a.retry_after for a in answers if a.status in (429, 503))
        assert pressed["status"] == 200 and pressed["seconds"] < 5, pressed
        assert pressed["body"]["session_states"] == {str(sid): "aborted"}, pressed
        body = svc.wait_state(sid, {"aborted"}, 10)
        assert (body["state"], body["reason"]) == ("aborted", "estop")
        deadline = time.monotonic() + 10  # the record follows the action, never lost
        while time.monotonic() < deadline:
            events = httpx.get(f"{svc.base}/sessions/{sid}/events", headers=svc.h, timeout=30).json()
            if any(e["kind"] == "estop" for e in events):
                break
            time.sleep(0.1)
        assert any(e["kind"] == "estop" for e in events)
        assert "Traceback" not in svc.server_log()
    finally:
        svc.close()

"""Issue 11, findings 2 and 3, on the real service (uvicorn in its own process, on loopback): a C3D file that makes
ezc3d segfault is a 422 and the service, and a running real-time session, go on; the loop-shaping request that
made slycot's td04ad spin for good is answered at once and the service goes on answering.

On the code before the sandbox the first test killed the service process (connection refused afterwards, and the
session ended ``interrupted`` at the next start) and the second never got an answer."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import httpx
import numpy as np
import pytest

from bench._service import free_port, migrated_database


ROOT = Path(__file__).resolve().parents[2]
PASSWORD = "live-password-1"
SERVE = """
import sys, uvicorn
from backend.api.app import create_app
from backend.core.settings import Settings
s = Settings(database_url=sys.argv[1], var_dir=sys.argv[2], secret_key="test-secret", viser_enabled=False)
uvicorn.run(create_app(s), host="127.0.0.1", port=int(sys.argv[3]), log_level="warning")
"""
#: (offset, byte) mutations of the C3D written by ``_c3d`` that made ezc3d 1.7.2 segfault (found by mutating
#: every byte of the parameter section in a subprocess); the test checks that the one it uses still does
CANDIDATES = [(525, 0xFF), (534, 0xFF), (550, 0x00), (587, 0x00), (617, 0x00), (1276, 0x80), (1299, 0xFF)]


class Live:
    def __init__(self, proc: subprocess.Popen, base: str) -> None:
        self.proc, self.base = proc, base
        self.h: dict[str, str] = {}

    def alive(self) -> bool:
        return self.proc.poll() is None

    def get(self, path: str) -> httpx.Response:
        return httpx.get(self.base + path, headers=self.h, timeout=30)

    def post(self, path: str, **kw: object) -> httpx.Response:
        return httpx.post(self.base + path, headers=self.h, timeout=30, **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("live")
    url = f"sqlite:///{tmp / 'live.db'}"
    migrated_database(url, "clin", PASSWORD)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", SERVE, url, str(tmp / "var"), str(port)], cwd=ROOT)
    svc = Live(proc, f"http://127.0.0.1:{port}/api/v1")
    try:
        deadline = time.monotonic() + 90
        while True:
            assert svc.alive(), "the service did not start"
            try:
                if httpx.get(f"http://127.0.0.1:{port}/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "the service did not answer"
            time.sleep(0.2)
        r = httpx.post(f"{svc.base}/auth/login", json={"username": "clin", "password": PASSWORD})
        svc.h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        yield svc
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _c3d(path: Path) -> bytes:
    import ezc3d

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    names = ["LHEE", "RHEE", "LTOE", "RTOE"]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = names
    c3d["data"]["points"] = np.ones((4, len(names), 50))
    c3d.add_event(time=[0, 0.1], context="Left", label="Foot Strike")
    c3d.write(str(path))
    return path.read_bytes()


def _crashes_ezc3d(path: Path) -> bool:
    probe = "import sys, ezc3d; ezc3d.c3d(sys.argv[1], extract_forceplat_data=False)"
    r = subprocess.run([sys.executable, "-c", probe, str(path)], capture_output=True, timeout=60)
    return r.returncode < 0


def crashing_c3d(tmp_path: Path) -> bytes:
    """A real C3D with one byte changed that makes ezc3d die of a signal (checked in a subprocess)."""
    base = _c3d(tmp_path / "base.c3d")
    tried = CANDIDATES + [(off, 0xFF) for off in range(512, 1024)]
    for off, val in tried[:60]:
        data = bytearray(base)
        data[off] = val
        p = tmp_path / "mutated.c3d"
        p.write_bytes(data)
        if _crashes_ezc3d(p):
            return bytes(data)
    raise AssertionError("no single-byte mutation crashed ezc3d: the reproducer needs updating")


def _wait_state(live: Live, sid: int, states: set[str], timeout_s: float = 30) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        body = live.get(f"/sessions/{sid}").json()
        if body["state"] in states:
            return body
        time.sleep(0.1)
    raise AssertionError(f"session {sid} never reached {states}: {body}")


def test_a_c3d_that_crashes_ezc3d_costs_one_request(live: Live, tmp_path: Path) -> None:
    crash = crashing_c3d(tmp_path)
    pid = live.post("/patients", json={"code": "LIVE1"}).json()["id"]
    s = live.post("/sessions", json={"patient_id": pid, "protocol": "device_check", "clock": "realtime",
                                     "params": {"tare_s": 0.5, "duration_s": 120}}).json()
    assert live.post(f"/sessions/{s['id']}/start").status_code == 200
    _wait_state(live, s["id"], {"running"})

    r = live.post("/gait/analyze", files={"file": ("trial.c3d", crash, "application/octet-stream")},
                  data={"paretic_side": "left"})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"][0]
    assert detail["loc"] == ["body", "file"] and "crashed" in detail["msg"]

    assert live.alive()
    assert live.get("/health").status_code == 200
    assert live.get(f"/sessions/{s['id']}").json()["state"] == "running"
    # the same again: a replacement worker took the crashed one's place
    r = live.post("/gait/analyze", files={"file": ("trial.c3d", crash, "application/octet-stream")},
                  data={"paretic_side": "left"})
    assert r.status_code == 422 and live.alive()
    assert live.post(f"/sessions/{s['id']}/abort", json={"reason": "test over"}).status_code == 200
    _wait_state(live, s["id"], {"aborted"})


def test_the_td04ad_request_is_answered_and_the_service_goes_on(live: Live) -> None:
    body = {"plant": {"num": [1e308], "den": [1e-308, 1]}, "weight": {"num": [1e308], "den": [1, 1]}}
    for _ in range(2):  # "only kill -9 recovered it, 2 of 2 tries"
        t0 = time.monotonic()
        r = live.post("/design/loopshaping", json=body)
        assert r.status_code in (422, 503), r.text
        assert time.monotonic() - t0 < 20
    assert live.alive() and live.get("/health").status_code == 200
    g0 = {"num": [-21.39, 339.4], "den": [1, 39.09, 64.89]}
    w = {"num": [4, 0.8], "den": [0.1225, 0.7, 1]}
    r = live.post("/design/loopshaping", json={"plant": g0, "weight": w})
    assert r.status_code == 200 and abs(r.json()["b_opt"] - 0.2579) < 5e-4

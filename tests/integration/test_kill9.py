"""``kill -9`` of the service during a realtime session loses at most the last batch window (<= 1 s) of samples;
after a restart the session shows ``interrupted`` with everything recorded before the kill."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_service(db_url: str, port: int, var: Path) -> subprocess.Popen:
    env = {**os.environ, "REHABLOOP_VAR_DIR": str(var),
           "REHABLOOP_VISER_ENABLED": "false"}
    proc = subprocess.Popen([sys.executable, "-m", "backend.cli", "serve", "--db", db_url, "--port", str(port)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise AssertionError(f"service did not start: {proc.stdout.read() if proc.stdout else ''}")


def test_kill9_loses_at_most_one_batch_and_marks_interrupted(tmp_path: Path) -> None:
    db_url = f"sqlite:///{tmp_path / 'k.db'}"
    port = free_port()
    base = f"http://127.0.0.1:{port}/api/v1"
    pw = "clinician-pass-123"
    subprocess.run([sys.executable, "-m", "backend.cli", "create-user", "clin", "--role", "clinician",
                    "--password-stdin", "--db", db_url], input=pw + "\n", text=True, check=True,
                   capture_output=True)
    proc = start_service(db_url, port, tmp_path / "var")
    try:
        tok = httpx.post(f"{base}/auth/login", json={"username": "clin", "password": pw}).json()["access_token"]
        h = {"Authorization": f"Bearer {tok}"}
        pid = httpx.post(f"{base}/patients", json={"code": "K9"}, headers=h).json()["id"]
        sid = httpx.post(f"{base}/sessions", json={"patient_id": pid, "protocol": "device_check",
                                                   "clock": "realtime", "params": {"duration_s": 120}},
                         headers=h).json()["id"]
        assert httpx.post(f"{base}/sessions/{sid}/start", headers=h).status_code == 200
        deadline = time.monotonic() + 60  # the session process takes a moment to spawn on a loaded machine
        while (t_before_kill := httpx.get(f"{base}/sessions/{sid}", headers=h).json()["t_s"] or 0.0) < 3.0:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert t_before_kill > 2.5
    proc = start_service(db_url, port, tmp_path / "var")
    try:
        tok = httpx.post(f"{base}/auth/login", json={"username": "clin", "password": pw}).json()["access_token"]
        h = {"Authorization": f"Bearer {tok}"}
        s = httpx.get(f"{base}/sessions/{sid}", headers=h).json()
        assert s["state"] == "interrupted"
        csv_text = httpx.get(f"{base}/sessions/{sid}/samples.csv?channels=left_force_lb", headers=h).text
        times = [float(line.split(",")[0]) for line in csv_text.splitlines()[1:] if line.split(",")[1]]
        assert times[0] < 0.05
        # everything up to the last batch window before the kill is there
        assert times[-1] >= t_before_kill - 1.0
        gaps = [b - a for a, b in zip(times, times[1:])]
        assert max(gaps) < 0.04  # no hole inside what was recorded (60 Hz, isolated dropouts only)
        events = httpx.get(f"{base}/sessions/{sid}/events", headers=h).json()
        assert events[-1]["data"].get("state") == "interrupted"
        assert httpx.get(f"{base}/sessions/{sid}/results", headers=h).status_code == 200
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()

"""Helpers for benchmarks: run the real app in-process with uvicorn on loopback, log in, create a patient."""

from __future__ import annotations

import socket
import tempfile
import threading
import time
from pathlib import Path

import httpx
import uvicorn

from backend.api.app import create_app
from backend.cli import WS_OPTIONS
from backend.core.database import make_engine, make_session_factory
from backend.core.security import hash_password
from backend.core.settings import Settings
from backend.storage.migrate import upgrade_to_head
from backend.storage.models import User

PASSWORD = "bench-password-1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def migrated_database(url: str, username: str = "bench", password: str = PASSWORD,
                      role: str = "clinician") -> None:
    """Migrate a fresh database at ``url`` and create one user in it (the benches' and live tests' start)."""
    upgrade_to_head(url)
    engine = make_engine(url)
    with make_session_factory(engine)() as db:
        db.add(User(username=username, password_hash=hash_password(password), role=role))
        db.commit()
    engine.dispose()


class Service:
    """The service in this process on a free loopback port, with uvicorn's WebSocket options as ``rehabloop serve``
    sets them (``backend.cli.WS_OPTIONS``); ``ws_per_message_deflate`` overrides that one."""

    def __init__(self, ws_per_message_deflate: bool | None = None, **settings: object) -> None:
        self.tmp = tempfile.TemporaryDirectory()
        url = f"sqlite:///{Path(self.tmp.name) / 'bench.db'}"
        migrated_database(url)
        self.port = free_port()
        self.settings = Settings(database_url=url, var_dir=Path(self.tmp.name), viser_enabled=False,
                                 login_max_failures=100, **settings)
        self.app = create_app(self.settings)
        ws = dict(WS_OPTIONS)
        if ws_per_message_deflate is not None:
            ws["ws_per_message_deflate"] = ws_per_message_deflate
        config = uvicorn.Config(self.app, host="127.0.0.1", port=self.port, log_level="warning", **ws)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        self.base = f"http://127.0.0.1:{self.port}/api/v1"
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline:
                raise RuntimeError("server did not start")
            time.sleep(0.05)
        r = httpx.post(f"{self.base}/auth/login", json={"username": "bench", "password": PASSWORD})
        self.token = r.json()["access_token"]
        self.h = {"Authorization": f"Bearer {self.token}"}
        self.patient_id = httpx.post(f"{self.base}/patients", json={"code": "BENCH"}, headers=self.h).json()["id"]

    def session(self, protocol: str, params: dict, clock: str = "realtime", preset: str | None = None) -> int:
        body = {"patient_id": self.patient_id, "protocol": protocol, "params": params, "clock": clock}
        if preset:
            body["preset"] = preset
        r = httpx.post(f"{self.base}/sessions", json=body, headers=self.h)
        r.raise_for_status()
        return r.json()["id"]

    def start(self, sid: int) -> None:
        httpx.post(f"{self.base}/sessions/{sid}/start", headers=self.h).raise_for_status()

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)
        self.tmp.cleanup()


def percentiles(xs: list[float], ps=(50, 99)) -> dict[str, float]:  # noqa: ANN001
    import numpy as np

    a = np.asarray(xs)
    out = {f"p{p}": float(np.percentile(a, p)) for p in ps}
    out["max"] = float(a.max()) if len(a) else float("nan")
    out["n"] = len(a)
    return out

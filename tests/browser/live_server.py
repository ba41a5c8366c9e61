"""A real RehabLoop service on 127.0.0.1 for the browser tests and the browser latency benchmark.

It runs the app with uvicorn in a background thread, on a free port, against a temporary migrated SQLite database
with one seeded user per role (the same passwords as ``tests/conftest.py``).  Optionally the viser 3D view runs on
its own free port.  Nothing binds anything but the loopback interface.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import uvicorn

from backend.cli import WS_OPTIONS
from backend.core.database import make_engine, make_session_factory
from backend.core.security import hash_password
from backend.core.settings import PROJECT_ROOT, Settings
from backend.storage.migrate import upgrade_to_head
from backend.storage.models import User

PASSWORDS = {"admin": "admin-password-1", "clinician": "clinician-password-1", "researcher": "researcher-password-1"}
HOST = "127.0.0.1"
UPLOT_JS = PROJECT_ROOT / "frontend_static" / "vendor" / "uplot" / "uPlot.iife.min.js"

#: Chromium flags fixed for this machine (Debian's chromium, no GPU, no network chatter)
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def seed_users(url: str) -> None:
    engine = make_engine(url)
    with make_session_factory(engine)() as db:
        for role, pw in PASSWORDS.items():
            db.add(User(username=role, password_hash=hash_password(pw), role=role))
        db.commit()
    engine.dispose()


@dataclass
class LiveServer:
    """``with LiveServer(tmp) as srv: srv.url ...``; ``srv.app`` is the FastAPI app (its state is inspectable)."""

    tmp: Path
    viser: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    port: int = 0
    viser_port: int = 0
    app: Any = None
    _server: uvicorn.Server | None = None
    _thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}"

    def __enter__(self) -> "LiveServer":
        if not UPLOT_JS.exists():
            raise RuntimeError(f"{UPLOT_JS} is missing: run `make setup` (it copies uPlot from node_modules)")
        from backend.api.app import create_app

        db_url = f"sqlite:///{self.tmp / 'browser.db'}"
        upgrade_to_head(db_url)
        seed_users(db_url)
        self.port = free_port()
        self.viser_port = free_port() if self.viser else 0
        settings = Settings(database_url=db_url, var_dir=self.tmp / "var", secret_key="browser-test-secret",
                            host=HOST, port=self.port, viser_enabled=self.viser, viser_host=HOST,
                            viser_port=self.viser_port or 8081, **self.overrides)
        self.app = create_app(settings)
        config = uvicorn.Config(self.app, host=HOST, port=self.port, log_level="warning", lifespan="on",
                                **WS_OPTIONS)  # as `rehabloop serve`
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="browser-test-uvicorn", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 20
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the test server did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=15)

    # -- API helpers for setting up what a test is not about --------------------------------------------
    def client(self, role: str) -> httpx.Client:
        """An httpx client logged in as ``role`` with a bearer token (no cookies, so no CSRF needed)."""
        c = httpx.Client(base_url=self.url + "/api/v1", timeout=15)
        r = c.post("/auth/login", json={"username": role, "password": PASSWORDS[role]})
        r.raise_for_status()
        c.cookies.clear()
        c.headers["Authorization"] = f"Bearer {r.json()['access_token']}"
        return c

"""Issue 11 under uvicorn, run exactly as ``rehabloop serve`` runs it (the app made first, then uvicorn with the
options of ``backend.cli.uvicorn_options``, its own logging set-up at info level):

- bearer tokens in WebSocket URLs were written to the access log: a script connects with ``?token=`` and a display
  page is fetched, and the log records must not hold the tokens;
- the audit ``client`` was forgeable with X-Forwarded-For: uvicorn believes that header from any loopback peer by
  default, so a local process could write any address into the audit log;
- (issue 19) the live sockets decline permessage-deflate, which browsers offer."""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time
from pathlib import Path

import httpx
import uvicorn
from sqlalchemy import select

from backend.core.settings import Settings
from backend.storage.models import AuditEntry
from tests.api.test_live_ws import run_async
from tests.conftest import PASSWORDS


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


def test_served_logs_hold_no_tokens_and_the_audit_the_real_peer(settings: Settings, tmp_path: Path) -> None:
    import websockets

    from backend.api.app import create_app

    from backend.cli import uvicorn_options

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    app = create_app(settings)  # as cmd_serve: the app (and its log filters) before uvicorn configures logging
    options = {**uvicorn_options(settings.model_copy(update={"host": "127.0.0.1", "port": port})), "lifespan": "on"}
    config = uvicorn.Config(app, **options)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    collect = _Collect()
    loggers = [logging.getLogger(n) for n in ("uvicorn.access", "uvicorn.error")]
    try:
        deadline = time.monotonic() + 20
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        assert server.started
        for lg in loggers:
            lg.addHandler(collect)
        base = f"http://127.0.0.1:{port}"
        token = httpx.post(f"{base}/api/v1/auth/login",
                           json={"username": "researcher", "password": PASSWORDS["researcher"]}).json()["access_token"]
        httpx.get(f"{base}/api/v1/users/me?token={token}")
        httpx.post(f"{base}/api/v1/auth/login", json={"username": "admin", "password": "wrong-password"},
                   headers={"X-Forwarded-For": "10.66.66.66"})  # a local process forging its address
        httpx.get(f"{base}/display/display-secret-123")

        async def ws() -> None:
            async with websockets.connect(f"ws://127.0.0.1:{port}/api/v1/ws/sessions/1?token={token}") as c:
                # the client offers permessage-deflate, as browsers do; the service declines it (issue 19: no
                # compression of every live frame for every viewer on the event loop)
                assert "permessage-deflate" in c.request.headers.get("Sec-WebSocket-Extensions", "")
                extensions.append(c.response.headers.get("Sec-WebSocket-Extensions"))
                try:
                    await asyncio.wait_for(c.recv(), 2)
                except Exception:  # noqa: BLE001 - closed with 4404 (no session 1): the handshake is what we log
                    pass

        extensions: list[str | None] = []
        run_async(ws)
        assert extensions == [None]
        time.sleep(0.3)
    finally:
        for lg in loggers:
            lg.removeHandler(collect)
        server.should_exit = True
        thread.join(timeout=15)
    with app.state.session_factory() as db:
        clients = set(db.scalars(select(AuditEntry.client)).all())
    assert clients == {"127.0.0.1"}, clients  # the real peer, not the forged 10.66.66.66
    text = "\n".join(collect.lines)
    assert "/api/v1/ws/sessions/1?token=[redacted]" in text and "/display/[redacted]" in text, text
    assert token not in text and "display-secret-123" not in text

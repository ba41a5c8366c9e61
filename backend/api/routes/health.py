"""``GET /health``: liveness and database reachability, answered on the event loop.

It takes no worker thread and no pooled connection (a burst that uses them all must not make the service look
dead): the database is pinged through a connection of its own in a one-thread executor, pings that arrive
while one is under way share it, and a ping slower than :data:`DB_TIMEOUT_S` reports ``"db": "slow"``
(503).  A ping younger than :data:`FRESH_S` answers at once and one younger than :data:`STALE_S` answers at once
while a new one runs (stale-while-revalidate): under a burst, the ping's thread waits for the GIL behind the
request threads, and a health check that waited for it each time measured up to 384 ms (``bench/bench_load.py``)."""

from __future__ import annotations

import asyncio
import math
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from sqlalchemy import Engine, text

from backend import __version__
from backend.core.database import make_engine

router = APIRouter(tags=["health"])

#: a database that does not answer a ``SELECT 1`` within this is reported slow
DB_TIMEOUT_S = 1.0
#: a ping this recent is the answer (s)
FRESH_S = 0.25
#: a ping this recent is still the answer while a newer one runs (s); older, the check waits for the new one
STALE_S = 1.0


class DbProbe:
    """``SELECT 1`` through an unpooled connection in a thread of its own; concurrent callers share one
    ping."""

    def __init__(self, engine: Engine) -> None:
        self.engine = make_engine(engine.url.render_as_string(hide_password=False), dedicated=True)
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="health-db")
        self._inflight: asyncio.Future[Any] | None = None
        #: (monotonic time the last ping ended, its state)
        self._last: tuple[float, str] | None = None
        self.clock = time.monotonic  # (s) replaceable in tests

    def close(self) -> None:
        """At shutdown: the executor's thread ends, the engine lets its connections go."""
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.engine.dispose()

    def _ping(self) -> None:
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    def _record(self, fut: asyncio.Future[Any]) -> None:
        if fut.cancelled():
            return
        self._last = (self.clock(), "ok" if fut.exception() is None else "unavailable")

    async def state(self, timeout_s: float = DB_TIMEOUT_S) -> str:
        now = self.clock()
        age = now - self._last[0] if self._last is not None else math.inf
        if age < FRESH_S and self._last is not None:
            return self._last[1]
        if self._inflight is None or self._inflight.done():
            self._inflight = asyncio.get_running_loop().run_in_executor(self.executor, self._ping)
            self._inflight.add_done_callback(self._record)
        if age < STALE_S and self._last is not None:
            return self._last[1]  # a newer ping is under way; this one is recent enough meanwhile
        try:
            await asyncio.wait_for(asyncio.shield(self._inflight), timeout_s)
            return "ok"
        except TimeoutError:
            return "slow"
        except Exception:  # noqa: BLE001 - unreachable, locked, misconfigured: reported, never raised
            return "unavailable"


def probe_of(app: Any) -> DbProbe:
    probe = getattr(app.state, "db_probe", None)
    if probe is None:
        probe = app.state.db_probe = DbProbe(app.state.engine)
    return probe


@router.get("/health")
async def health(request: Request) -> JSONResponse:
    db_state = await probe_of(request.app).state()
    code = 200 if db_state == "ok" else 503
    return JSONResponse({"status": "ok" if code == 200 else "degraded", "db": db_state, "version": __version__},
                        status_code=code)

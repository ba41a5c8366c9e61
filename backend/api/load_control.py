"""Load control in front of the app (pure ASGI): a bounded admission queue (503) and per-client rate limits
(429).

Why: a burst of requests used to queue without bound for worker threads and pooled connections, so every
request (the e-stop's included) waited behind it and many ended as 500s after SQLAlchemy's 30 s pool timeout.
Now at most ``max_concurrent`` HTTP requests run at once, at most ``max_queued`` wait for a slot, none waits
longer than ``queue_timeout_s``, and the others are answered at once with 503 and ``Retry-After``: a client
always gets a real answer quickly.  The e-stop and the health checks bypass the queue (they take no worker
thread of the admitted ones: the e-stop runs on the event loop, the health check uses the thread reserve above
``max_concurrent``). WebSockets are not HTTP requests and are not counted here.

Expensive routes (control design, gait analysis, sample exports, session creation) are rate limited per client
address (``client_of``, which knows the trusted proxies) with the ``limits`` library's moving window: 429 with
``Retry-After`` beyond the configured rate.
"""

from __future__ import annotations

import asyncio
import math
import re
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Awaitable, Callable

from limits import RateLimitItem, parse
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter
from starlette.requests import Request
from starlette.responses import JSONResponse

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


def _busy(retry_after_s: int, detail: str) -> JSONResponse:
    return JSONResponse({"detail": detail}, status_code=503, headers={"Retry-After": str(retry_after_s)})


@dataclass
class AdmissionStats:
    admitted: int = 0
    queued: int = 0
    rejected_full: int = 0
    rejected_timeout: int = 0
    max_waiting: int = 0
    max_wait_s: float = 0.0


class AdmissionLimit:
    """At most ``max_concurrent`` HTTP requests in the app; a FIFO queue of at most ``max_queued`` in front of
    it."""

    def __init__(self, app: ASGIApp, *, max_concurrent: int, max_queued: int, queue_timeout_s: float,
                 exempt: Callable[[str], bool]) -> None:
        self.app = app
        self.max_concurrent = max_concurrent
        self.max_queued = max_queued
        self.queue_timeout_s = queue_timeout_s
        self.exempt = exempt
        self.active = 0
        self._waiters: deque[asyncio.Future[bool]] = deque()
        self.stats = AdmissionStats()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or self.exempt(scope.get("path", "")):
            await self.app(scope, receive, send)
            return
        if not await self._acquire():
            retry = max(1, math.ceil(self.queue_timeout_s))
            await _busy(retry, "the service is busy; try again shortly")(scope, receive, send)
            return
        try:
            await self.app(scope, receive, send)
        finally:
            self._release()

    async def _acquire(self) -> bool:
        if self.active < self.max_concurrent and not self._waiters:
            self.active += 1
            self.stats.admitted += 1
            return True
        if len(self._waiters) >= self.max_queued:
            self.stats.rejected_full += 1
            return False
        fut: asyncio.Future[bool] = asyncio.get_running_loop().create_future()
        self._waiters.append(fut)
        self.stats.queued += 1
        self.stats.max_waiting = max(self.stats.max_waiting, len(self._waiters))
        t0 = time.monotonic()
        try:
            async with asyncio.timeout(self.queue_timeout_s):
                await fut
        except TimeoutError:
            if not (fut.done() and not fut.cancelled()):
                self.stats.rejected_timeout += 1
                return False
        except BaseException:
            if fut.done() and not fut.cancelled():  # handed a slot at the moment the client went away
                self._release()
            raise
        finally:
            try:
                self._waiters.remove(fut)
            except ValueError:
                pass
        self.stats.admitted += 1
        self.stats.max_wait_s = max(self.stats.max_wait_s, time.monotonic() - t0)
        return True

    def _release(self) -> None:
        """Hand the slot to the first waiter still waiting, else free it."""
        while self._waiters:
            fut = self._waiters.popleft()
            if not fut.done():
                fut.set_result(True)
                return
        self.active -= 1


@dataclass
class RateRule:
    """Requests whose method is in ``methods`` and whose path matches ``pattern`` share the limit
    ``limit``."""

    name: str
    methods: frozenset[str]
    pattern: re.Pattern[str]
    limit: RateLimitItem = field(repr=False)


def rate_rules(prefix: str, expensive: str, session_create: str) -> list[RateRule]:
    """The expensive routes of the API: control design, gait analysis, sample exports, session creation,
    re-analysis of a stored session."""
    p = re.escape(prefix)
    exp = parse(expensive)
    return [
        RateRule("design", frozenset({"POST"}), re.compile(rf"^{p}/design/[^/]+$"), exp),
        RateRule("gait", frozenset({"POST"}), re.compile(rf"^{p}/gait/analyze$"), exp),
        RateRule("export", frozenset({"GET"}),
                 re.compile(rf"^{p}/(sessions/\d+/(samples\.csv|report\.pdf|export/[^/]+)|export/bids)$"), exp),
        RateRule("import", frozenset({"POST"}), re.compile(rf"^{p}/sessions/\d+/import/[^/]+$"), exp),
        RateRule("session_create", frozenset({"POST"}), re.compile(rf"^{p}/sessions$"), parse(session_create)),
        RateRule("reanalyze", frozenset({"POST"}), re.compile(rf"^{p}/sessions/\d+/reanalyze$"), exp),
    ]


class RateLimit:
    """Per-client moving-window limits on the expensive routes (429 with Retry-After)."""

    def __init__(self, app: ASGIApp, *, rules: list[RateRule], client_of: Callable[[Request], str]) -> None:
        self.app = app
        self.rules = rules
        self.client_of = client_of
        self.limiter = MovingWindowRateLimiter(MemoryStorage())
        self.rejected = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            path, method = scope.get("path", ""), scope.get("method", "GET")
            for rule in self.rules:
                if method in rule.methods and rule.pattern.match(path):
                    client = self.client_of(Request(scope))
                    if not self.limiter.hit(rule.limit, rule.name, client):
                        self.rejected += 1
                        reset, _ = self.limiter.get_window_stats(rule.limit, rule.name, client)
                        retry = max(1, math.ceil(reset - time.time()))
                        await JSONResponse(
                            {"detail": f"too many {rule.name.replace('_', ' ')} requests from this client "
                                       f"(limit {rule.limit}); try again in {retry} s"},
                            status_code=429, headers={"Retry-After": str(retry)})(scope, receive, send)
                        return
                    break
        await self.app(scope, receive, send)

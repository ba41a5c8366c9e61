"""FastAPI application factory."""

from __future__ import annotations

import asyncio
import re
import gc
import logging
from contextlib import asynccontextmanager
from typing import AsyncIterator

import anyio.to_thread
from fastapi import Depends, FastAPI
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.requests import Request
from starlette.exceptions import HTTPException

from backend import __version__
from backend.api import docs_page, errors, openapi
from backend.api import auth_cache
from backend.api.deps import client_of
from backend.api.estop_journal import EstopJournal
from backend.api.live import LiveHub
from backend.api.load_control import AdmissionLimit, RateLimit, rate_rules
from backend.api import security_headers
from backend.api.routes import (
    audit, auth, catalog, design, exports, gait, health, live, patients, safety, scene, session_wait, sessions,
    stations, templates, users,
)
from backend.core.database import make_engine, make_session_factory
from backend.core.settings import PROJECT_ROOT, Settings, get_settings
from backend.domain.devices.registry import StationRegistry
from backend.domain.protocols.registry import default_registry
from backend.storage.migrate import secure_sqlite_file, secure_var_dir
from backend.services.process_runner import SPARES
from backend.services.session_manager import SessionManager

log = logging.getLogger(__name__)
API_PREFIX = "/api/v1"
STATIC_DIR = PROJECT_ROOT / "frontend_static"


class BodySizeLimit:
    """Pure ASGI middleware: refuse bodies over ``max_bytes`` (413) before they are read into memory.

    A declared ``Content-Length`` over the limit is refused at once; a chunked body (no length) is counted as
    it arrives and refused when it passes the limit.  That refusal is raised from ``receive`` as an
    HTTPException, which FastAPI's body parsing passes through (any other exception there becomes a 400)."""

    def __init__(self, app, max_bytes: int) -> None:  # noqa: ANN001
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send) -> None:  # noqa: ANN001
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await JSONResponse({"detail": f"request body over {self.max_bytes} bytes"}, 413)(scope, receive, send)
            return
        seen = 0

        async def limited_receive():  # noqa: ANN202
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise _TooLarge(self.max_bytes)
            return message

        started = False

        async def tracking_send(message):  # noqa: ANN001, ANN202
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except _TooLarge:
            if not started:  # read outside a route (by a middleware): answer here
                await JSONResponse({"detail": f"request body over {self.max_bytes} bytes"}, 413)(
                    scope, receive, send)


class _TooLarge(HTTPException):
    """A body over the limit (413); an HTTPException so that route body parsing re-raises it as it is."""

    def __init__(self, max_bytes: int = 0) -> None:
        super().__init__(413, f"request body over {max_bytes} bytes")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    url = settings.resolved_database_url()
    secure_var_dir(settings.var_dir)  # database and secret key: the owner's only
    secure_sqlite_file(url)
    engine = make_engine(url, pool_size=settings.db_pool_size, max_overflow=settings.db_max_overflow,
                         pool_timeout_s=settings.db_pool_timeout_s)
    factory = make_session_factory(engine)
    cache = auth_cache.for_engine(engine, ttl_s=settings.auth_cache_ttl_s, flush_s=settings.auth_touch_flush_s)
    journal = EstopJournal(url, settings.var_dir / "estop_journal.jsonl")
    hub = LiveHub()
    manager = SessionManager(
        factory, default_registry(), StationRegistry(settings.stations),
        batch_s=settings.record_batch_s, live_fps=settings.live_max_fps, live_publish=hub.publish,
        realtime_in_process=settings.realtime_runner == "process", realtime_priority=settings.realtime_priority,
    )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        hub.bind(asyncio.get_running_loop())
        # bounded worker threads; the reserve above api_max_concurrent serves /health and WebSocket handshakes
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.api_threads
        try:
            journal.replay()
        except Exception:  # the records stay in the journal file for the next start
            log.exception("e-stop journal could not be replayed")
        manager.station_store.load()  # the configured stations (the simulated defaults into an empty table)
        n = manager.mark_interrupted()
        if n:
            log.warning("%d session(s) found unfinished at start-up marked interrupted", n)
        live_scene = None
        if settings.viser_enabled:
            try:
                from backend.api.scene import LiveScene

                live_scene = LiveScene(settings.viser_host, settings.viser_port)
                hub.listeners.append(live_scene.on_frame)
                app.state.scene = live_scene
            except Exception:  # the 3D view is optional; the service runs without it
                log.exception("3D view (viser) could not start")
        if settings.realtime_runner == "process" and settings.spare_session_process:
            SPARES.prewarm()  # the first realtime Start finds its process waiting, imports done
        freeze_startup_heap()
        yield
        manager.close()
        journal.close()
        cache.flush()
        if getattr(app.state, "db_probe", None) is not None:
            app.state.db_probe.close()
        if live_scene is not None:
            live_scene.stop()
        engine.dispose()

    # docs: the local Swagger UI page (docs_page.py) instead of FastAPI's CDN-loaded /docs and /redoc
    app = FastAPI(title="RehabLoop", version=__version__, lifespan=lifespan, docs_url=None, redoc_url=None,
                  openapi_url=f"{API_PREFIX}/openapi.json",
                  dependencies=[Depends(errors.single_valued_query)])
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = factory
    app.state.auth_cache = cache
    app.state.estop_journal = journal
    app.state.manager = manager
    app.state.live_hub = hub
    app.state.scene = None
    errors.install(app)
    for r in (health, auth, users, patients, templates, catalog, session_wait, sessions, safety, stations, live,
              scene, audit, design, gait, exports):
        app.include_router(r.router, prefix=API_PREFIX)
    safety.install_fast_path(app, API_PREFIX)  # the e-stop ahead of every FastAPI dependency
    docs_page.install(app, API_PREFIX)
    openapi.install(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    # outermost last: rate limits first (a refused request takes no admission slot), then the admission queue
    app.add_middleware(AdmissionLimit, max_concurrent=settings.api_max_concurrent,
                       max_queued=settings.api_max_queued, queue_timeout_s=settings.api_queue_timeout_s,
                       exempt=_unqueued)
    app.add_middleware(RateLimit, rules=rate_rules(API_PREFIX, settings.rate_limit_expensive,
                                                   settings.rate_limit_session_create), client_of=client_of)
    security_headers.install(app, settings)  # outermost: every answer gets the headers, refusals too

    if STATIC_DIR.exists():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(STATIC_DIR / "index.html")

        @app.get("/display/{token}", include_in_schema=False)
        def display_page(token: str) -> FileResponse:
            return FileResponse(STATIC_DIR / "display.html", headers={"Cache-Control": "no-store"})

    @app.get("/health", include_in_schema=False)
    async def root_health(request: Request) -> JSONResponse:
        return await health.health(request)

    return app


_heap_frozen = False
#: the collector's thresholds while serving (CPython's default: 700, 10, 10)
GC_THRESHOLDS = (20_000, 20, 20)


def freeze_startup_heap() -> bool:
    """Once per process, when the app has started: collect, then move every object alive (the imported modules,
    classes, the app, engine and registries: about 240 000 objects) to the collector's permanent generation, so
    that a full collection no longer traverses them; and collect the young generation every 20 000 allocations
    instead of 700 (:data:`GC_THRESHOLDS`).  Why: under a 200-request burst with 500 WebSockets open, a full
    collection of the whole heap held the GIL for 100-490 ms (``bench/bench_load.py``, gc callbacks), and
    /health, the e-stop and every request stood still for as long; with the default thresholds the objects of
    the requests in flight at each young collection were promoted, and it was they that brought on a full
    collection in the middle of a burst (measured: 2 full collections after the freeze per run with 700, none
    with 20 000; collections over 10 ms 4-6 per burst against 0-1, at load average 15).  Frozen objects are still
    freed by their reference counts; only reference cycles among them are no longer collected, which for what
    exists at start (modules, the app) is moot.  Once per process: a test process builds hundreds of apps, and
    freezing each would keep the cycles of the ended ones.  The session process freezes too
    (``process_runner``).  True when this call froze."""
    global _heap_frozen
    if _heap_frozen:
        return False
    _heap_frozen = True
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)
    return True


def _unqueued(path: str) -> bool:
    """Paths that never wait in the admission queue: the e-stop and the health checks; and the compute routes
    (control design, gait analysis), which are async, run in the sandbox's worker processes and wait in its own
    bounded queue: holding an admission slot for their seconds of computation would starve every other request;
    and a session's wait (a coroutine, bounded on its own: ``routes/session_wait.py``), for the same reason; and the
    exports and the cart import (issue 20: async, their work in the sandbox, bounded by their own slots:
    ``routes/exports.py`` ``_export_slot``)."""
    return (path in _UNQUEUED or path.startswith(_COMPUTE) or _WAIT.fullmatch(path) is not None
            or _EXPORT.fullmatch(path) is not None)


_UNQUEUED = frozenset({f"{API_PREFIX}/estop", f"{API_PREFIX}/health", "/health"})
_COMPUTE = (f"{API_PREFIX}/design/", f"{API_PREFIX}/gait/analyze")
_WAIT = re.compile(re.escape(API_PREFIX) + r"/sessions/[0-9]+/wait")
_EXPORT = re.compile(re.escape(API_PREFIX)
                     + r"/(sessions/[0-9]+/(export/(c3d|bids|fhir)|report\.pdf|import/cart)|export/bids)")

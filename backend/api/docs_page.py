"""The API docs page, served from this machine (issue 18, found 14): Swagger UI from the npm package
``swagger-ui-dist`` (package.json; ``make setup`` copies it to ``frontend_static/vendor/swagger-ui/``), started by
an external script, so the page works offline and under a Content-Security-Policy without CDN or inline script.
ReDoc (a reading view of the same document) is served the same way at ``/api/v1/redoc``: the standalone bundle of
the npm package ``redoc``, copied to ``frontend_static/vendor/redoc/``.
FastAPI's own ``/docs`` loads Swagger UI from jsDelivr and is blank without the internet; it is turned off.

The page is at ``/api/v1/docs`` and ``/docs``; the OpenAPI document (``/api/v1/openapi.json``) carries the
WebSocket's message format in its description (``LIVE_DOC``), since OpenAPI has no WebSocket operations.
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse

from backend.core.settings import PROJECT_ROOT

PAGE = PROJECT_ROOT / "frontend_static" / "api_docs.html"
VENDOR = PROJECT_ROOT / "frontend_static" / "vendor" / "swagger-ui" / "swagger-ui-bundle.js"
REDOC_PAGE = PROJECT_ROOT / "frontend_static" / "redoc.html"
REDOC_VENDOR = PROJECT_ROOT / "frontend_static" / "vendor" / "redoc" / "redoc.standalone.js"

LIVE_DOC = """
## Live stream (WebSocket)

`GET /api/v1/ws/sessions/{session_id}` upgraded to a WebSocket; authenticate with the session cookie or
`?token=<bearer token>` (a patient display: `?token=<display token>`).  A refused handshake is accepted and then
closed with code 4401 (not authenticated, or the display link expired) or 4404 (no such session).  Every message is
a JSON object with a `type`:

1. `channels`, first: `{"type": "channels", "session_id", "channels": [descriptor, ...]}`, one descriptor per
   recorded channel: `key` ("stream.name"), `stream`, `name`, `unit`, `side`, `role`, `part`, `axis`, `rate_hz`.
2. `frame`, at most about 30 a second: `session_id, t_s, sample_t_s, sample_wall_time_s, wall_time_s, state, reason,
   phase, phase_index, phase_elapsed_s, phase_duration_s, patient_view, values` (newest value per channel key),
   `series` (`{key: [[t_s...], [value...]]}`: every sample since the previous frame), `live` (the protocol's own
   part) and `alarms`.  A display socket gets only `type, session_id, t_s, wall_time_s, sample_wall_time_s, state,
   phase, phase_elapsed_s, phase_duration_s, patient_view, display` (and `vo2` for a VO2 session).
3. `heartbeat`: `{"type": "heartbeat", "session_id"}` after 5 s without a message.
4. `end`, once, after the final frame (state `completed`, `aborted`, `faulted` or `interrupted`):
   `{"type": "end", "session_id", "state", "reason", "results": "/api/v1/sessions/{id}/results"}`.  Nothing but
   heartbeats follows; wait for it instead of polling the session.

A slow client loses intermediate frames (the newest is kept), never the `channels` message.
"""


def install(app: FastAPI, prefix: str) -> None:
    """``GET /docs`` and ``GET {prefix}/docs``: the local Swagger UI page; ``GET {prefix}/redoc``: the local ReDoc
    page; the WebSocket format in the document."""
    app.description = (app.description or "") + LIVE_DOC

    async def docs() -> HTMLResponse | FileResponse:
        if not VENDOR.exists():
            return HTMLResponse("<!doctype html><title>API docs</title><p>Swagger UI is not installed on this server: "
                                "run <code>make setup</code>. The OpenAPI document is at "
                                f"<a href='{prefix}/openapi.json'>{prefix}/openapi.json</a>.</p>", status_code=503)
        return FileResponse(PAGE, media_type="text/html")

    for path in ("/docs", f"{prefix}/docs"):
        app.add_api_route(path, docs, methods=["GET"], include_in_schema=False, response_model=None)

    async def redoc() -> HTMLResponse | FileResponse:
        if not REDOC_VENDOR.exists():
            return HTMLResponse("<!doctype html><title>API docs</title><p>ReDoc is not installed on this server: "
                                "run <code>make setup</code>. The OpenAPI document is at "
                                f"<a href='{prefix}/openapi.json'>{prefix}/openapi.json</a>.</p>", status_code=503)
        return FileResponse(REDOC_PAGE, media_type="text/html")

    app.add_api_route(f"{prefix}/redoc", redoc, methods=["GET"], include_in_schema=False, response_model=None)

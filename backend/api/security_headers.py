"""Security headers on every HTTP answer, and secrets kept out of the access log.

Headers (:class:`SecurityHeaders`, a pure ASGI middleware):

* ``Content-Security-Policy``: scripts, styles, connections and images from this origin only (``script-src 'self'``:
  no inline script can run, so an injected ``<script>`` does nothing), no plugins, no ``<base>``; frames only from
  the 3D view (viser's port on this host's loopback names); ``frame-ancestors 'none'``: no other page may frame the
  dashboard (E-STOP and all), except the patient display, which may frame itself (``'self'``).  The API docs pages
  (``/docs``, ``/api/v1/docs``: Swagger UI; ``/api/v1/redoc``: ReDoc; both served from here, docs_page.py) get the
  same origin-only policy with inline styles allowed.
* ``X-Frame-Options`` (``DENY`` / ``SAMEORIGIN``, for browsers without ``frame-ancestors``),
  ``X-Content-Type-Options: nosniff``, ``Referrer-Policy: no-referrer`` (a display URL carries its token).
* ``Cache-Control: no-store`` on every ``/api/`` answer (patient data, tokens) unless the route set its own.

Log redaction (:func:`install_log_redaction`): a filter on uvicorn's loggers rewrites ``token=``/``ticket=`` query
values and the token in ``/display/<token>`` paths to ``[redacted]`` before any handler sees the record; uvicorn
writes WebSocket URLs with their query string to its error log and HTTP requests to its access log.
"""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI

from backend.core.settings import Settings

_BASE_CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
             "font-src 'self'; connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'")
#: the API docs page (docs_page.py): Swagger UI from this server, started by an external script; its React code
#: sets style attributes, hence inline styles (no inline script, no other origin)
_DOCS_CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
             "font-src 'self'; connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
             "frame-ancestors 'none'")
_DOCS_PATHS = ("/docs", "/redoc", "/api/v1/docs", "/api/v1/redoc")


def _frame_src(app: Any, settings: Settings, host_header: str) -> str:
    """Where the dashboard may load frames from: the 3D view's port on the loopback names and this host."""
    scene = getattr(app.state, "scene", None) if app is not None else None
    port = getattr(scene, "port", None) or settings.viser_port
    hosts = ["localhost", "127.0.0.1"]
    own = host_header.rsplit(":", 1)[0] if not host_header.startswith("[") else host_header.split("]")[0] + "]"
    for h in (settings.viser_host, own):
        if h and h not in ("0.0.0.0", "::") and h not in hosts and re.fullmatch(r"[A-Za-z0-9.\-\[\]:]+", h):
            hosts.append(h)
    return " ".join(f"{h}:{port}" for h in hosts)


def csp_for(path: str, app: Any, settings: Settings, host_header: str) -> tuple[str, str]:
    """(Content-Security-Policy, X-Frame-Options) for a path."""
    if path.startswith(_DOCS_PATHS):
        return _DOCS_CSP, "DENY"
    if path.startswith("/display/"):
        return f"{_BASE_CSP}; frame-src 'none'; frame-ancestors 'self'", "SAMEORIGIN"
    return f"{_BASE_CSP}; frame-src {_frame_src(app, settings, host_header)}; frame-ancestors 'none'", "DENY"


class SecurityHeaders:
    """Pure ASGI middleware (WebSockets pass through untouched)."""

    def __init__(self, app: Any, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope.get("path", "")

        async def send_with_headers(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers") or [])
                names = {k.lower() for k, _ in headers}
                host = dict(scope.get("headers") or []).get(b"host", b"").decode("latin-1")
                csp, xfo = csp_for(path, scope.get("app"), self.settings, host)
                extra = [(b"content-security-policy", csp.encode()), (b"x-frame-options", xfo.encode()),
                         (b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer")]
                if path.startswith("/api/") and b"cache-control" not in names:
                    extra.append((b"cache-control", b"no-store"))
                headers.extend((k, v) for k, v in extra if k not in names)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


# -- the access log ------------------------------------------------------------------------------------------
_SECRET_QUERY = re.compile(r"(?i)([?&](?:token|ticket|access_token)=)[^&\s\"']*")
_DISPLAY_PATH = re.compile(r"(/display/)[^/?\s\"']+")
REDACTED = "[redacted]"


def redact(text: str) -> str:
    """``/ws/sessions/1?token=abc`` -> ``/ws/sessions/1?token=[redacted]``; ``/display/abc`` likewise."""
    return _DISPLAY_PATH.sub(rf"\g<1>{REDACTED}", _SECRET_QUERY.sub(rf"\g<1>{REDACTED}", text))


class RedactSecrets(logging.Filter):
    """Rewrites the message and string arguments of a record (never drops it)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True


REDACTED_LOGGERS = ("uvicorn.access", "uvicorn.error", "uvicorn")


def install_log_redaction() -> None:
    """Idempotent.  Logger filters survive uvicorn's logging set-up (``dictConfig`` replaces handlers only)."""
    for name in REDACTED_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in logger.filters):
            logger.addFilter(RedactSecrets())


def install(app: FastAPI, settings: Settings) -> None:
    """The one call ``create_app`` makes: the headers middleware and the log redaction."""
    app.add_middleware(SecurityHeaders, settings=settings)
    install_log_redaction()

"""Error answers: 422 with field-level messages, 409 for lifecycle conflicts, 404, never a bare 500.

A 422 never echoes the rejected input: it may be NaN or Infinity, which JSON cannot encode (the default
handler then failed with a 500), or a large body.  A 405 lists in ``Allow`` every method the path answers to
(Starlette names only the first route's methods, and each method is its own route here).  A scalar query
parameter given twice is a 422 (:func:`single_valued_query`)."""

from __future__ import annotations

import logging
import math
import types
import typing
from typing import Any

from fastapi import FastAPI, Request, routing
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import ValidationError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import HTTPConnection
from starlette.routing import Match

from backend.services.session_manager import Conflict, Invalid, NotFound

log = logging.getLogger(__name__)


def field_errors(exc: ValidationError, prefix: tuple[str | int, ...]) -> list[dict]:
    return [
        {"loc": [*prefix, *err["loc"]], "msg": err["msg"], "type": err["type"]}
        for err in exc.errors(include_url=False, include_context=False, include_input=False)
    ]


def _json_safe(value: Any) -> Any:
    """A JSON-encodable copy of an error's context: finite numbers, strings, booleans, None; else text."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    return str(value)


def request_errors(exc: RequestValidationError) -> list[dict[str, Any]]:
    """Field-level messages of a request validation error, without the input (see the module docstring)."""
    out = []
    for err in exc.errors():
        item: dict[str, Any] = {"loc": list(err.get("loc", ())), "msg": str(err.get("msg", "")),
                                "type": str(err.get("type", "value_error"))}
        ctx = err.get("ctx")
        if ctx:
            item["ctx"] = _json_safe(ctx)
        out.append(item)
    return out


def allowed_methods(request: Request) -> list[str]:
    """Every method some route answers to on this request's path (for ``Allow``)."""
    methods: set[str] = set()
    scope = {"type": "http", "path": request.url.path, "method": request.method, "root_path": "",
             "headers": [], "query_string": b""}
    for ctx in routing.iter_route_contexts(request.app.routes):  # included routers resolved
        try:
            match, _ = ctx.matches(scope)
        except Exception:  # noqa: BLE001 - a route kind that cannot match a bare scope does not answer here
            continue
        if match != Match.NONE:
            methods |= set(ctx.methods or ())
    return sorted(methods)


def _is_sequence(annotation: Any) -> bool:
    origin = typing.get_origin(annotation)
    if origin in (list, tuple, set, frozenset):
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_is_sequence(a) for a in typing.get_args(annotation))
    return False


def _query_params(dependant: Any) -> list[Any]:
    out = list(dependant.query_params)
    for sub in dependant.dependencies:
        out.extend(_query_params(sub))
    return out


async def single_valued_query(request: HTTPConnection) -> None:  # HTTPConnection: WebSocket routes get it too
    """An app-wide dependency: a scalar query parameter given more than once is a 422 (FastAPI would silently
    keep the last value, accepting a request its OpenAPI schema says is invalid).

    ``async`` on purpose: it does no I/O, and a sync app-wide dependency would take a worker thread from the
    bounded pool for every request (and put every request behind a busy pool)."""
    route = request.scope.get("route")
    dependant = getattr(route, "dependant", None)
    if dependant is None or not request.query_params:
        return
    errors = []
    for param in _query_params(dependant):
        name = param.alias
        if len(request.query_params.getlist(name)) > 1 and not _is_sequence(param.field_info.annotation):
            errors.append({"loc": ("query", name), "msg": "give this parameter once", "type": "value_error"})
    if errors:
        raise RequestValidationError(errors)


def install(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _request_validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": request_errors(exc)}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 405:
            methods = allowed_methods(request)
            if methods:
                exc.headers = {**(exc.headers or {}), "Allow": ", ".join(methods)}
        return await http_exception_handler(request, exc)

    @app.exception_handler(Invalid)
    async def _invalid(_: Request, exc: Invalid) -> JSONResponse:
        return JSONResponse({"detail": [{"loc": ["body", *exc.field.split(".")], "msg": exc.message,
                                         "type": "value_error"}]}, status_code=422)

    @app.exception_handler(ValidationError)
    async def _validation(_: Request, exc: ValidationError) -> JSONResponse:
        return JSONResponse({"detail": field_errors(exc, ("body", "params"))}, status_code=422)

    @app.exception_handler(Conflict)
    async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(NotFound)
    async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(PoolTimeout)
    async def _pool_timeout(request: Request, exc: PoolTimeout) -> JSONResponse:
        """No pooled database connection within ``db_pool_timeout_s``: overloaded, not broken; say when to retry."""
        log.warning("database pool exhausted on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": "the service is busy (no database connection free); try again shortly"},
                            status_code=503, headers={"Retry-After": "2"})

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": "internal error; nothing was changed by this request"}, status_code=500)

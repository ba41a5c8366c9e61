"""The OpenAPI document, made to agree with what the API answers.

FastAPI documents each route's success answer and 422.  This module adds, centrally (so that no route
decorator has to list them):

- the security schemes (bearer token, or the session cookie with the CSRF header on writes) and, per
  operation, the security requirement of routes that depend on the current user;
- the error answers each route can give, derived from its dependencies and method: 401 (authenticated), 403 (a
  role check, or the CSRF check of a cookie-authenticated write), 404 (a path parameter names a row), 409
  (writes and results, whose state may not allow them), 413 (a body), 422 (any parameter or body), 429
  (rate-limited routes), 503 (every route: the request queue or the database pool may be full), each with the
  ``{"detail": ...}`` body;
- the media type of file downloads (``*.csv`` is ``text/csv``, not JSON).
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator

from fastapi import FastAPI, routing
from fastapi.dependencies.models import Dependant
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute

from backend.api import deps

BEARER = "bearerAuth"
COOKIE = "cookieAuth"
UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
MEDIA_BY_SUFFIX = {".csv": "text/csv", ".pdf": "application/pdf", ".zip": "application/zip"}
#: path fragments of the rate-limited routes (settings: rate_limit_expensive, rate_limit_session_create,
#: login)
RATE_LIMITED = ("/auth/login", "/design/", "/gait/", "/samples.csv", "/export/", "/report.pdf", "/reanalyze")
DESCRIPTIONS = {
    400: "The body could not be decoded",
    401: "Not authenticated, or the session expired or was revoked",
    403: "The caller's role may not do this, or the CSRF header is missing on a cookie-authenticated write",
    404: "Not found",
    409: "The current state does not allow this (lifecycle, station in use or latched, duplicate)",
    413: "Request body too large",
    422: "Validation error, with field-level messages",
    429: "Too many requests (rate limit); see Retry-After",
    503: "Service busy (request queue or database pool full); see Retry-After",
}
ERROR_SCHEMA = {
    "title": "Error",
    "type": "object",
    "required": ["detail"],
    "properties": {
        "detail": {
            "anyOf": [
                {"type": "string"},
                {"type": "array", "items": {"$ref": "#/components/schemas/ErrorItem"}},
            ]
        }
    },
}
ERROR_ITEM_SCHEMA = {
    "title": "ErrorItem",
    "type": "object",
    "required": ["loc", "msg", "type"],
    "properties": {
        "loc": {"type": "array", "items": {"anyOf": [{"type": "string"}, {"type": "integer"}]}},
        "msg": {"type": "string"},
        "type": {"type": "string"},
    },
}


def _calls(dependant: Dependant) -> Iterable[Callable[..., Any]]:
    for sub in dependant.dependencies:
        if sub.call is not None:
            yield sub.call
        yield from _calls(sub)


def _has_params(dependant: Dependant) -> bool:
    if dependant.path_params or dependant.query_params or dependant.header_params or dependant.body_params:
        return True
    return any(_has_params(sub) for sub in dependant.dependencies)


def api_routes(app: FastAPI) -> Iterator[Any]:
    """Every API route of the app with its full path (FastAPI's route contexts: included routers resolved)."""
    for ctx in routing.iter_route_contexts(app.routes):
        if isinstance(ctx.original_route, APIRoute):
            yield ctx


def _authenticated(calls: set[Callable[..., Any]]) -> bool:
    """The route resolves the caller (``deps.current_principal``, or a ``*_principal`` as the e-stop's)."""
    return deps.current_principal in calls or any(
        getattr(c, "__name__", "").endswith("principal") for c in calls)


def error_codes(route: Any, method: str) -> set[int]:
    """The error status codes ``route`` (an APIRoute or its context) can answer to ``method``, from its
    dependencies and shape."""
    calls = set(_calls(route.dependant))
    codes = {503}
    authenticated = _authenticated(calls)
    if authenticated:
        codes.add(401)
        if method in UNSAFE:
            codes.add(403)  # CSRF on cookie-authenticated writes
    if any(getattr(c, "__qualname__", "").startswith("require.") for c in calls):
        codes.add(403)
    if route.dependant.path_params:
        codes |= {404, 422}
    if _has_params(route.dependant):
        codes.add(422)
    if method in UNSAFE:
        codes |= {409, 413}
    if route.dependant.body_params:
        codes.add(400)  # a body that is not text in its declared encoding (FastAPI: "error parsing the body")
    if route.path_format.endswith("/results"):
        codes.add(409)
    if any(part in route.path_format for part in RATE_LIMITED):
        codes.add(429)
    if "{token}" in route.path_format:
        codes.add(401)  # a display token unknown, revoked or expired
    if route.path_format.endswith("/auth/login"):
        codes.add(401)
    return codes


def _error_response(code: int) -> dict[str, Any]:
    return {"description": DESCRIPTIONS.get(code, "Error"),
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}


def build_openapi(app: FastAPI) -> dict[str, Any]:
    """The app's OpenAPI document, security, error answers and media types completed (cached on the app)."""
    if app.openapi_schema:
        return app.openapi_schema
    doc = get_openapi(title=app.title, version=app.version, routes=app.routes, description=app.description)
    components = doc.setdefault("components", {})
    components.setdefault("schemas", {}).update({"Error": ERROR_SCHEMA, "ErrorItem": ERROR_ITEM_SCHEMA})
    components["schemas"].update(results_schemas())
    components["securitySchemes"] = {
        BEARER: {"type": "http", "scheme": "bearer",
                 "description": "access_token from POST /api/v1/auth/login"},
        COOKIE: {"type": "apiKey", "in": "cookie", "name": deps.SESSION_COOKIE,
                 "description": f"session cookie; writes also need the {deps.CSRF_HEADER} header"},
    }
    for route in api_routes(app):
        if not route.include_in_schema:
            continue
        path_item = doc.get("paths", {}).get(route.path_format)
        if path_item is None:
            continue
        for method in route.methods:
            op = path_item.get(method.lower())
            if op is None:
                continue
            responses = op.setdefault("responses", {})
            for code in sorted(error_codes(route, method)):
                key = str(code)
                if key == "422" or key not in responses:
                    responses[key] = _error_response(code)
            if _authenticated(set(_calls(route.dependant))):
                op["security"] = [{BEARER: []}, {COOKIE: []}]
            suffix = next((s for s in MEDIA_BY_SUFFIX if route.path_format.endswith(s)), None)
            if suffix is not None and "200" in responses:
                responses["200"]["content"] = {MEDIA_BY_SUFFIX[suffix]: {"schema": {"type": "string"}}}
    app.openapi_schema = doc
    return doc


def results_schemas() -> dict[str, Any]:
    """Each protocol's results model (``ProtocolDefinition.Results``) as a component schema, with the models it
    uses: what ``GET /sessions/{id}/results`` carries beside ``session_id``, ``protocol``, ``state`` and
    ``version`` (documentation: the answer itself is ``SessionResultsOut``, whose extra keys are these)."""
    from backend.domain.protocols.registry import default_registry

    out: dict[str, Any] = {}
    for definition in default_registry().all():
        model = definition.Results
        if model is None:
            continue
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        out.update(schema.pop("$defs", {}))
        schema["description"] = f"results of protocol {definition.id}: " + schema.get("description", "")
        out[model.__name__] = schema
    return out


def install(app: FastAPI) -> None:
    """Replace ``app.openapi`` by :func:`build_openapi` (call after every router is included)."""
    app.openapi = lambda: build_openapi(app)  # type: ignore[method-assign]

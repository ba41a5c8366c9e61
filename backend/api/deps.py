"""Typed dependencies: database session, current user (cookie or bearer), roles, CSRF, audit."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Callable, Iterator

from fastapi import Depends, HTTPException, Request, status
from starlette.requests import HTTPConnection
from fastapi.concurrency import run_in_threadpool
from sqlalchemy.orm import Session

from backend.api import auth_cache
from backend.api.auth_cache import AuthCache, AuthInfo, UserInfo
from backend.core.security import Role, same, token_hash
from backend.core.settings import Settings
from backend.services.session_manager import SessionManager
from backend.storage.models import AuditEntry

SESSION_COOKIE = "rehabloop_session"
CSRF_COOKIE = "rehabloop_csrf"
CSRF_HEADER = "x-csrf-token"
UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}


def get_db(request: Request) -> Iterator[Session]:
    with request.app.state.session_factory() as db:
        yield db


async def get_settings_dep(request: Request) -> Settings:  # async: no worker thread for an attribute read
    return request.app.state.settings


async def get_manager(request: Request) -> SessionManager:
    return request.app.state.manager


SessionDep = Annotated[Session, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
ManagerDep = Annotated[SessionManager, Depends(get_manager)]


@dataclass
class Principal:
    """The authenticated caller: snapshots of its user and login session (from the auth cache, no ORM objects)."""

    user: UserInfo
    auth: AuthInfo
    via_cookie: bool

    @property
    def id(self) -> int:
        return self.user.id

    @property
    def role(self) -> str:
        return self.user.role


def client_of(request: HTTPConnection) -> str:
    """The client's address for the audit log and the login limits: the TCP peer, unless the peer is one of the
    trusted proxies (setting ``trusted_proxies``); only then X-Forwarded-For is believed, read from the right and
    skipping trusted hops (a client can prepend anything to the header, but not what its proxy appends)."""
    peer = request.client.host if request.client else "unknown"
    settings = getattr(request.app.state, "settings", None)
    proxies = getattr(settings, "trusted_proxies", None)
    if not proxies or not _is_trusted(peer, proxies):
        return peer[:64]
    hops = [h.strip() for part in request.headers.getlist("x-forwarded-for") for h in part.split(",") if h.strip()]
    for hop in reversed(hops):
        if not _is_trusted(hop, proxies):
            return hop[:64]
    return (hops[0] if hops else peer)[:64]


def _is_trusted(address: str, proxies: list[str]) -> bool:
    import ipaddress

    try:
        ip = ipaddress.ip_address(address)
    except ValueError:
        return False
    return any(ip in ipaddress.ip_network(p, strict=False) for p in proxies)


def _token_from(request: Request) -> tuple[str | None, bool]:
    header = request.headers.get("authorization", "")
    if header.lower().startswith("bearer "):
        return header[7:].strip(), False
    cookie = request.cookies.get(SESSION_COOKIE)
    return (cookie, True) if cookie else (None, False)


def auth_cache_of(app: Any) -> AuthCache:
    """The app's cache of validated tokens (``app.state.auth_cache``, made by ``create_app``)."""
    return app.state.auth_cache


def authenticate_token(db: Session, settings: Settings, token: str) -> AuthInfo | None:
    """The live auth session of a token, sliding its idle timeout; None when unknown, revoked or expired.

    From the in-memory cache when it holds the token (no connection taken), else read from ``db`` and cached.
    """
    cache = auth_cache.for_engine(db.get_bind(), ttl_s=settings.auth_cache_ttl_s,
                                  flush_s=settings.auth_touch_flush_s)
    return cache.authenticate(db, token_hash(token), settings.session_idle_timeout_s)


async def current_principal(request: Request, settings: SettingsDep) -> Principal:
    """The caller, from the auth cache without a thread or a connection; on a miss the database is read in a worker
    thread with a session of its own, returned before the handler runs (no connection held while waiting)."""
    token, via_cookie = _token_from(request)
    if not token:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "not authenticated", {"WWW-Authenticate": "Bearer"})
    cache = auth_cache_of(request.app)
    digest = token_hash(token)
    auth = cache.get(digest, settings.session_idle_timeout_s)
    if auth is None:
        auth = await run_in_threadpool(cache.validate_own_session, digest, settings.session_idle_timeout_s,
                                       request.app.state.session_factory)
    return principal_from(request, auth, via_cookie)


def principal_from(request: Request, auth: AuthInfo | None, via_cookie: bool) -> Principal:
    if auth is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "session expired or revoked: log in again",
                            {"WWW-Authenticate": "Bearer"})
    if via_cookie and request.method in UNSAFE:
        sent = request.headers.get(CSRF_HEADER, "")
        if not sent or not same(sent, auth.csrf_token):
            raise HTTPException(status.HTTP_403_FORBIDDEN, "missing or wrong CSRF token (header X-CSRF-Token)")
    return Principal(auth.user, auth, via_cookie)


CurrentUser = Annotated[Principal, Depends(current_principal)]


def require(*roles: Role) -> Callable[[Principal], Principal]:
    allowed = {r.value for r in roles}

    async def dep(principal: CurrentUser) -> Principal:  # async: a role check needs no worker thread
        if principal.role not in allowed:
            raise HTTPException(status.HTTP_403_FORBIDDEN,
                                f"role {principal.role} may not do this (needs {' or '.join(sorted(allowed))})")
        return principal

    return dep


AnyUser = CurrentUser
Admin = Annotated[Principal, Depends(require(Role.ADMIN))]
Clinical = Annotated[Principal, Depends(require(Role.ADMIN, Role.CLINICIAN))]
Operator = Annotated[Principal, Depends(require(Role.ADMIN, Role.CLINICIAN, Role.RESEARCHER))]


def audit(db: Session, request: Request, user_id: int | None, action: str, target_type: str | None = None,
          target_id: int | None = None, **detail: Any) -> None:
    db.add(AuditEntry(user_id=user_id, action=action, target_type=target_type, target_id=target_id,
                      client=client_of(request), detail=detail))

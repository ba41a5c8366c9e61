"""Typed dependencies: database session, current user (cookie or bearer), roles, CSRF, audit."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Annotated, Any, Callable, Iterator

from fastapi import Depends, HTTPException, Request, status
from starlette.requests import HTTPConnection
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.core.security import Role, same, token_hash
from backend.core.settings import Settings
from backend.services.session_manager import SessionManager
from backend.storage.models import AuditEntry, AuthSession, User

SESSION_COOKIE = "rehabloop_session"
CSRF_COOKIE = "rehabloop_csrf"
CSRF_HEADER = "x-csrf-token"
UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}


def get_db(request: Request) -> Iterator[Session]:
    with request.app.state.session_factory() as db:
        yield db


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


def get_manager(request: Request) -> SessionManager:
    return request.app.state.manager


SessionDep = Annotated[Session, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
ManagerDep = Annotated[SessionManager, Depends(get_manager)]


@dataclass
class Principal:
    user: User
    auth: AuthSession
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


def authenticate_token(db: Session, settings: Settings, token: str) -> AuthSession | None:
    """The live auth session of a token, sliding its idle timeout; None when unknown, revoked or expired."""
    auth = db.scalar(select(AuthSession).where(AuthSession.token_hash == token_hash(token)))
    if auth is None or auth.revoked or not auth.user.active:
        return None
    now = datetime.now(timezone.utc)
    expires = _aware(auth.expires_at)
    last = _aware(auth.last_seen_at)
    if now >= expires or now - last > timedelta(seconds=settings.session_idle_timeout_s):
        return None
    if (now - last).total_seconds() > 15:
        auth.last_seen_at = now
        db.commit()
    return auth


def _aware(dt: datetime) -> datetime:
    return dt if dt.tzinfo else dt.replace(tzinfo=timezone.utc)


def current_principal(request: Request, db: SessionDep, settings: SettingsDep) -> Principal:
    token, via_cookie = _token_from(request)
    if not token:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "not authenticated", {"WWW-Authenticate": "Bearer"})
    auth = authenticate_token(db, settings, token)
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

    def dep(principal: CurrentUser) -> Principal:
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

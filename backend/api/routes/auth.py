"""Login and logout.  A login issues a random server-side session: HttpOnly SameSite=Strict cookie for the browser,
the same token as a bearer for scripts, plus a CSRF token that cookie-authenticated writes must echo.

Login limits (issue 11): failed logins are counted per username *and* per client address, and a lock-out never
shuts a clinician out of their usual client.  A *known* client is a browser holding this user's device cookie
(``rehabloop_device``, an HMAC of a random nonce and the username, set at each successful login: OWASP's "device
cookies" against lock-out attacks), or, for scripts, an address this user logged in from successfully before.  A
known client is only limited by its own failures for that user; every other client by the user's failures from
unknown clients and by its address's failures (whatever the usernames).  Check and record are one step under a lock
(:class:`LoginLimiter`): a guess reserves its failure before the password is verified and the reservation is
released on success, so parallel guesses cannot get more than the limit verified.  The limiter is in memory, for
the one service process (the attempts are also written to ``login_attempts`` for the record).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Hashable

from fastapi import APIRouter, HTTPException, Request, Response, status
from sqlalchemy import select, update

from backend.api import auth_cache
from backend.api.deps import CSRF_COOKIE, SESSION_COOKIE, CurrentUser, SessionDep, SettingsDep, audit, client_of
from backend.api.live import SESSION_ENDED
from backend.api.routes.audit import audit_read
from backend.api.schemas.auth import LoginIn, LoginOut, UserOut
from backend.core.security import DUMMY_HASH, new_token, token_hash, verify_password
from backend.core.settings import Settings
from backend.storage.models import AuthSession, LoginAttempt, User

router = APIRouter(prefix="/auth", tags=["auth"])

DEVICE_COOKIE = "rehabloop_device"
DEVICE_COOKIE_PATH = "/api/v1/auth"
DEVICE_COOKIE_MAX_AGE_S = 180 * 24 * 3600
PRUNE_ABOVE_KEYS = 10_000


@dataclass
class _Reservation:
    keys: list[Hashable]
    at: float


class LoginLimiter:
    """Sliding-window failure counters, checked and reserved atomically (one lock; no I/O under it)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._failures: dict[Hashable, deque[float]] = {}

    def reserve(self, limits: list[tuple[Hashable, int]], window_s: float,
                now: float | None = None) -> _Reservation | float:
        """Count one failure on every key (undone by :meth:`release` on success), or, when a key is at its limit,
        the seconds until it frees (nothing counted)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if len(self._failures) > PRUNE_ABOVE_KEYS:  # keys nobody tries again would otherwise stay forever
                for key in [k for k, q in self._failures.items() if not q or q[-1] <= now - window_s]:
                    del self._failures[key]
            retry = 0.0
            for key, limit in limits:
                q = self._failures.get(key)
                if q is None:
                    continue
                while q and q[0] <= now - window_s:
                    q.popleft()
                if not q:
                    del self._failures[key]
                elif len(q) >= limit:
                    retry = max(retry, q[len(q) - limit] + window_s - now)
            if retry > 0:
                return retry
            for key, _ in limits:
                self._failures.setdefault(key, deque()).append(now)
            return _Reservation([k for k, _ in limits], now)

    def release(self, reservation: _Reservation) -> None:
        """The login succeeded: its reserved failure is taken back."""
        with self._lock:
            for key in reservation.keys:
                q = self._failures.get(key)
                if q is not None:
                    try:
                        q.remove(reservation.at)
                    except ValueError:
                        pass
                    if not q:
                        del self._failures[key]


_limiter_lock = threading.Lock()


def limiter_of(request: Request) -> LoginLimiter:
    """The app's limiter (created on first use; one per app so that tests do not share counters)."""
    state = request.app.state
    with _limiter_lock:
        lim = getattr(state, "login_limiter", None)
        if lim is None:
            lim = state.login_limiter = LoginLimiter()
    return lim


def _device_mac(settings: Settings, nonce: str, username: str) -> str:
    key = settings.resolved_secret_key().encode()
    mac = hmac.new(key, f"rehabloop-device|{nonce}|{username}".encode(), hashlib.sha256).digest()
    return base64.urlsafe_b64encode(mac[:18]).decode()


def device_cookie_value(settings: Settings, username: str) -> str:
    nonce = secrets.token_urlsafe(12)
    return f"{nonce}.{_device_mac(settings, nonce, username)}"


def device_of(request: Request, settings: Settings, username: str) -> str | None:
    """The device id (the nonce) when the request carries a valid device cookie for this username."""
    raw = request.cookies.get(DEVICE_COOKIE, "")
    nonce, _, mac = raw.partition(".")
    if not nonce or not mac or len(raw) > 128:
        return None
    return nonce if hmac.compare_digest(mac, _device_mac(settings, nonce, username)) else None


def _limits(request: Request, db: SessionDep, settings: Settings, username: str,
            client: str) -> tuple[list[tuple[Hashable, int]], str | None]:
    """The counters this attempt is checked against, and the device id when the browser is a known one."""
    device = device_of(request, settings, username)
    if device is not None:
        return [(("device", username, device), settings.login_max_failures)], device
    known = db.scalar(select(LoginAttempt.id).where(
        LoginAttempt.username == username, LoginAttempt.client == client, LoginAttempt.success.is_(True)).limit(1))
    if known is not None:
        return [(("known", username, client), settings.login_max_failures)], None
    return [(("user", username), settings.login_max_failures),
            (("client", client), settings.login_max_failures_per_client)], None


@router.post("/login", response_model=LoginOut)
def login(body: LoginIn, request: Request, response: Response, db: SessionDep, settings: SettingsDep) -> LoginOut:
    client = client_of(request)
    limits, device = _limits(request, db, settings, body.username, client)
    reserved = limiter_of(request).reserve(limits, settings.login_window_s)
    if not isinstance(reserved, _Reservation):
        wait_s = max(1, int(reserved + 0.999))
        # once per username and client per 5 min: a flood of refused guesses must not flood the audit log
        if audit_read(db, request, None, "login_rate_limited", "user", None, dedup_key=(body.username, client),
                      username=body.username, scope=str(limits[0][0][0]) if len(limits) == 1 else "user_or_client"):
            db.commit()
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                            f"too many failed logins; try again in {max(1, round(wait_s / 60))} min",
                            {"Retry-After": str(wait_s)})
    user = db.scalar(select(User).where(User.username == body.username))
    ok = verify_password(user.password_hash if user else DUMMY_HASH, body.password) and bool(user and user.active)
    db.add(LoginAttempt(username=body.username, client=client, success=ok))
    if not ok:
        audit(db, request, user.id if user else None, "login_failed", "user", user.id if user else None,
              username=body.username)
        db.commit()
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
    assert user is not None
    limiter_of(request).release(reserved)
    token = new_token()
    csrf = new_token()
    now = datetime.now(timezone.utc)
    db.add(AuthSession(token_hash=token_hash(token), csrf_token=csrf, user_id=user.id, created_at=now,
                       last_seen_at=now, expires_at=now + timedelta(seconds=settings.session_absolute_timeout_s)))
    audit(db, request, user.id, "login", "user", user.id)
    db.commit()
    common = {"secure": settings.cookie_secure, "samesite": "strict", "path": "/",
              "max_age": settings.session_absolute_timeout_s}
    response.set_cookie(SESSION_COOKIE, token, httponly=True, **common)
    response.set_cookie(CSRF_COOKIE, csrf, httponly=False, **common)
    if device is None:
        response.set_cookie(DEVICE_COOKIE, device_cookie_value(settings, user.username), httponly=True,
                            secure=settings.cookie_secure, samesite="strict", path=DEVICE_COOKIE_PATH,
                            max_age=DEVICE_COOKIE_MAX_AGE_S)
    return LoginOut(access_token=token, csrf_token=csrf, expires_in_s=settings.session_absolute_timeout_s,
                    idle_timeout_s=settings.session_idle_timeout_s,
                    user=UserOut(id=user.id, username=user.username, role=user.role, active=user.active))


def revoke_user_sessions(request: Request, db: SessionDep, user_id: int, reason: str = SESSION_ENDED) -> int:
    """Revoke every login session of a user for good (password change, deactivation: re-activating the user does
    not revive them), forget them in the auth cache and close their live sockets.  Commits; how many were live."""
    n = db.execute(update(AuthSession).where(AuthSession.user_id == user_id, AuthSession.revoked.is_(False))
                   .values(revoked=True)).rowcount or 0
    db.commit()
    auth_cache.invalidate_user(user_id)
    request.app.state.live_hub.end_user(user_id, reason)
    return n


@router.post("/logout", status_code=204)
def logout(principal: CurrentUser, request: Request, response: Response, db: SessionDep) -> Response:
    auth = db.get(AuthSession, principal.auth.id)
    if auth is not None:
        auth.revoked = True
    audit(db, request, principal.id, "logout", "user", principal.id)
    db.commit()
    auth_cache.invalidate_auth(principal.auth.id)
    request.app.state.live_hub.end_auth_sessions([principal.auth.id], SESSION_ENDED)
    response = Response(status_code=204)
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    return response

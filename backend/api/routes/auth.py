"""Login and logout.  A login issues a random server-side session: HttpOnly SameSite=Strict cookie for the browser,
the same token as a bearer for scripts, plus a CSRF token that cookie-authenticated writes must echo."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

from fastapi import APIRouter, HTTPException, Request, Response, status
from sqlalchemy import func, select

from backend.api.deps import CSRF_COOKIE, SESSION_COOKIE, CurrentUser, SessionDep, SettingsDep, audit, client_of
from backend.api.schemas.auth import LoginIn, LoginOut, UserOut
from backend.core.security import DUMMY_HASH, new_token, token_hash, verify_password
from backend.storage.models import AuthSession, LoginAttempt, User

router = APIRouter(prefix="/auth", tags=["auth"])


@router.post("/login", response_model=LoginOut)
def login(body: LoginIn, request: Request, response: Response, db: SessionDep, settings: SettingsDep) -> LoginOut:
    client = client_of(request)
    since = datetime.now(timezone.utc) - timedelta(seconds=settings.login_window_s)
    failures = db.scalar(select(func.count()).select_from(LoginAttempt).where(
        LoginAttempt.username == body.username, LoginAttempt.success.is_(False), LoginAttempt.at >= since))
    if failures >= settings.login_max_failures:
        audit(db, request, None, "login_rate_limited", "user", None, username=body.username)
        db.commit()
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                            f"too many failed logins for this user; try again in {settings.login_window_s // 60} min",
                            {"Retry-After": str(settings.login_window_s)})
    user = db.scalar(select(User).where(User.username == body.username))
    ok = verify_password(user.password_hash if user else DUMMY_HASH, body.password) and bool(user and user.active)
    db.add(LoginAttempt(username=body.username, client=client, success=ok))
    if not ok:
        audit(db, request, user.id if user else None, "login_failed", "user", user.id if user else None,
              username=body.username)
        db.commit()
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
    assert user is not None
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
    return LoginOut(access_token=token, csrf_token=csrf, expires_in_s=settings.session_absolute_timeout_s,
                    idle_timeout_s=settings.session_idle_timeout_s,
                    user=UserOut(id=user.id, username=user.username, role=user.role, active=user.active))


@router.post("/logout", status_code=204)
def logout(principal: CurrentUser, request: Request, response: Response, db: SessionDep) -> Response:
    auth = db.get(AuthSession, principal.auth.id)
    if auth is not None:
        auth.revoked = True
    audit(db, request, principal.id, "logout", "user", principal.id)
    db.commit()
    response = Response(status_code=204)
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    return response

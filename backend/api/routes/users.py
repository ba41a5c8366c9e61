"""Users: the caller, the list and creation (admin), changes by an admin (role, active, password reset) and a
user's own password change.  A password change or a deactivation revokes every login session of the user for good
(re-activation does not revive them) and closes the user's live sockets (:func:`revoke_user_sessions`)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Request, Response, status
from pydantic import Field
from sqlalchemy import select

from backend.api.deps import CSRF_COOKIE, SESSION_COOKIE, Admin, CurrentUser, SessionDep, audit
from backend.api.routes.auth import revoke_user_sessions
from backend.api.schemas.auth import UserIn, UserOut
from backend.api.schemas.common import DbId, Strict
from backend.core.security import hash_password, verify_password
from backend.storage.models import User

router = APIRouter(prefix="/users", tags=["users"])


class UserPatch(Strict):
    """Admin changes to a user; any subset of the fields."""

    role: Literal["admin", "clinician", "researcher"] | None = None
    active: bool | None = None
    password: str | None = Field(None, min_length=10, max_length=256, description="a new password (reset)")


class PasswordChange(Strict):
    current_password: str = Field(min_length=1, max_length=256)
    new_password: str = Field(min_length=10, max_length=256, description="at least 10 characters")


def _out(u: User) -> UserOut:
    return UserOut(id=u.id, username=u.username, role=u.role, active=u.active)


@router.get("/me", response_model=UserOut)
def me(principal: CurrentUser) -> UserOut:
    u = principal.user
    return UserOut(id=u.id, username=u.username, role=u.role, active=u.active)


@router.get("", response_model=list[UserOut])
def list_users(principal: Admin, db: SessionDep) -> list[UserOut]:
    return [_out(u) for u in db.scalars(select(User).order_by(User.id))]


@router.post("", response_model=UserOut, status_code=201)
def create_user(body: UserIn, principal: Admin, request: Request, db: SessionDep) -> UserOut:
    if db.scalar(select(User).where(User.username == body.username)) is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"user {body.username} exists")
    user = User(username=body.username, password_hash=hash_password(body.password), role=body.role)
    db.add(user)
    db.flush()
    audit(db, request, principal.id, "user_created", "user", user.id, username=user.username, role=user.role)
    db.commit()
    return _out(user)


@router.patch("/{user_id}", response_model=UserOut)
def update_user(user_id: DbId, body: UserPatch, principal: Admin, request: Request, db: SessionDep) -> UserOut:
    """Role, active flag, password reset.  Deactivating or resetting the password ends the user's logins at once
    (sockets included); an admin cannot deactivate or demote themself (the last way back in)."""
    user = db.get(User, user_id)
    if user is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no user {user_id}")
    if user.id == principal.id and (body.active is False or (body.role is not None and body.role != "admin")):
        raise HTTPException(status.HTTP_409_CONFLICT, "an administrator cannot deactivate or demote themself")
    changed: dict[str, object] = {}
    if body.role is not None and body.role != user.role:
        changed["role"] = body.role
        user.role = body.role
    if body.active is not None and body.active != user.active:
        changed["active"] = body.active
        user.active = body.active
    if body.password is not None:
        changed["password"] = "reset"
        user.password_hash = hash_password(body.password)
    if changed:
        audit(db, request, principal.id, "user_updated", "user", user.id, username=user.username, **changed)
    db.commit()
    if body.password is not None or changed.get("active") is False:
        revoke_user_sessions(request, db, user.id,
                             "session ended (password changed)" if body.password is not None
                             else "session ended (account deactivated)")
    elif "role" in changed:
        from backend.api import auth_cache

        auth_cache.invalidate_user(user.id)
    db.refresh(user)
    return _out(user)


@router.post("/me/password", status_code=204)
def change_own_password(body: PasswordChange, principal: CurrentUser, request: Request,
                        db: SessionDep) -> Response:
    """Change one's own password (the current one is asked again).  Every login of the user ends, this one too:
    log in again with the new password."""
    user = db.get(User, principal.id)
    assert user is not None
    if not verify_password(user.password_hash, body.current_password):
        raise HTTPException(422, [{"loc": ["body", "current_password"], "msg": "wrong current password",
                                   "type": "value_error"}])
    user.password_hash = hash_password(body.new_password)
    audit(db, request, user.id, "password_changed", "user", user.id)
    db.commit()
    revoke_user_sessions(request, db, user.id, "session ended (password changed)")
    response = Response(status_code=204)
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    return response

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, status
from sqlalchemy import select

from backend.api.deps import Admin, CurrentUser, SessionDep, audit
from backend.api.schemas.auth import UserIn, UserOut
from backend.core.security import hash_password
from backend.storage.models import User

router = APIRouter(prefix="/users", tags=["users"])


def _out(u: User) -> UserOut:
    return UserOut(id=u.id, username=u.username, role=u.role, active=u.active)


@router.get("/me", response_model=UserOut)
def me(principal: CurrentUser) -> UserOut:
    return _out(principal.user)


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

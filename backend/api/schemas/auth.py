from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from backend.api.schemas.common import Strict

Username = Field(min_length=3, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")


class LoginIn(Strict):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=256)


class LoginOut(BaseModel):
    access_token: str
    token_type: Literal["bearer"] = "bearer"
    csrf_token: str
    expires_in_s: int
    idle_timeout_s: int
    user: "UserOut"


class UserIn(Strict):
    username: str = Username
    password: str = Field(min_length=10, max_length=256, description="at least 10 characters")
    role: Literal["admin", "clinician", "researcher"]


class UserOut(BaseModel):
    id: int
    username: str
    role: str
    active: bool


LoginOut.model_rebuild()

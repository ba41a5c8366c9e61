from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from backend.api.schemas.common import DB_ID_MAX, Strict, UtcDateTime


class SessionIn(Strict):
    patient_id: int = Field(ge=1, le=DB_ID_MAX)
    protocol: str = Field(min_length=1, max_length=32)
    params: dict[str, Any] = Field(default_factory=dict)
    clock: Literal["realtime", "fast"] = "realtime"
    preset: str | None = Field(None, max_length=32)
    seed: int | None = Field(None, ge=0, le=2**31 - 1)


class AbortIn(Strict):
    reason: str | None = Field(None, max_length=255)


class SessionOut(BaseModel):
    id: int
    state: str
    phase: str | None
    phase_elapsed_s: float | None
    phase_duration_s: float | None = None
    t_s: float | None = None
    protocol: str
    patient_id: int
    params: dict[str, Any]
    clock: str
    preset: str | None
    seed: int
    reason: str | None
    created_by: int | None
    created_at: UtcDateTime
    started_at: UtcDateTime | None
    ended_at: UtcDateTime | None
    phases: list[dict[str, Any]]


class EventOut(BaseModel):
    id: int
    at: UtcDateTime
    t_s: float | None
    kind: str
    message: str
    user_id: int | None
    username: str | None
    data: dict[str, Any]


class DisplayTokenOut(BaseModel):
    token: str
    url: str
    expires_at: UtcDateTime

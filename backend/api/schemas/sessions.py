from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from backend.api.schemas.common import DB_ID_MAX, Strict, UtcDateTime


class SessionIn(Strict):
    patient_id: int = Field(ge=1, le=DB_ID_MAX)
    protocol: str = Field(min_length=1, max_length=32)
    params: dict[str, Any] = Field(default_factory=dict)
    clock: Literal["realtime", "fast"] = "realtime"
    preset: str | None = Field(None, max_length=32)
    seed: int | None = Field(None, ge=0, le=2**31 - 1)
    #: the configured station (GET /stations); none: the default station of the protocol's kind
    station: str | None = Field(None, min_length=1, max_length=64)


class AbortIn(Strict):
    reason: str | None = Field(None, max_length=255)


class SetpointIn(Strict):
    """A live set point (``POST /sessions/{id}/setpoint``): one the session's protocol declares for its
    parameters, within its bounds (422 naming ``name`` or ``value`` otherwise)."""

    name: str = Field(min_length=1, max_length=64, description="the set point, as the protocol declares it")
    value: float = Field(description="the new value, in the set point's unit (finite, within its bounds)")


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
    #: the configured station the session runs on (None: recorded before stations were configured)
    station: str | None = None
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


class ReanalyzeIn(Strict):
    reason: str | None = Field(None, max_length=255, description="why the session is re-analysed (kept with the "
                                                                 "new results version)")


class SessionResultsOut(BaseModel):
    """A session's results (``GET /sessions/{id}/results``): which session, protocol, state and results version,
    then the protocol's results keys at the top level (``../shared/API_CONTRACT.md``, "Results"; each protocol's
    results model is in the OpenAPI components as ``<Protocol>Results``)."""

    model_config = ConfigDict(extra="allow")

    session_id: int
    protocol: str
    state: str
    #: the results version returned (None: a session recorded before results were versioned)
    version: int | None = None


class ReanalysisOut(BaseModel):
    """A new results version: the protocol's analysis of the stored record (``POST .../reanalyze``)."""

    version: int
    analysis_version: int | None
    results: dict[str, Any]


class ResultVersionOut(BaseModel):
    """One results version of a session (1: what the run gave at its end; each re-analysis adds one)."""

    version: int
    created_at: UtcDateTime
    #: who asked for it (None: the run itself)
    created_by: int | None
    #: the protocol's analysis version (None: results given by the protocol's run, not computed from the record)
    analysis_version: int | None
    record_format: int | None
    reason: str
    #: whether this version is the session's current results (``GET .../results``)
    current: bool


class ResultVersionDetailOut(ResultVersionOut):
    results: dict[str, Any]

"""SQLAlchemy 2 typed ORM models.  Portable: nothing SQLite-only here (the engine setup holds the pragmas).

Time series are not ORM rows per sample: :class:`SampleChunk` stores a block of one stream's samples as packed
little-endian float64 arrays (times, and an ``n x channels`` value matrix), written in batches by the recorder.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class User(Base):
    __tablename__ = "users"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(16))
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class AuthSession(Base):
    """A server-side login session; only the SHA-256 of the token is stored."""

    __tablename__ = "auth_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    last_seen_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    revoked: Mapped[bool] = mapped_column(Boolean, default=False)

    user: Mapped[User] = relationship()


class LoginAttempt(Base):
    __tablename__ = "login_attempts"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64), index=True)
    client: Mapped[str] = mapped_column(String(64))
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, index=True)
    success: Mapped[bool] = mapped_column(Boolean)


class AuditEntry(Base):
    """Audit log of logins and patient-record access (session actions are in :class:`SessionEvent`)."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, index=True)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    action: Mapped[str] = mapped_column(String(64))
    target_type: Mapped[str | None] = mapped_column(String(32), nullable=True)
    target_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    client: Mapped[str | None] = mapped_column(String(64), nullable=True)
    detail: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class Patient(Base):
    __tablename__ = "patients"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    code: Mapped[str] = mapped_column(String(32), unique=True)
    paretic_side: Mapped[str | None] = mapped_column(String(8), nullable=True)
    body_mass_kg: Mapped[float | None] = mapped_column(Float, nullable=True)
    body_weight_support_pct: Mapped[float | None] = mapped_column(Float, nullable=True)
    max_work_rate_w: Mapped[float | None] = mapped_column(Float, nullable=True)
    vo2_peak_ml_min: Mapped[float | None] = mapped_column(Float, nullable=True)
    rope_force_limit_lb: Mapped[float | None] = mapped_column(Float, nullable=True)
    notes: Mapped[str] = mapped_column(Text, default="")
    #: models learnt for this patient (force profile, passive map, VO2 model), keyed by kind
    models: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)


class TrainingSession(Base):
    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id", ondelete="RESTRICT"), index=True)
    protocol: Mapped[str] = mapped_column(String(32))
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    clock: Mapped[str] = mapped_column(String(16))
    preset: Mapped[str | None] = mapped_column(String(32), nullable=True)
    seed: Mapped[int] = mapped_column(Integer)
    state: Mapped[str] = mapped_column(String(16), index=True)
    phase: Mapped[str | None] = mapped_column(String(32), nullable=True)
    reason: Mapped[str | None] = mapped_column(String(255), nullable=True)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    #: simulated/session time reached (s since start) as last recorded
    elapsed_s: Mapped[float] = mapped_column(Float, default=0.0)
    #: the start document as the run emitted it (``RunStart.stored()``: planned phases, control rate, validated
    #: parameters, patient record at the start, station, seed): the phases that ran are read from here, not
    #: recomputed from today's code, and re-analysis rebuilds the record from it; NULL before revision 0003
    start_doc: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: what a simulated station exposed about itself at the end (``RunStop.sim_truth``); NULL on a real station
    sim_truth: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: the configured station (``stations.name``) the session was created on; NULL before revision 0004 (the
    #: station was then its preset's kind). A plain name, no foreign key: a deleted station keeps its history.
    station: Mapped[str | None] = mapped_column(String(64), nullable=True)

    patient: Mapped[Patient] = relationship()


class StationRow(Base):
    """A configured station instance (``backend.domain.devices.station_config.StationConfig``): the searchable
    columns, and the bindings, limits, options, preset and source id as the JSON ``config`` (revision 0004)."""

    __tablename__ = "stations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    kind: Mapped[str] = mapped_column(String(32), index=True)
    driver: Mapped[str] = mapped_column(String(32))
    location: Mapped[str] = mapped_column(String(128), default="")
    enabled: Mapped[bool] = mapped_column(Boolean, default=True)
    config: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)
    updated_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)


class SessionEvent(Base):
    """Phase changes, commands, setting changes, alarms, e-stops: who, when (wall and session time), what."""

    __tablename__ = "session_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    t_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    kind: Mapped[str] = mapped_column(String(32))
    message: Mapped[str] = mapped_column(Text, default="")
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    data: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class SessionResult(Base):
    """The session's current results (the newest of :class:`SessionResultVersion`; ``version`` says which)."""

    __tablename__ = "session_results"

    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    data: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    version: Mapped[int] = mapped_column(Integer, default=1, server_default="1")


class SessionResultVersion(Base):
    """Every results version of a session: 1 is what the run gave at its end, each re-analysis adds the next
    (the old ones are kept).  ``analysis_version`` is the protocol's analysis version and ``record_format`` the
    record layout the results were computed from (NULL: results of a protocol's run, not of ``compute``)."""

    __tablename__ = "session_result_versions"

    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True)
    version: Mapped[int] = mapped_column(Integer, primary_key=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    #: who asked for it (NULL: the run itself)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    analysis_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    record_format: Mapped[int | None] = mapped_column(Integer, nullable=True)
    reason: Mapped[str] = mapped_column(Text, default="")
    data: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class SessionChannel(Base):
    """A recorded channel: its stream, unit, nominal rate and column in the stream's chunks."""

    __tablename__ = "session_channels"
    __table_args__ = (UniqueConstraint("session_id", "stream", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    stream: Mapped[str] = mapped_column(String(32))
    name: Mapped[str] = mapped_column(String(64))
    unit: Mapped[str] = mapped_column(String(16))
    rate_hz: Mapped[float] = mapped_column(Float)
    column: Mapped[int] = mapped_column(Integer)
    #: the producer's descriptor (``ChannelSpec``): left/right, measured/reference/command/..., body part, axis;
    #: NULL for sessions recorded before revision 0002
    side: Mapped[str | None] = mapped_column(String(8), nullable=True)
    role: Mapped[str | None] = mapped_column(String(16), nullable=True)
    part: Mapped[str | None] = mapped_column(String(32), nullable=True)
    axis: Mapped[str | None] = mapped_column(String(8), nullable=True)


class SampleChunk(Base):
    """A block of consecutive samples of one stream: ``t_blob`` = n float64 times (s since session start),
    ``v_blob`` = n x n_channels float64 values (row-major, NaN = missing)."""

    __tablename__ = "sample_chunks"
    __table_args__ = (Index("ix_sample_chunks_session_stream_t0", "session_id", "stream", "t0_s"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    stream: Mapped[str] = mapped_column(String(32))
    t0_s: Mapped[float] = mapped_column(Float)
    n: Mapped[int] = mapped_column(Integer)
    n_channels: Mapped[int] = mapped_column(Integer)
    t_blob: Mapped[bytes] = mapped_column(LargeBinary)
    v_blob: Mapped[bytes] = mapped_column(LargeBinary)


class DisplayToken(Base):
    __tablename__ = "display_tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))

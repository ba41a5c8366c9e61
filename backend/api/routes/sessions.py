"""Sessions: create, lifecycle, status, events, results, recorded samples, display tokens.

Who may do what (researchers script sessions; clinicians are responsible for the patient):

- safety parameters (the params models' fields marked ``SAFETY``: force limits, margins, overrides, work-rate
  caps, suspender ceilings) may be set to a non-default value by a clinician or an admin only; a researcher
  gets 403 naming the fields;
- a researcher may start, pause, resume, advance or abort only the sessions they created (403 otherwise), so
  that nobody's script interferes with a clinician's live session; clinicians and admins may command any
  session;
- the e-stop (``POST /estop``) stays open to every authenticated user: it only ever makes things safe.
"""

from __future__ import annotations

from dataclasses import asdict
from datetime import datetime, timedelta, timezone
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request, status
from pydantic import Field
from fastapi.responses import StreamingResponse
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError

from backend.api.deps import Operator, SessionDep, SettingsDep, ManagerDep, audit
from backend.api.routes.audit import audit_read
from backend.api.routes.gait import raise_for, sandbox_of
from backend.api.schemas.common import Strict
from backend.api.schemas.common import DB_ID_MAX, DbId
from backend.api.schemas.sessions import (
    SessionResultsOut,
    AbortIn,
    DisplayTokenOut,
    EventOut,
    ReanalysisOut,
    ReanalyzeIn,
    ResultVersionDetailOut,
    ResultVersionOut,
    SessionIn,
    SessionOut,
    SetpointIn,
)
from backend.domain.protocols.base import safety_overrides
from backend.core.security import new_token, token_hash
from backend.domain.runner.lifecycle import SessionState
from backend.services.reanalysis import reanalyze
from backend.services.sandbox import SandboxError
from backend.storage import timeseries
from backend.storage.models import (
    DisplayToken,
    SessionEvent,
    SessionResult,
    SessionResultVersion,
    TrainingSession,
    User,
)
from backend.storage.record_store import RecordUnavailable, analysis_of, load_record

router = APIRouter(prefix="/sessions", tags=["sessions"])


def _get(db: SessionDep, session_id: int) -> TrainingSession:
    s = db.get(TrainingSession, session_id)
    if s is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no session {session_id}")
    return s


def session_out(s: TrainingSession, manager: ManagerDep) -> SessionOut:
    live = manager.status(s.id)
    definition = manager.protocols.protocols.get(s.protocol)
    phases: list[dict[str, Any]] = []
    if s.start_doc is not None:  # the phases the run planned, as its start document stored them (0003)
        phases = list(s.start_doc.get("phases") or [])
    elif definition is not None:  # not started yet (or recorded before 0003): from today's protocol code
        try:
            phases = [asdict(p) for p in definition.phases(definition.parse_params(s.params))]
        except Exception:  # noqa: BLE001 - stored params of an older protocol version
            phases = []
    state = live["state"] if live else s.state
    phase = live["phase"] if live else s.phase
    return SessionOut(
        id=s.id, state=state, phase=phase,
        phase_elapsed_s=live["phase_elapsed_s"] if live else None,
        phase_duration_s=live["phase_duration_s"] if live else None,
        t_s=live["t_s"] if live else s.elapsed_s,
        protocol=s.protocol, patient_id=s.patient_id, params=s.params, clock=s.clock, preset=s.preset,
        seed=s.seed, station=s.station, reason=(live["reason"] if live else None) or s.reason, created_by=s.created_by,
        created_at=s.created_at, started_at=s.started_at, ended_at=s.ended_at, phases=phases,
    )


@router.get("", response_model=list[SessionOut])
def list_sessions(principal: Operator, db: SessionDep, manager: ManagerDep,
                  patient_id: int | None = Query(None, ge=1, le=DB_ID_MAX),
                  protocol: str | None = Query(None, min_length=1, max_length=64,
                                               description="only sessions of this protocol (an unknown id is a 422)"),
                  state: SessionState | None = Query(None, description="only sessions in this state (e.g. completed: "
                                                     "the dashboard's trends and previous-visit comparison)"),
                  limit: int = Query(100, ge=1, le=1000)) -> list[SessionOut]:
    stmt = select(TrainingSession).order_by(TrainingSession.id.desc()).limit(limit)
    if patient_id is not None:
        stmt = stmt.where(TrainingSession.patient_id == patient_id)
    if protocol is not None:
        if protocol not in manager.protocols.protocols:
            raise HTTPException(422, [{"loc": ["query", "protocol"], "msg": f"unknown protocol {protocol!r}",
                                       "type": "value_error"}])
        stmt = stmt.where(TrainingSession.protocol == protocol)
    if state is not None:
        # the stored state: final for an ended session (a running one's live state is newer, see session_out)
        stmt = stmt.where(TrainingSession.state == state.value)
    return [session_out(s, manager) for s in db.scalars(stmt)]


@router.post("", status_code=201, response_model=SessionOut)
def create_session(body: SessionIn, principal: Operator, db: SessionDep, manager: ManagerDep) -> SessionOut:
    definition = manager.protocols.protocols.get(body.protocol)
    if definition is not None and principal.role not in ("clinician", "admin"):
        restricted = safety_overrides(definition.parse_params(body.params))  # ValidationError -> 422
        if restricted:
            raise HTTPException(status.HTTP_403_FORBIDDEN,
                                f"only a clinician or an admin may set {', '.join(restricted)} (safety "
                                f"parameters; leave them at their defaults)")
    s = manager.create(db, patient_id=body.patient_id, protocol=body.protocol, params=body.params, clock=body.clock,
                       preset=body.preset, seed=body.seed, user_id=principal.id, station=body.station)
    db.commit()
    return session_out(s, manager)


@router.get("/{session_id}", response_model=SessionOut)
def read_session(session_id: DbId, principal: Operator, request: Request, db: SessionDep,
                 manager: ManagerDep) -> SessionOut:
    s = _get(db, session_id)
    if audit_read(db, request, principal.id, "session_read", "session", session_id, patient_id=s.patient_id):
        db.commit()  # audited once per user and session per 5 min (the live page polls)
    return session_out(s, manager)


def _lifecycle(name: str):  # noqa: ANN202
    def endpoint(session_id: DbId, principal: Operator, db: SessionDep, manager: ManagerDep,
                 body: AbortIn | None = None) -> SessionOut:
        s = _get(db, session_id)
        if principal.role not in ("clinician", "admin") and s.created_by != principal.id:
            raise HTTPException(status.HTTP_403_FORBIDDEN,
                                f"a researcher may {name} only the sessions they created (session "
                                f"{session_id} was created by someone else); the e-stop is open to everyone")
        if name == "start":
            manager.start(session_id, principal.id)
        else:
            data = {"reason": body.reason} if (body and body.reason) else {}
            manager.command(session_id, name, principal.id, **data)
        db.expire_all()
        return session_out(_get(db, session_id), manager)

    endpoint.__name__ = f"{name}_session"
    return endpoint


for _name in ("start", "pause", "resume", "advance", "abort"):
    router.add_api_route(f"/{{session_id}}/{_name}", _lifecycle(_name), methods=["POST"], response_model=SessionOut,
                         summary=f"{_name} a session (409 when its state does not allow it)")


@router.post("/{session_id}/setpoint", response_model=SessionOut,
             summary="change a live set point (422 outside its bounds or unknown, 409 unless running or paused)")
def setpoint_session(session_id: DbId, body: SetpointIn, principal: Operator, db: SessionDep,
                     manager: ManagerDep) -> SessionOut:
    """A person changes one of the live set points the session's protocol declares (``fes_cadence``'s cadence
    reference in its "throttle" mode), as with the lifecycle commands: a researcher only on the sessions they
    created.  Queued to the runner, applied at its next tick and recorded there as a ``command`` event with the
    user; the current values are in the live frames (``live.setpoints``)."""
    s = _get(db, session_id)
    if principal.role not in ("clinician", "admin") and s.created_by != principal.id:
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            f"a researcher may change set points only on the sessions they created (session "
                            f"{session_id} was created by someone else)")
    manager.setpoint(session_id, body.name, body.value, principal.id)
    db.expire_all()
    return session_out(_get(db, session_id), manager)


@router.get("/{session_id}/events", response_model=list[EventOut])
def session_events(session_id: DbId, principal: Operator, request: Request, db: SessionDep) -> list[EventOut]:
    s = _get(db, session_id)
    if audit_read(db, request, principal.id, "session_events_read", "session", session_id,
                  patient_id=s.patient_id):
        db.commit()
    rows = db.execute(
        select(SessionEvent, User.username).outerjoin(User, User.id == SessionEvent.user_id)
        .where(SessionEvent.session_id == session_id).order_by(SessionEvent.id)
    ).all()
    return [EventOut(id=e.id, at=e.at, t_s=e.t_s, kind=e.kind, message=e.message, user_id=e.user_id,
                     username=name, data=e.data) for e, name in rows]


@router.get("/{session_id}/results", response_model=SessionResultsOut)
def session_results(session_id: DbId, principal: Operator, request: Request, db: SessionDep,
                    manager: ManagerDep,
                    version: int | None = Query(None, ge=1, le=DB_ID_MAX,
                                                description="a results version (default: the current one)"),
                    ) -> dict[str, Any]:
    """The session's results: the current version, or ``version`` (each re-analysis adds one; 404 for a version
    the session does not have)."""
    s = _get(db, session_id)
    live = manager.status(session_id)
    state = SessionState(live["state"] if live else s.state)
    if not state.ended:
        raise HTTPException(status.HTTP_409_CONFLICT, f"results are ready when the session has ended (it is "
                                                      f"{state.value})")
    manager.wait(session_id, 10)
    db.expire_all()
    res = db.get(SessionResult, session_id)
    current = res.version if res else None
    if version is not None and version != current:
        v = db.get(SessionResultVersion, (session_id, version))
        if v is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"session {session_id} has no results version {version}")
        data, current = dict(v.data), version
    else:
        data = dict(res.data) if res else {}
    audit(db, request, principal.id, "results_read", "session", session_id, patient_id=s.patient_id,
          **({"version": current} if current is not None else {}))
    db.commit()
    return {"session_id": session_id, "protocol": s.protocol, "state": state.value, "version": current, **data}


@router.get("/{session_id}/channels")
def session_channels(session_id: DbId, principal: Operator, db: SessionDep) -> list[dict[str, Any]]:
    _get(db, session_id)
    return [{"stream": c.stream, "name": c.name, "unit": c.unit, "rate_hz": c.rate_hz, "side": c.side,
             "role": c.role or "measured", "part": c.part, "axis": c.axis}
            for c in timeseries.list_channels(db, session_id)]


@router.get("/{session_id}/samples.csv")
def session_samples(session_id: DbId, principal: Operator, request: Request, db: SessionDep,
                    channels: str | None = Query(None, max_length=4000,
                                                 description="comma-separated channel names (stream.name or name)")
                    ) -> StreamingResponse:
    s = _get(db, session_id)
    all_ch = timeseries.list_channels(db, session_id)
    wanted = [c.strip() for c in channels.split(",") if c.strip()] if channels else None
    try:
        chosen = timeseries.resolve(all_ch, wanted) if wanted else all_ch
    except timeseries.UnknownChannel as exc:
        raise HTTPException(
            422, [{"loc": ["query", "channels"], "msg": str(exc.args[0]), "type": "value_error"}]
        ) from exc
    audit(db, request, principal.id, "samples_export", "session", session_id, patient_id=s.patient_id,
          channels=[f"{c.stream}.{c.name}" for c in chosen])
    db.commit()
    factory = request.app.state.session_factory

    def body():  # noqa: ANN202 - own DB session: the request's is closed when streaming starts
        with factory() as db2:
            yield from timeseries.csv_rows(db2, session_id, chosen)

    return StreamingResponse(body(), media_type="text/csv",
                             headers={"Content-Disposition": f'attachment; filename="session-{session_id}.csv"'})


@router.post("/{session_id}/display-token", response_model=DisplayTokenOut, status_code=201)
def display_token(session_id: DbId, principal: Operator, request: Request, db: SessionDep,
                  settings: SettingsDep) -> DisplayTokenOut:
    _get(db, session_id)
    token = new_token()
    expires = datetime.now(timezone.utc) + timedelta(seconds=settings.display_token_lifetime_s)
    db.add(DisplayToken(token_hash=token_hash(token), session_id=session_id, created_by=principal.id,
                        expires_at=expires))
    db.add(SessionEvent(session_id=session_id, kind="command", message="patient display opened",
                        user_id=principal.id, data={"expires_at": expires.isoformat()}))
    db.commit()
    return DisplayTokenOut(token=token, url=f"/display/{token}", expires_at=expires)


class AlarmAckIn(Strict):
    code: str = Field(min_length=1, max_length=64)
    t_s: float | None = Field(None, ge=0, description="session time of the alarm (s)")


@router.post("/{session_id}/alarms/ack", status_code=201)
def acknowledge_session_alarm(session_id: DbId, body: AlarmAckIn, principal: Operator,
                              db: SessionDep) -> dict[str, Any]:
    """A person acknowledges one of the session's alarms (identified by its code and session time, as the live frames
    carry them); recorded as an ``alarm_ack`` session event with who and when, so every screen sees it."""
    _get(db, session_id)
    db.add(SessionEvent(session_id=session_id, kind="alarm_ack", message=f"alarm {body.code} acknowledged",
                        user_id=principal.id, data={"code": body.code, "t_s": body.t_s}))
    db.commit()
    return {"session_id": session_id, "code": body.code, "t_s": body.t_s, "acknowledged": True}


class NoteIn(Strict):
    text: str = Field(min_length=1, max_length=200, description="what happened (\"patient stumbled\")")


@router.post("/{session_id}/notes", status_code=201, response_model=EventOut)
def add_session_note(session_id: DbId, body: NoteIn, principal: Operator, db: SessionDep,
                     manager: ManagerDep) -> EventOut:
    """A clinician's event marker while the session runs or is paused ("patient stumbled", "adjusted straps"):
    stored as a ``note`` session event at the session's current time, with who; the results plot and the report
    show it.  409 unless the session is running or paused (a marker needs the session's clock)."""
    _get(db, session_id)
    live = manager.status(session_id)
    if live is None or live["state"] not in ("running", "paused"):
        raise HTTPException(status.HTTP_409_CONFLICT, "event markers are added while the session runs or is paused")
    e = SessionEvent(session_id=session_id, kind="note", message=body.text.strip(), user_id=principal.id,
                     t_s=float(live["t_s"]), data={"marker": True})
    db.add(e)
    db.commit()
    return EventOut(id=e.id, at=e.at, t_s=e.t_s, kind=e.kind, message=e.message, user_id=e.user_id,
                    username=principal.user.username, data=e.data)


#: wall-clock time one re-analysis may take in its sandbox worker (a long aba_gait session's gait analysis)
REANALYSIS_TIMEOUT_S = 120.0


@router.post("/{session_id}/reanalyze", status_code=201, response_model=ReanalysisOut)
def reanalyze_session(session_id: DbId, principal: Operator, request: Request, db: SessionDep,
                      manager: ManagerDep, body: ReanalyzeIn | None = None) -> ReanalysisOut:
    """Compute the results of an ended session again from what it recorded (its protocol's ``compute`` on the
    stored record, in a sandbox worker), store them as a new results version (the previous ones are kept) and
    make them the current results.  409 while the session has not ended, for a session recorded before
    revision 0003, and for a protocol whose results cannot be computed from the record yet.  Who may: as for
    the lifecycle commands (a researcher only for the sessions they created)."""
    s = _get(db, session_id)
    if principal.role not in ("clinician", "admin") and s.created_by != principal.id:
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            f"a researcher may re-analyse only the sessions they created (session {session_id} "
                            f"was created by someone else)")
    live = manager.status(session_id)
    state = SessionState(live["state"] if live else s.state)
    if not state.ended:
        raise HTTPException(status.HTTP_409_CONFLICT, f"a session is re-analysed when it has ended (it is "
                                                      f"{state.value})")
    definition = manager.protocols.protocols.get(s.protocol)
    analysis_version, _ = analysis_of(definition)
    if definition is None or analysis_version is None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"protocol {s.protocol} cannot be re-analysed yet: its "
                                                      f"results are given by its run, not computed from the record")
    manager.wait(session_id, 10)  # the stop document written
    db.expire_all()
    try:
        record = load_record(db, session_id)
    except RecordUnavailable as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    current = db.get(SessionResult, session_id)
    try:
        results = sandbox_of(request).run(reanalyze, record, dict(current.data) if current else None,
                                          definition, timeout_s=REANALYSIS_TIMEOUT_S)
    except SandboxError as exc:
        raise_for(exc, ["path", "session_id"])
    version = (db.scalar(select(func.max(SessionResultVersion.version))
                         .where(SessionResultVersion.session_id == session_id)) or 0) + 1
    now = datetime.now(timezone.utc)
    reason = (body.reason if body and body.reason else None) or "re-analysis"
    db.add(SessionResultVersion(session_id=session_id, version=version, created_at=now, created_by=principal.id,
                                analysis_version=analysis_version, record_format=record.format, reason=reason,
                                data=results))
    db.merge(SessionResult(session_id=session_id, created_at=now, data=results, version=version))
    db.add(SessionEvent(session_id=session_id, at=now, t_s=None, kind="command", message="reanalysed",
                        user_id=principal.id, data={"version": version, "analysis_version": analysis_version,
                                                    "reason": reason}))
    audit(db, request, principal.id, "session_reanalysed", "session", session_id, patient_id=s.patient_id,
          version=version)
    try:
        db.commit()
    except IntegrityError:  # another re-analysis of this session stored the same version number first
        db.rollback()
        raise HTTPException(status.HTTP_409_CONFLICT, "another re-analysis of this session finished at the same "
                                                      "time; try again") from None
    return ReanalysisOut(version=version, analysis_version=analysis_version, results=results)


def _stop_written(db: SessionDep, manager: ManagerDep, session_id: int) -> None:
    """For a session that has just ended: wait until its stop document (its results) is written, as
    ``GET .../results`` does."""
    live = manager.status(session_id)
    if live is not None and SessionState(live["state"]).ended:
        manager.wait(session_id, 10)
        db.expire_all()


def _version_out(v: SessionResultVersion, current: int | None) -> ResultVersionOut:
    return ResultVersionOut(version=v.version, created_at=v.created_at, created_by=v.created_by,
                            analysis_version=v.analysis_version, record_format=v.record_format, reason=v.reason,
                            current=v.version == current)


@router.get("/{session_id}/results/versions", response_model=list[ResultVersionOut])
def result_versions(session_id: DbId, principal: Operator, db: SessionDep,
                    manager: ManagerDep) -> list[ResultVersionOut]:
    """Every results version of the session, oldest first (1: what the run gave at its end)."""
    _get(db, session_id)
    _stop_written(db, manager, session_id)
    current = db.scalar(select(SessionResult.version).where(SessionResult.session_id == session_id))
    rows = db.scalars(select(SessionResultVersion).where(SessionResultVersion.session_id == session_id)
                      .order_by(SessionResultVersion.version))
    return [_version_out(v, current) for v in rows]


@router.get("/{session_id}/results/versions/{version}", response_model=ResultVersionDetailOut)
def result_version(session_id: DbId, version: DbId, principal: Operator, request: Request,
                   db: SessionDep, manager: ManagerDep) -> ResultVersionDetailOut:
    """One results version with its results (audited as a results read)."""
    s = _get(db, session_id)
    _stop_written(db, manager, session_id)
    v = db.get(SessionResultVersion, (session_id, version))
    if v is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"session {session_id} has no results version {version}")
    current = db.scalar(select(SessionResult.version).where(SessionResult.session_id == session_id))
    audit(db, request, principal.id, "results_read", "session", session_id, patient_id=s.patient_id,
          version=version)
    db.commit()
    return ResultVersionDetailOut(**_version_out(v, current).model_dump(), results=dict(v.data))

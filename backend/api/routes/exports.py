"""Exports and imports of sessions (issue 20): C3D, BIDS (a session or a study), FHIR, the PDF report, and the
metabolic-cart import.

Who may: an admin or a clinician for any session; a researcher only for the sessions they created (403
otherwise), as for re-analysis: patient data leaves the service only for someone responsible for the session.  A
study export holds the sessions the caller may export (every ended session for a clinician or an admin, the
caller's own for a researcher), optionally of some patients or one protocol.

Every export and import is audited (``c3d_export``, ``bids_export``, ``study_bids_export``, ``fhir_export``,
``report_pdf``, ``cart_import``, with the patient and the session ids), rate limited per client like the CSV
export (the ``export`` rule of ``backend/api/load_control.py``), and the heavy ones (C3D, BIDS, PDF, the cart
file's parsing and identification) run in a sandbox worker (``backend.services.sandbox``): a timeout is a 503
with ``Retry-After``, never a stalled service.  The record is read with ``load_record`` in a worker thread.

Like the compute routes (``/design/*``, ``/gait/analyze``), the exports do not wait in the admission queue
(``backend/api/app.py`` ``_unqueued``): an export's seconds of work would hold an admission slot and starve the
ordinary requests.  They are bounded by their own slots instead (:func:`_export_slot`): as many exports at once as
the sandbox admits jobs (its workers plus its queue), one more is refused at once with 503 and ``Retry-After``,
before its record is read.  The database is read in one short worker-thread call with a session of its own,
closed before the sandbox job starts: no pooled connection is held while the sandbox works.
"""

from __future__ import annotations

import contextlib
import functools
import os
import tempfile
from datetime import datetime, timezone
from typing import Any, AsyncIterator, Literal

import anyio.to_thread
from fastapi import APIRouter, File, Form, HTTPException, Query, Request, UploadFile, status
from fastapi.responses import JSONResponse, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend import __version__
from backend.api.deps import Operator, Principal, audit
from backend.api.routes.gait import raise_for, sandbox_of
from backend.api.schemas.common import DB_ID_MAX, DbId
from backend.domain.runner.lifecycle import SessionState
from backend.domain.runner.record import RunRecord
from backend.services.exports.bids_export import bids_zip
from backend.services.exports.c3d_export import c3d_bytes
from backend.services.exports.cart_import import import_cart
from backend.services.exports.common import SessionMeta
from backend.services.exports.fhir_export import session_bundle
from backend.services.exports.pdf_report import report_pdf
from backend.services.sandbox import SandboxError
from backend.storage.models import SessionEvent, SessionResult, TrainingSession, User
from backend.storage.record_store import RecordUnavailable, load_record

router = APIRouter(tags=["exports"])

#: wall-clock time an export may take in its sandbox worker (a 12-minute gait session's BIDS text files)
EXPORT_TIMEOUT_S = 120.0
#: sessions one study export may hold (more: filter by patient or protocol)
MAX_STUDY_SESSIONS = 40
#: recorded values one study export may hold (float64: 8 bytes each in the web process and again in the worker;
#: a 12-minute aba_gait visit has 5.1 M)
MAX_STUDY_VALUES = 25_000_000
MAX_CART_BYTES = 20 * 1024 * 1024
CHUNK_BYTES = 1024 * 1024
_ERROR_TEXT = {
    403: "a researcher exporting a session someone else created",
    404: "no such session (a study export: no session matches)",
    409: "the session has not ended, or was recorded before revision 0003",
    422: "nothing of this kind to export (a C3D file of a session without markers or joint angles), or a cart file "
         "that cannot be read (the message names the file, row and field)",
    429: "too many export or import requests from this client (Retry-After)",
    503: "the export workers are busy or the export took too long (Retry-After)",
}


def _responses(media_type: str | None) -> dict[int | str, dict[str, Any]]:
    """The routes' answers for the OpenAPI document: the error answers in the app's Error schema, and the
    file's media type."""
    out: dict[int | str, dict[str, Any]] = {
        code: {"description": text, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}
        for code, text in _ERROR_TEXT.items()}
    if media_type is not None:
        schema = {"type": "object"} if media_type.endswith("json") else {"type": "string", "format": "binary"}
        out[200] = {"description": "the file", "content": {media_type: {"schema": schema}}}
    return out


def _may_export(principal: Principal, s: TrainingSession) -> None:
    if principal.role not in ("clinician", "admin") and s.created_by != principal.id:
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            f"a researcher may export only the sessions they created (session {s.id} was "
                            f"created by someone else)")


def _iso(d: datetime | None) -> str | None:
    """RFC 3339 with its offset (SQLite gives the stored UTC times back naive; FHIR needs the zone)."""
    if d is None:
        return None
    return (d if d.tzinfo is not None else d.replace(tzinfo=timezone.utc)).isoformat()


def _meta(db: Session, s: TrainingSession) -> SessionMeta:
    """The session's :class:`SessionMeta` from the database."""
    res = db.get(SessionResult, s.id)
    events = list(db.scalars(select(SessionEvent).where(SessionEvent.session_id == s.id)
                             .order_by(SessionEvent.id)))
    ids = {e.user_id for e in events if e.user_id is not None} | ({s.created_by} if s.created_by else set())
    names = {u.id: u.username for u in db.scalars(select(User).where(User.id.in_(ids)))} if ids else {}
    return SessionMeta(
        session_id=s.id, protocol=s.protocol, state=s.state, software_version=__version__,
        operator=names.get(s.created_by) if s.created_by else None, created_at=_iso(s.created_at),
        started_at=_iso(s.started_at), ended_at=_iso(s.ended_at), preset=s.preset, clock=s.clock,
        results=dict(res.data) if res is not None else {}, results_version=res.version if res is not None else None,
        usernames=names,
        log=[{"t_s": e.t_s, "kind": e.kind, "message": e.message, "user_id": e.user_id} for e in events],
    )


def _prepare(request: Request, principal: Principal, session_id: int, action: str,
             **detail: Any) -> tuple[RunRecord, SessionMeta]:
    """Authorise, read the record and the metadata, audit (in a worker thread, its own database session)."""
    with request.app.state.session_factory() as db:
        s = db.get(TrainingSession, session_id)
        if s is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no session {session_id}")
        _may_export(principal, s)
        if not SessionState(s.state).ended:
            raise HTTPException(status.HTTP_409_CONFLICT, f"session {session_id} has not ended (it is {s.state}): "
                                                          f"exports are made from the finished recording")
        try:
            record = load_record(db, session_id)
        except RecordUnavailable as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
        meta = _meta(db, s)
        audit(db, request, principal.id, action, "session", session_id, patient_id=s.patient_id, **detail)
        db.commit()
        return record, meta


async def _prepared(request: Request, principal: Principal, session_id: int, action: str,
                    **detail: Any) -> tuple[RunRecord, SessionMeta]:
    return await anyio.to_thread.run_sync(functools.partial(_prepare, request, principal, session_id, action,
                                                            **detail))


@contextlib.asynccontextmanager
async def _export_slot(request: Request) -> AsyncIterator[None]:
    """One of the app's export slots for the whole export (reading the record, then the sandbox job), or 503 with
    ``Retry-After`` at once when every slot is taken.  There are as many slots as the sandbox admits jobs
    (``workers + max_queued``): an export that could not get a worker anyway is refused before its record (40 MB
    for a 12-minute gait visit) is read.  The count lives on ``app.state`` and is only touched on the event loop,
    so it needs no lock."""
    sb = sandbox_of(request)
    limit = sb.limits.workers + sb.limits.max_queued
    state = request.app.state
    busy = getattr(state, "export_jobs", 0)
    if busy >= limit:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE,
                            f"every export slot is taken ({limit} exports at once); try again shortly",
                            headers={"Retry-After": str(sb.limits.retry_after_s)})
    state.export_jobs = busy + 1
    try:
        yield
    finally:
        state.export_jobs -= 1


async def _in_sandbox(request: Request, fn: Any, *args: Any, loc: list[str | int]) -> Any:
    try:
        return await sandbox_of(request).run_async(fn, *args, timeout_s=EXPORT_TIMEOUT_S)
    except SandboxError as exc:
        raise_for(exc, loc)


def _attachment(content: bytes, media_type: str, filename: str) -> Response:
    return Response(content, media_type=media_type,
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})


@router.get("/sessions/{session_id}/export/c3d", responses=_responses("application/octet-stream"),
            response_class=Response)
async def export_c3d(session_id: DbId, principal: Operator, request: Request,
                     events: Literal["vicon", "motion_analysis"] = Query(
                         "vicon", description="gait-event convention: Vicon/Nexus (Foot Strike/Foot Off with "
                                              "Left/Right contexts) or Motion Analysis (LHS, RHS, LTO, RTO)"),
                     ) -> Response:
    """The session as a C3D file (ezc3d): markers and joint angles as points, rope forces and commands as analog
    channels at a common rate (each held over its own period), gait events and phases as C3D events, the
    pseudonymous subject and the session's metadata (``docs/exports.md``)."""
    async with _export_slot(request):
        record, meta = await _prepared(request, principal, session_id, "c3d_export", events=events)
        content = await _in_sandbox(request, c3d_bytes, record, meta, events, loc=["path", "session_id"])
    return _attachment(content, "application/octet-stream", f"session-{session_id}.c3d")


@router.get("/sessions/{session_id}/export/bids", responses=_responses("application/zip"), response_class=Response)
async def export_bids(session_id: DbId, principal: Operator, request: Request) -> Response:
    """The session as a BIDS dataset in a zip archive (BIDS-motion, physio and beh, events, participants by
    pseudonymous code only)."""
    async with _export_slot(request):
        record, meta = await _prepared(request, principal, session_id, "bids_export")
        content = await _in_sandbox(request, bids_zip, [(record, meta)], f"RehabLoop session {session_id}",
                                    loc=["path", "session_id"])
    return _attachment(content, "application/zip", f"session-{session_id}-bids.zip")


def _prepare_study(request: Request, principal: Principal, patient_ids: list[int] | None,
                   protocol: str | None) -> list[tuple[RunRecord, SessionMeta]]:
    with request.app.state.session_factory() as db:
        stmt = select(TrainingSession).where(TrainingSession.start_doc.is_not(None)).order_by(TrainingSession.id)
        if principal.role not in ("clinician", "admin"):
            stmt = stmt.where(TrainingSession.created_by == principal.id)
        if patient_ids:
            stmt = stmt.where(TrainingSession.patient_id.in_(patient_ids))
        if protocol:
            stmt = stmt.where(TrainingSession.protocol == protocol)
        sessions = [s for s in db.scalars(stmt) if SessionState(s.state).ended]
        if not sessions:
            raise HTTPException(status.HTTP_404_NOT_FOUND, "no ended session that you may export matches")
        if len(sessions) > MAX_STUDY_SESSIONS:
            raise HTTPException(422, [{"loc": ["query", "patient_id"], "type": "value_error",
                                       "msg": f"{len(sessions)} sessions match, at most {MAX_STUDY_SESSIONS} per "
                                              f"export: choose patients (patient_id) or a protocol"}])
        out = []
        values = 0
        for s in sessions:
            try:
                record = load_record(db, s.id)
            except RecordUnavailable:
                continue
            values += sum(st.values.size for st in record.streams.values())
            if values > MAX_STUDY_VALUES:
                raise HTTPException(422, [{"loc": ["query", "patient_id"], "type": "value_error",
                                           "msg": f"the {len(sessions)} matching sessions hold more than "
                                                  f"{MAX_STUDY_VALUES // 1_000_000} M recorded values (one export "
                                                  f"is built in one worker's memory): choose patients "
                                                  f"(patient_id) or a protocol"}])
            out.append((record, _meta(db, s)))
        audit(db, request, principal.id, "study_bids_export", "session", None,
              session_ids=[m.session_id for _, m in out], patient_ids=sorted({s.patient_id for s in sessions}))
        db.commit()
        return out


@router.get("/export/bids", responses=_responses("application/zip"), response_class=Response)
async def export_study_bids(principal: Operator, request: Request,
                            patient_id: list[int] | None = Query(None, description="only these patients",
                                                                 max_length=100),
                            protocol: str | None = Query(None, max_length=32, pattern=r"^[a-z0-9_]+$"),
                            ) -> Response:
    """A study as one BIDS dataset (zip): every ended session the caller may export (clinician, admin: all;
    researcher: their own), optionally of the given patients and one protocol; at most 40 sessions and 25 M
    recorded values (422 above: filter)."""
    for pid in patient_id or []:
        if not 1 <= pid <= DB_ID_MAX:
            raise HTTPException(422, [{"loc": ["query", "patient_id"], "msg": "not a valid id",
                                       "type": "value_error"}])
    async with _export_slot(request):
        items = await anyio.to_thread.run_sync(_prepare_study, request, principal, patient_id, protocol)
        content = await _in_sandbox(request, bids_zip, items, "RehabLoop study export", loc=["query"])
    return _attachment(content, "application/zip", "rehabloop-study-bids.zip")


@router.get("/sessions/{session_id}/export/fhir", responses=_responses("application/fhir+json"))
async def export_fhir(session_id: DbId, principal: Operator, request: Request) -> JSONResponse:
    """The session's FHIR Bundle (R4B models, reads as R4): the pseudonymous Patient, the session as a
    Procedure, and Observations (VO2 LOINC 60842-2, VO2 peak per kg 94122-9, heart rate 8867-4, maximal work
    rate and gait asymmetry under the local code system of ``docs/exports.md``)."""
    async with _export_slot(request):
        record, meta = await _prepared(request, principal, session_id, "fhir_export")
        try:
            bundle = await anyio.to_thread.run_sync(session_bundle, record, meta)
        except ValueError as exc:
            raise HTTPException(422, [{"loc": ["path", "session_id"], "msg": str(exc)[:500],
                                       "type": "value_error"}]) from None
    return JSONResponse(bundle, media_type="application/fhir+json")


@router.get("/sessions/{session_id}/report.pdf", responses=_responses("application/pdf"), response_class=Response)
async def report(session_id: DbId, principal: Operator, request: Request) -> Response:
    """The session report as a PDF (WeasyPrint): the print view's content, outcome first, plots as vector
    graphics, the settings log, who ran it and the software version."""
    async with _export_slot(request):
        record, meta = await _prepared(request, principal, session_id, "report_pdf")
        content = await _in_sandbox(request, report_pdf, record, meta, loc=["path", "session_id"])
    return _attachment(content, "application/pdf", f"session-{session_id}-report.pdf")


async def _spool(file: UploadFile, suffix: str) -> str:
    fd, path = tempfile.mkstemp(prefix="rehabloop-cart-", suffix=suffix)
    size = 0
    try:
        with os.fdopen(fd, "wb") as out:
            while chunk := await file.read(CHUNK_BYTES):
                size += len(chunk)
                if size > MAX_CART_BYTES:
                    raise HTTPException(422, [{"loc": ["body", "file"], "type": "value_error",
                                               "msg": f"{file.filename}: larger than "
                                                      f"{MAX_CART_BYTES // (1024 * 1024)} MB"}])
                await anyio.to_thread.run_sync(out.write, chunk)
        if size == 0:
            raise HTTPException(422, [{"loc": ["body", "file"], "msg": f"{file.filename}: empty file",
                                       "type": "value_error"}])
    except BaseException:
        os.unlink(path)
        raise
    return path


@router.post("/sessions/{session_id}/import/cart", responses=_responses(None))
async def import_cart_file(
    session_id: DbId, principal: Operator, request: Request,
    file: UploadFile = File(..., description="breath-by-breath export: COSMED Omnia/Quark (XLSX or CSV), Cortex "
                                             "MetaSoft (CSV), Vyntus SentrySuite (CSV/TSV)"),
    vendor: Literal["cosmed", "cortex", "vyntus"] | None = Form(None, description="default: from the layout"),
    response_lag_s: float = Form(0.0, ge=0.0, le=600.0,
                                 description="VO2 response delay to subtract when only work rate against VO2 "
                                             "can align the file (s)"),
) -> dict[str, Any]:
    """A metabolic cart's breath-by-breath file for this session: read, aligned with the session's work rate by
    cross-correlation (the lag reported), and for a ``vo2_identification`` session the identification run on
    the uploaded breaths.  422 naming the file, row and field for a file that cannot be read."""
    filename = (file.filename or "upload")[:120]
    ext = os.path.splitext(filename)[1].lower()
    # spooled before taking an export slot: a slow upload holds no slot
    path = await _spool(file, ext if ext in (".csv", ".txt", ".tsv", ".xlsx") else "")
    try:
        async with _export_slot(request):
            record, _ = await _prepared(request, principal, session_id, "cart_import", filename=filename,
                                        vendor=vendor)
            result: dict[str, Any] = await _in_sandbox(request, import_cart, path, filename, record, vendor,
                                                       response_lag_s, loc=["body", "file"])
            return result
    finally:
        os.unlink(path)

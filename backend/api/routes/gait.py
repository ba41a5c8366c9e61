"""Gait analysis of an uploaded marker trial (C3D, marker CSV or OpenSim TRC): events, per-cycle indices, summary;
and the export of the detected events and indices (into the C3D, or as CSV).

The upload is spooled to a temporary file in chunks (never held whole in memory) and parsed and analysed in a
sandboxed worker process (``backend.services.sandbox``): a file that crashes the parser (ezc3d has segfaulted on a
C3D with one byte changed) costs this request a 422, not the service or a running session.
"""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any, Literal

import anyio.to_thread
from fastapi import APIRouter, File, Form, HTTPException, Request, UploadFile
from fastapi.responses import Response

from backend.api.deps import Operator, SessionDep, audit
from backend.api.schemas.common import DB_ID_MAX
from backend.domain.analysis.gait_export import export_trial
from backend.domain.analysis.marker_io import MAX_GAP_S, analyze_trial
from backend.services.sandbox import JobFailed, Sandbox, SandboxError, default_sandbox

router = APIRouter(prefix="/gait", tags=["gait"])

#: a 12-minute RehabLoop export of an A-B-A session (every stream, merged on time) is 27.8 MB (issue 18, item 12);
#: the CSV is parsed row by row into packed columns, so memory follows the marker columns, not the file
MAX_TRIAL_BYTES = 64 * 1024 * 1024
#: bytes copied from the upload to the spool file at a time
CHUNK_BYTES = 1024 * 1024
#: wall-clock time the analysis of one trial may take in its worker: a 20 MB CSV (124 000 frames) takes about 5 s
#: on a quiet 2-core machine (1.4 s parsing, 3.5 s the O(n^2) stride-period autocorrelation), but minutes on a
#: heavily loaded one (bench/bench_upload_memory.py), where such an upload is then refused 503 after this long
ANALYSIS_TIMEOUT_S = 120.0


SUFFIXES = (".c3d", ".csv", ".txt", ".tsv", ".trc")
MARKER_MAP_MAX_CHARS = 20_000


def _unprocessable(field: str, msg: str) -> HTTPException:
    return HTTPException(422, [{"loc": ["body", field], "msg": msg, "type": "value_error"}])


def sandbox_of(request: Request) -> Sandbox:
    """The app's sandbox (``app.state.sandbox``, set by tests and benches) or the process-wide one."""
    return getattr(request.app.state, "sandbox", None) or default_sandbox()


def raise_for(exc: SandboxError, loc: list[str | int]) -> None:
    """The HTTP answer of a job that gave no result (422 at ``loc``, 503 with Retry-After, or 500 for a bug)."""
    if isinstance(exc, JobFailed):
        raise RuntimeError(f"{exc.message}\n--- in the sandbox worker ---\n{exc.remote_traceback}") from None
    status, detail, headers = exc.answer(loc)
    raise HTTPException(status, detail, headers=headers or None) from None


def _marker_map(text: str | None) -> dict[str, str] | None:
    """The ``marker_map`` form field: a JSON object of strings (lab name -> standard name), or 422."""
    if text is None or not text.strip():
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _unprocessable("marker_map", f"not JSON: {exc.msg} at character {exc.pos}") from None
    if not isinstance(value, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in value.items()):
        raise _unprocessable("marker_map", 'a JSON object of strings, e.g. {"L.Heel": "LHEE"}')
    if len(value) > 200:
        raise _unprocessable("marker_map", "at most 200 entries")
    return value


def _loc(exc: SandboxError) -> list[str | int]:
    """Where a rejected trial's message belongs: a bad marker map is the ``marker_map`` field's error."""
    return ["body", "marker_map" if exc.message.startswith("marker_map:") else "file"]


async def _spool(file: UploadFile, suffix: str) -> str:
    """Copy the upload to a named temporary file in chunks; 422 when it is empty or over MAX_TRIAL_BYTES."""
    fd, path = tempfile.mkstemp(prefix="rehabloop-trial-", suffix=suffix)
    size = 0
    try:
        with os.fdopen(fd, "wb") as out:
            while chunk := await file.read(CHUNK_BYTES):
                size += len(chunk)
                if size > MAX_TRIAL_BYTES:
                    raise _unprocessable("file", f"trial larger than {MAX_TRIAL_BYTES // (1024 * 1024)} MB")
                await anyio.to_thread.run_sync(out.write, chunk)
        if size == 0:
            raise _unprocessable("file", "empty file")
    except BaseException:
        os.unlink(path)
        raise
    return path


@router.post("/analyze")
async def analyze(
    principal: Operator,
    request: Request,
    db: SessionDep,
    file: UploadFile = File(..., description="C3D file, or CSV with t_s and <MARKER>_x/_y/_z columns in mm"),
    paretic_side: Literal["left", "right"] = Form(...),
    patient_id: int | None = Form(None, ge=1, le=DB_ID_MAX),
    marker_map: str | None = Form(None, max_length=MARKER_MAP_MAX_CHARS,
                                  description='JSON object, lab marker name -> standard name, e.g. '
                                              '{"L.Heel": "LHEE", "L_FM2": "LTOE"}'),
    method: Literal["foot_speed", "zeni"] = Form("foot_speed", description="foot_speed: validated against force "
                                                 "plates (default); zeni: Zeni et al. 2008, for comparison"),
    gap_fill_limit_s: float = Form(MAX_GAP_S, ge=0.0, le=0.5, description="marker gaps up to this long are filled "
                                   "(cubic spline); longer ones stay gaps and no event is reported inside them"),
) -> dict[str, Any]:
    """Heel strikes and toe-offs from the foot markers, swing time and step length per side per cycle, and the
    asymmetry indices of NDT eqs. 12-13 with the given paretic side; events are in the file's own time base.  A
    trial with one step gives its events and the indices it supports (``trial_indices``, with n).  422 with the
    reason for a trial that cannot be analysed (unreadable, crashed the parser, missing heel markers even after the
    mapping, no step); 503 with Retry-After when every analysis worker is busy or the analysis ran past its time."""
    filename = file.filename or ""
    ext = os.path.splitext(filename)[1].lower()
    mapping = _marker_map(marker_map)
    path = await _spool(file, ext if ext in SUFFIXES else "")
    try:
        # the worker reads the spooled file: the format follows the upload's name, else the content's signature
        result = await sandbox_of(request).run_async(analyze_trial, path, paretic_side, filename=filename or None,
                                                     marker_map=mapping, method=method,
                                                     max_gap_s=gap_fill_limit_s, timeout_s=ANALYSIS_TIMEOUT_S)
    except SandboxError as exc:
        raise_for(exc, _loc(exc))
    finally:
        os.unlink(path)
    if patient_id is not None:
        audit(db, request, principal.id, "gait_trial_analyzed", "patient", patient_id, filename=file.filename)
        db.commit()
    return result


@router.post("/export")
async def export(
    principal: Operator,
    request: Request,
    db: SessionDep,
    file: UploadFile = File(..., description="the trial, as for /gait/analyze"),
    paretic_side: Literal["left", "right"] = Form(...),
    format: Literal["c3d", "csv"] = Form("c3d", description="c3d: the trial with the events and indices added; "
                                                               "csv: one row per event and per cycle"),
    marker_map: str | None = Form(None, max_length=MARKER_MAP_MAX_CHARS),
    method: Literal["foot_speed", "zeni"] = Form("foot_speed"),
    gap_fill_limit_s: float = Form(MAX_GAP_S, ge=0.0, le=0.5),
    patient_id: int | None = Form(None, ge=1, le=DB_ID_MAX),
) -> Response:
    """The detected events (Nexus ``Foot Strike``/``Foot Off`` with ``Left``/``Right``) and the per-cycle indices
    (``REHABLOOP`` parameters) written into the uploaded C3D (a CSV or TRC upload becomes a C3D), or as CSV; in the
    file's own time base.  Same errors as ``/gait/analyze``."""
    filename = file.filename or ""
    ext = os.path.splitext(filename)[1].lower()
    mapping = _marker_map(marker_map)
    path = await _spool(file, ext if ext in SUFFIXES else "")
    try:
        content, media, name = await sandbox_of(request).run_async(
            export_trial, path, paretic_side, format, filename=filename or None, marker_map=mapping, method=method,
            max_gap_s=gap_fill_limit_s, timeout_s=ANALYSIS_TIMEOUT_S)
    except SandboxError as exc:
        raise_for(exc, _loc(exc))
    finally:
        os.unlink(path)
    if patient_id is not None:
        audit(db, request, principal.id, "gait_trial_exported", "patient", patient_id, filename=file.filename,
              format=format)
        db.commit()
    return Response(content, media_type=media, headers={"Content-Disposition": f'attachment; filename="{name}"'})

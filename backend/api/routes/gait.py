"""Gait analysis of an uploaded marker trial (C3D or marker CSV): events, per-cycle indices, summary.

The upload is spooled to a temporary file in chunks (never held whole in memory) and parsed and analysed in a
sandboxed worker process (``backend.services.sandbox``): a file that crashes the parser (ezc3d has segfaulted on a
C3D with one byte changed) costs this request a 422, not the service or a running session.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any, Literal

import anyio.to_thread
from fastapi import APIRouter, File, Form, HTTPException, Request, UploadFile

from backend.api.deps import Operator, SessionDep, audit
from backend.api.schemas.common import DB_ID_MAX
from backend.domain.analysis.marker_io import analyze_trial
from backend.services.sandbox import JobFailed, Sandbox, SandboxError, default_sandbox

router = APIRouter(prefix="/gait", tags=["gait"])

MAX_TRIAL_BYTES = 20 * 1024 * 1024
#: bytes copied from the upload to the spool file at a time
CHUNK_BYTES = 1024 * 1024
#: wall-clock time the analysis of one trial may take in its worker: a 20 MB CSV (124 000 frames) takes about 5 s
#: on a quiet 2-core machine (1.4 s parsing, 3.5 s the O(n^2) stride-period autocorrelation), but minutes on a
#: heavily loaded one (bench/bench_upload_memory.py), where such an upload is then refused 503 after this long
ANALYSIS_TIMEOUT_S = 120.0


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
) -> dict[str, Any]:
    """Heel strikes and toe-offs from heel and toe markers, swing time and step length per side per cycle, and the
    asymmetry indices of NDT eqs. 12-13 with the given paretic side.  422 with the reason for a trial that cannot be
    analysed (unreadable, crashed the parser, missing heel markers, fewer than two cycles); 503 with Retry-After
    when every analysis worker is busy or the analysis ran past its time."""
    filename = file.filename or ""
    ext = os.path.splitext(filename)[1].lower()
    path = await _spool(file, ext if ext in (".c3d", ".csv", ".txt", ".tsv") else "")
    try:
        # the worker reads the spooled file: the format follows the upload's name, else the C3D signature
        result = await sandbox_of(request).run_async(analyze_trial, path, paretic_side, filename=filename or None,
                                                     timeout_s=ANALYSIS_TIMEOUT_S)
    except SandboxError as exc:
        raise_for(exc, ["body", "file"])
    finally:
        os.unlink(path)
    if patient_id is not None:
        audit(db, request, principal.id, "gait_trial_analyzed", "patient", patient_id, filename=file.filename)
        db.commit()
    return result

"""Gait analysis of an uploaded marker trial (C3D or marker CSV): events, per-cycle indices, summary."""

from __future__ import annotations

import asyncio
from typing import Any, Literal

from fastapi import APIRouter, File, Form, HTTPException, Request, UploadFile

from backend.api.deps import Operator, SessionDep, audit
from backend.domain.analysis.marker_io import analyze_trial

router = APIRouter(prefix="/gait", tags=["gait"])

MAX_TRIAL_BYTES = 20 * 1024 * 1024


def _unprocessable(field: str, msg: str) -> HTTPException:
    return HTTPException(422, [{"loc": ["body", field], "msg": msg, "type": "value_error"}])


@router.post("/analyze")
async def analyze(
    principal: Operator,
    request: Request,
    db: SessionDep,
    file: UploadFile = File(..., description="C3D file, or CSV with t_s and <MARKER>_x/_y/_z columns in mm"),
    paretic_side: Literal["left", "right"] = Form(...),
    patient_id: int | None = Form(None, ge=1),
) -> dict[str, Any]:
    """Heel strikes and toe-offs from heel and toe markers, swing time and step length per side per cycle, and the
    asymmetry indices of NDT eqs. 12-13 with the given paretic side.  422 with the reason for a trial that cannot be
    analysed (unreadable, missing heel markers, fewer than two cycles)."""
    data = await file.read(MAX_TRIAL_BYTES + 1)
    if len(data) > MAX_TRIAL_BYTES:
        raise _unprocessable("file", f"trial larger than {MAX_TRIAL_BYTES // (1024 * 1024)} MB")
    if not data:
        raise _unprocessable("file", "empty file")
    try:
        # CPU-bound analysis off the event loop
        result = await asyncio.to_thread(analyze_trial, data, paretic_side, filename=file.filename)
    except ValueError as exc:
        raise _unprocessable("file", str(exc)) from None
    if patient_id is not None:
        audit(db, request, principal.id, "gait_trial_analyzed", "patient", patient_id, filename=file.filename)
        db.commit()
    return result

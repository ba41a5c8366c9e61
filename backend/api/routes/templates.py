"""Session templates per patient (issue 18, found 13): a clinician saves a protocol's form settings under a name for
one patient and applies them later from the new-session page.

Storage without a schema change: a template is the newest ``template_save`` audit entry for (patient, protocol,
name) not followed by a ``template_delete``.  The audit log is append-only, so every save and delete is audited by
construction and an older version of a template stays readable there; the patient record's ``models`` column is
not used, because it holds identified models that the protocols read and the patient page lists.

``GET /patients/{id}/templates`` (any operator; audited as ``template_list``), ``POST`` (clinician or admin: a name
of letters, digits, spaces, ``-``, ``_``, ``.``; a known protocol; params that the protocol's params model accepts,
field-level 422s under ``body.params``), ``DELETE ?protocol=&name=`` (clinician or admin; 404 if there is none).
The stored params are the ones given (not the model's dump), so a later change of a default still applies to
every field the clinician left alone.
"""

from __future__ import annotations

import re
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request, Response, status
from pydantic import BaseModel, Field, field_validator
from sqlalchemy import select

from backend.api.deps import Clinical, ManagerDep, Operator, SessionDep, audit
from backend.api.routes.patients import get_patient_or_404
from backend.api.schemas.common import DbId, Strict, UtcDateTime
from backend.storage.models import AuditEntry, User

router = APIRouter(prefix="/patients", tags=["patients"])

SAVE, DELETE = "template_save", "template_delete"
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9 ._-]{0,47}")
NAME_RULE = "1 to 48 letters, digits, spaces, '-', '_' or '.', starting with a letter or digit"


class TemplateIn(Strict):
    name: str = Field(description=f"the template's name: {NAME_RULE}")
    protocol: str = Field(min_length=1, max_length=64, description="a protocol id (GET /protocols)")
    params: dict[str, Any] = Field(default_factory=dict, description="the protocol's parameters (its params model)")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        """A plain-words message instead of the regex (issue 18, found 13: no regex shown to a clinician)."""
        if not NAME_RE.fullmatch(v):
            raise ValueError(f"use {NAME_RULE}")
        return v


class TemplateOut(BaseModel):
    name: str
    protocol: str
    params: dict[str, Any]
    saved_at: UtcDateTime
    saved_by: str | None


def current_templates(db: SessionDep, patient_id: int) -> list[TemplateOut]:
    """The patient's templates now: the audit log replayed in order (save sets, delete removes), sorted by
    protocol and name."""
    rows = db.execute(
        select(AuditEntry, User.username).outerjoin(User, User.id == AuditEntry.user_id)
        .where(AuditEntry.target_type == "patient", AuditEntry.target_id == patient_id,
               AuditEntry.action.in_((SAVE, DELETE)))
        .order_by(AuditEntry.id)).all()
    out: dict[tuple[str, str], TemplateOut] = {}
    for entry, username in rows:
        d = entry.detail or {}
        key = (str(d.get("protocol")), str(d.get("name")))
        if entry.action == DELETE:
            out.pop(key, None)
        else:
            out[key] = TemplateOut(name=key[1], protocol=key[0], params=dict(d.get("params") or {}),
                                   saved_at=entry.at, saved_by=username)
    return [out[k] for k in sorted(out)]


def _known(manager: ManagerDep, protocol: str, loc: str) -> None:
    if protocol not in manager.protocols.protocols:
        raise HTTPException(422, [{"loc": [loc, "protocol"], "msg": f"unknown protocol {protocol!r}",
                                   "type": "value_error"}])


@router.get("/{patient_id}/templates", response_model=list[TemplateOut])
def list_templates(patient_id: DbId, principal: Operator, request: Request, db: SessionDep, manager: ManagerDep,
                   protocol: str | None = Query(None, min_length=1, max_length=64,
                                                description="only this protocol's templates")) -> list[TemplateOut]:
    get_patient_or_404(db, patient_id)
    if protocol is not None:
        _known(manager, protocol, "query")
    rows = [t for t in current_templates(db, patient_id) if protocol is None or t.protocol == protocol]
    audit(db, request, principal.id, "template_list", "patient", patient_id, protocol=protocol, count=len(rows))
    db.commit()
    return rows


@router.post("/{patient_id}/templates", response_model=TemplateOut, status_code=201)
def save_template(patient_id: DbId, body: TemplateIn, principal: Clinical, request: Request, db: SessionDep,
                  manager: ManagerDep) -> TemplateOut:
    """Save (or replace) the template ``name`` of ``protocol`` for this patient."""
    get_patient_or_404(db, patient_id)
    _known(manager, body.protocol, "body")
    manager.protocols.protocols[body.protocol].parse_params(body.params)  # ValidationError -> 422 body.params.*
    audit(db, request, principal.id, SAVE, "patient", patient_id, name=body.name, protocol=body.protocol,
          params=body.params)
    db.commit()
    return next(t for t in current_templates(db, patient_id) if (t.protocol, t.name) == (body.protocol, body.name))


@router.delete("/{patient_id}/templates", status_code=204, response_class=Response)
def delete_template(patient_id: DbId, principal: Clinical, request: Request, db: SessionDep, manager: ManagerDep,
                    protocol: str = Query(min_length=1, max_length=64), name: str = Query(min_length=1,
                                                                                        max_length=48)) -> Response:
    get_patient_or_404(db, patient_id)
    _known(manager, protocol, "query")
    if not any((t.protocol, t.name) == (protocol, name) for t in current_templates(db, patient_id)):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no template {name!r} of {protocol} for patient {patient_id}")
    audit(db, request, principal.id, DELETE, "patient", patient_id, name=name, protocol=protocol)
    db.commit()
    return Response(status_code=204)


"""Patients.  Every read and write of a patient record is audited.

``?q=`` searches the patient code for the literal text: LIKE wildcards (``%``, ``_``) and the escape character
are escaped, so ``q=%`` finds codes containing ``%`` (none: codes are ``[A-Za-z0-9_-]``), not every
patient."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query, Request, status
from sqlalchemy import select

from backend.api.deps import Clinical, Operator, SessionDep, audit
from backend.api.schemas.common import DbId
from backend.api.schemas.patients import PatientIn, PatientOut, PatientPatch
from backend.storage.models import Patient

router = APIRouter(prefix="/patients", tags=["patients"])


def _out(p: Patient) -> PatientOut:
    return PatientOut.model_validate(p, from_attributes=True)


def like_literal(text: str, escape: str = "\\") -> str:
    """``text`` with LIKE's wildcards and the escape character escaped (use with ``escape=escape``)."""
    return text.replace(escape, escape * 2).replace("%", escape + "%").replace("_", escape + "_")


def get_patient_or_404(db: SessionDep, patient_id: int) -> Patient:
    p = db.get(Patient, patient_id)
    if p is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no patient {patient_id}")
    return p


@router.get("", response_model=list[PatientOut])
def list_patients(
    principal: Operator, request: Request, db: SessionDep,
    q: str | None = Query(None, max_length=32, description="search in the patient code"),
) -> list[PatientOut]:
    stmt = select(Patient).order_by(Patient.code)
    if q:
        stmt = stmt.where(Patient.code.ilike(f"%{like_literal(q)}%", escape="\\"))
    rows = [_out(p) for p in db.scalars(stmt)]
    audit(db, request, principal.id, "patient_list", "patient", None, q=q, count=len(rows))
    db.commit()
    return rows


@router.post("", response_model=PatientOut, status_code=201)
def create_patient(body: PatientIn, principal: Clinical, request: Request, db: SessionDep) -> PatientOut:
    if db.scalar(select(Patient).where(Patient.code == body.code)) is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"a patient with code {body.code} exists")
    p = Patient(**body.model_dump())
    db.add(p)
    db.flush()
    audit(db, request, principal.id, "patient_create", "patient", p.id, fields=sorted(body.model_fields_set))
    db.commit()
    return _out(p)


@router.get("/{patient_id}", response_model=PatientOut)
def read_patient(patient_id: DbId, principal: Operator, request: Request, db: SessionDep) -> PatientOut:
    p = get_patient_or_404(db, patient_id)
    audit(db, request, principal.id, "patient_read", "patient", p.id)
    db.commit()
    return _out(p)


@router.patch("/{patient_id}", response_model=PatientOut)
def update_patient(patient_id: DbId, body: PatientPatch, principal: Clinical, request: Request,
                   db: SessionDep) -> PatientOut:
    p = get_patient_or_404(db, patient_id)
    changes = body.model_dump(exclude_unset=True)
    if "code" in changes and changes["code"] is None:
        raise HTTPException(422, [{"loc": ["body", "code"], "msg": "code cannot be empty", "type": "value_error"}])
    if changes.get("code") and changes["code"] != p.code and db.scalar(
            select(Patient).where(Patient.code == changes["code"])) is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"a patient with code {changes['code']} exists")
    before = {k: getattr(p, k) for k in changes}
    for k, v in changes.items():
        setattr(p, k, v if v is not None or k != "notes" else "")
    audit(db, request, principal.id, "patient_update", "patient", p.id,
          changes={k: {"from": before[k], "to": changes[k]} for k in changes})
    db.commit()
    return _out(p)

"""Patients: create, list/search, read, patch, validation, roles, audit."""

from __future__ import annotations

from sqlalchemy import select

from backend.storage.models import AuditEntry


def test_create_read_update_and_audit(client, login, app) -> None:  # noqa: ANN001
    h = login("clinician")
    r = client.post("/api/v1/patients", json={"code": "NDT-01", "paretic_side": "right", "body_mass_kg": 64.5,
                                              "max_work_rate_w": 35, "vo2_peak_ml_min": 1800,
                                              "body_weight_support_pct": 30, "notes": "first visit"}, headers=h)
    assert r.status_code == 201, r.text
    p = r.json()
    assert p["paretic_side"] == "right" and p["body_mass_kg"] == 64.5 and p["models"] == {}
    assert client.get(f"/api/v1/patients/{p['id']}", headers=login("researcher")).json()["code"] == "NDT-01"
    r = client.patch(f"/api/v1/patients/{p['id']}", json={"max_work_rate_w": 41.0, "paretic_side": None}, headers=h)
    assert r.status_code == 200 and r.json()["max_work_rate_w"] == 41.0 and r.json()["paretic_side"] is None
    assert client.get("/api/v1/patients?q=ndt", headers=h).json()[0]["id"] == p["id"]
    assert client.get("/api/v1/patients?q=zzz", headers=h).json() == []
    with app.state.session_factory() as db:
        actions = [a.action for a in db.scalars(select(AuditEntry).where(AuditEntry.target_type == "patient"))]
    assert actions == ["patient_create", "patient_read", "patient_update", "patient_list", "patient_list"]


def test_patient_validation_field_level(client, login) -> None:  # noqa: ANN001
    h = login("clinician")
    r = client.post("/api/v1/patients", json={"code": "has space", "paretic_side": "both", "body_mass_kg": 5,
                                              "rope_force_limit_lb": 60, "unknown": 1}, headers=h)
    assert r.status_code == 422
    locs = {tuple(e["loc"]) for e in r.json()["detail"]}
    assert locs == {("body", "code"), ("body", "paretic_side"), ("body", "body_mass_kg"),
                    ("body", "rope_force_limit_lb"), ("body", "unknown")}
    assert client.post("/api/v1/patients", json={"code": "A"}, headers=h).status_code == 201
    assert client.post("/api/v1/patients", json={"code": "A"}, headers=h).status_code == 409
    assert client.patch("/api/v1/patients/999", json={"notes": "x"}, headers=h).status_code == 404
    assert client.get("/api/v1/patients/999", headers=h).status_code == 404


def test_patient_roles(client, login) -> None:  # noqa: ANN001
    assert client.post("/api/v1/patients", json={"code": "R1"}, headers=login("researcher")).status_code == 403
    pid = client.post("/api/v1/patients", json={"code": "R1"}, headers=login("admin")).json()["id"]
    assert client.patch(f"/api/v1/patients/{pid}", json={"notes": "x"}, headers=login("researcher")).status_code == 403
    assert client.get("/api/v1/patients", headers=login("researcher")).status_code == 200

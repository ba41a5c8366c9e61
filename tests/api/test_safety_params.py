"""Safety parameters are clinician-only: every field marked ``SAFETY`` in every protocol's params model,
against every role.  Parametrised from the models themselves, so a new safety field is covered without editing
this file."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import BaseModel, ValidationError

from backend.domain.protocols.base import safety_fields
from backend.domain.protocols.registry import default_registry

REGISTRY = default_registry()


@pytest.fixture(scope="module")
def shared(tmp_path_factory):  # noqa: ANN001, ANN201
    """One app, three logins and a patient for the whole module (the parametrised cases only POST)."""
    from fastapi.testclient import TestClient

    from backend.api.app import create_app
    from backend.core.database import make_engine, make_session_factory
    from backend.core.security import hash_password
    from backend.core.settings import Settings
    from backend.storage.migrate import upgrade_to_head
    from backend.storage.models import User
    from tests.conftest import PASSWORDS

    tmp = tmp_path_factory.mktemp("safety")
    url = f"sqlite:///{tmp / 'test.db'}"
    upgrade_to_head(url)
    engine = make_engine(url)
    with make_session_factory(engine)() as db:
        for role, pw in PASSWORDS.items():
            db.add(User(username=role, password_hash=hash_password(pw), role=role))
        db.commit()
    engine.dispose()
    kwargs: dict[str, Any] = {"database_url": url, "var_dir": tmp / "var", "secret_key": "t",
                              "viser_enabled": False}
    if "rate_limit_session_create" in Settings.model_fields:
        kwargs["rate_limit_session_create"] = "100000/minute"
    with TestClient(create_app(Settings(**kwargs))) as c:
        headers = {}
        for role, pw in PASSWORDS.items():
            r = c.post("/api/v1/auth/login", json={"username": role, "password": pw})
            headers[role] = {"Authorization": f"Bearer {r.json()['access_token']}"}
        c.cookies.clear()
        r = c.post("/api/v1/patients", json={"code": "P001", "body_mass_kg": 70, "max_work_rate_w": 40},
                   headers=headers["clinician"])
        assert r.status_code == 201, r.text
        yield c, headers, r.json()["id"]
CASES = [(d.id, name) for d in REGISTRY.all() for name in safety_fields(d.Params)]


def _candidates(prop: dict[str, Any], default: Any) -> list[Any]:
    """Values a JSON Schema property admits other than its default (numbers inside the bounds, a text)."""
    branches = prop.get("anyOf", [prop])
    out: list[Any] = []
    for b in branches:
        t = b.get("type")
        if t in ("number", "integer"):
            lo = b.get("minimum", b.get("exclusiveMinimum", 0.0))
            hi = b.get("maximum", b.get("exclusiveMaximum", lo + 100.0))
            for f in (0.5, 0.25, 0.75, 0.9, 0.1):
                v = lo + f * (hi - lo)
                out.append(int(v) if t == "integer" else round(v, 6))
        elif t == "string":
            out.append("supervised by the study physician")
        elif t == "boolean":
            out.append(not default)
    return [v for v in out if v != default]


def non_default_value(model: type[BaseModel], name: str) -> Any:
    prop = model.model_json_schema()["properties"][name]
    default = model.model_fields[name].get_default(call_default_factory=True, validated_data={})
    for v in _candidates(prop, default):
        try:
            parsed = model.model_validate({name: v})
        except ValidationError:
            continue
        if getattr(parsed, name) != default:
            return v
    raise AssertionError(f"no valid non-default value found for {model.__name__}.{name}: extend _candidates")


def test_every_protocol_with_actuators_has_safety_fields() -> None:
    ids = {pid for pid, _ in CASES}
    assert {"aba_gait", "set", "iet", "max_effort", "vo2_identification", "vo2_control"} <= ids
    assert {"min_vector_margin", "vector_margin_override_reason", "max_target_fraction"} <= set(
        safety_fields(REGISTRY.get("vo2_control").Params))
    assert {"force_limit_lb", "over_limit_margin_lb"} <= set(safety_fields(REGISTRY.get("aba_gait").Params))


@pytest.mark.parametrize(("protocol", "field"), CASES, ids=[f"{p}.{f}" for p, f in CASES])
@pytest.mark.parametrize("role", ["researcher", "clinician", "admin"])
def test_safety_field_by_role(shared, role, protocol, field) -> None:  # noqa: ANN001
    """A researcher setting a safety field to a non-default value gets 403 naming it; a clinician or an admin
    is not refused for it (the session may still be refused for other reasons: 422)."""
    client, headers, patient_id = shared
    value = non_default_value(REGISTRY.get(protocol).Params, field)
    r = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": protocol, "clock": "fast",
                                              "params": {field: value}}, headers=headers[role])
    if role == "researcher":
        assert r.status_code == 403, r.text
        assert field in r.json()["detail"]
    else:
        assert r.status_code in (201, 422), r.text


@pytest.mark.parametrize(("protocol", "field"), CASES, ids=[f"{p}.{f}" for p, f in CASES])
def test_researcher_may_send_the_default(shared, protocol, field) -> None:  # noqa: ANN001
    """Sending a safety field at its default is no override: not refused for it."""
    client, headers, patient_id = shared
    default = REGISTRY.get(protocol).Params.model_fields[field].get_default(call_default_factory=True,
                                                                            validated_data={})
    r = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": protocol, "clock": "fast",
                                              "params": {field: default}}, headers=headers["researcher"])
    assert r.status_code != 403, r.text


def test_researcher_cannot_lower_the_vector_margin(client, login) -> None:  # noqa: ANN001
    """The finding: a researcher armed vo2_control at vector margin 0.452 (min margin 0, no override)."""
    from tests.api.test_protocol_runs import LOW_MARGIN_MODEL, new_patient

    hc, hr = login("clinician"), login("researcher")
    pid = new_patient(client, hc, "VO2-M", body_mass_kg=72, max_work_rate_w=98)
    body = {"patient_id": pid, "protocol": "vo2_control", "clock": "fast", "preset": "vo2_sa",
            "params": {"design_model": "custom", "custom_model": LOW_MARGIN_MODEL, "min_vector_margin": 0}}
    r = client.post("/api/v1/sessions", json=body, headers=hr)
    assert r.status_code == 403 and "min_vector_margin" in r.json()["detail"]
    assert client.post("/api/v1/sessions", json=body, headers=hc).status_code == 201


def test_invalid_params_are_422_before_the_role_check(client, login, patient_id) -> None:  # noqa: ANN001
    r = client.post("/api/v1/sessions", json={"patient_id": patient_id, "protocol": "vo2_control",
                                              "params": {"min_vector_margin": -1}},
                    headers=login("researcher"))
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "params", "min_vector_margin"]

"""The OpenAPI document agrees with the API: security schemes, the error answers of each route, CSV as
text/csv, time-zoned timestamps, safety marks in the protocols' parameter schemas."""

from __future__ import annotations


def _doc(client):  # noqa: ANN001, ANN202
    r = client.get("/api/v1/openapi.json")
    assert r.status_code == 200
    return r.json()


def test_security_schemes_and_requirements(client) -> None:  # noqa: ANN001
    doc = _doc(client)
    schemes = doc["components"]["securitySchemes"]
    assert schemes["bearerAuth"] == {**schemes["bearerAuth"], "type": "http", "scheme": "bearer"}
    assert schemes["cookieAuth"]["in"] == "cookie" and schemes["cookieAuth"]["name"] == "rehabloop_session"
    paths = doc["paths"]
    assert paths["/api/v1/sessions"]["post"]["security"] == [{"bearerAuth": []}, {"cookieAuth": []}]
    assert "security" in paths["/api/v1/estop"]["post"]
    assert "security" not in paths["/api/v1/auth/login"]["post"]
    assert "security" not in paths["/api/v1/health"]["get"]


def test_error_answers_documented_by_dependencies(client) -> None:  # noqa: ANN001
    paths = _doc(client)["paths"]
    codes = lambda path, method: set(paths[path][method]["responses"])  # noqa: E731
    start = codes("/api/v1/sessions/{session_id}/start", "post")
    assert {"401", "403", "404", "409", "413", "422", "503"} <= start
    assert {"401", "403", "404", "422"} <= codes("/api/v1/patients/{patient_id}", "get")
    assert {"409"} <= codes("/api/v1/sessions/{session_id}/results", "get")
    assert {"401", "429", "422"} <= codes("/api/v1/auth/login", "post")
    assert "404" not in codes("/api/v1/sessions", "get")
    for path, item in paths.items():
        for method, op in item.items():
            assert "503" in op["responses"], (method, path)
            for code, resp in op["responses"].items():
                if code.startswith(("4", "5")):
                    schema = resp["content"]["application/json"]["schema"]
                    assert schema == {"$ref": "#/components/schemas/Error"}


def test_csv_documented_as_text_csv(client) -> None:  # noqa: ANN001
    ok = _doc(client)["paths"]["/api/v1/sessions/{session_id}/samples.csv"]["get"]["responses"]["200"]
    assert list(ok["content"]) == ["text/csv"]


def test_ids_bounded_and_timestamps_date_time(client) -> None:  # noqa: ANN001
    doc = _doc(client)
    param = next(p for p in doc["paths"]["/api/v1/sessions/{session_id}"]["get"]["parameters"]
                 if p["name"] == "session_id")
    assert param["schema"]["maximum"] == 2**63 - 1 and param["schema"]["minimum"] == 1
    out = doc["components"]["schemas"]["SessionOut"]["properties"]["created_at"]
    assert out["format"] == "date-time"


def test_protocol_schemas_mark_safety_fields(client, login) -> None:  # noqa: ANN001
    protos = {p["id"]: p for p in client.get("/api/v1/protocols", headers=login("researcher")).json()}
    props = protos["vo2_control"]["params_schema"]["properties"]
    assert props["min_vector_margin"]["safety"] is True and "safety" not in props["am_damping"]

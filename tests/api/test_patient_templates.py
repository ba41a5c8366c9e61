"""Issue 18, found 13: session templates per patient: a clinician saves a protocol's form settings under a name,
lists them (a researcher may read), replaces and deletes them; every write is an audit entry; bad input gets
field-level 422s (the name rule in words, not a regex)."""

from __future__ import annotations

URL = "/api/v1/patients/{}/templates"


def test_save_list_replace_delete_and_audit(client, login, patient_id) -> None:  # noqa: ANN001
    clin, res, admin = login("clinician"), login("researcher"), login("admin")
    url = URL.format(patient_id)
    assert client.get(url, headers=res).json() == []
    body = {"name": "Short check", "protocol": "device_check", "params": {"duration_s": 20}}
    r = client.post(url, json=body, headers=clin)
    assert r.status_code == 201, r.text
    assert r.json()["params"] == {"duration_s": 20} and r.json()["saved_by"] == "clinician"
    assert r.json()["saved_at"].endswith("Z")
    client.post(url, json={**body, "params": {"duration_s": 30}}, headers=admin)  # same name: replaced
    client.post(url, json={**body, "name": "Long check", "params": {"duration_s": 300}}, headers=clin)
    listed = client.get(url, headers=res).json()
    assert [(t["name"], t["params"]["duration_s"], t["saved_by"]) for t in listed] == [
        ("Long check", 300, "clinician"), ("Short check", 30, "admin")]
    assert client.get(url, params={"protocol": "device_check"}, headers=res).json() == listed
    # a researcher reads but does not write
    assert client.post(url, json=body, headers=res).status_code == 403
    assert client.delete(url, params={"protocol": "device_check", "name": "Long check"},
                         headers=res).status_code == 403
    r = client.delete(url, params={"protocol": "device_check", "name": "Long check"}, headers=clin)
    assert r.status_code == 204, r.text
    assert [t["name"] for t in client.get(url, headers=clin).json()] == ["Short check"]
    assert client.delete(url, params={"protocol": "device_check", "name": "Long check"},
                         headers=clin).status_code == 404
    # another patient's list is its own
    other = client.post("/api/v1/patients", json={"code": "P002"}, headers=clin).json()["id"]
    assert client.get(URL.format(other), headers=clin).json() == []
    page = client.get("/api/v1/audit", params={"target_type": "patient", "target_id": patient_id}, headers=admin)
    actions = [e["action"] for e in page.json()["entries"] if e["action"].startswith("template_")]
    assert actions.count("template_save") == 3 and actions.count("template_delete") == 1
    assert "template_list" in actions


def test_field_level_422s_and_404(client, login, patient_id) -> None:  # noqa: ANN001
    clin = login("clinician")
    url = URL.format(patient_id)

    def errors(body: dict) -> list[tuple[tuple, str]]:
        r = client.post(url, json=body, headers=clin)
        assert r.status_code == 422, r.text
        return [(tuple(e["loc"]), e["msg"]) for e in r.json()["detail"]]

    ok = {"name": "A", "protocol": "device_check", "params": {}}
    (loc, msg), = errors({**ok, "name": "<b>x</b>"})
    assert loc == ("body", "name") and "letters, digits" in msg and "[" not in msg  # words, not a regex
    assert errors({**ok, "name": ""})[0][0] == ("body", "name")
    assert errors({**ok, "name": "x" * 49})[0][0] == ("body", "name")
    assert errors({**ok, "protocol": "nope"}) == [(("body", "protocol"), "unknown protocol 'nope'")]
    assert errors({**ok, "params": {"duration_s": 0.1}})[0][0] == ("body", "params", "duration_s")
    assert errors({**ok, "params": {"no_such_field": 1}})[0][0] == ("body", "params", "no_such_field")
    assert client.get(url, params={"protocol": "nope"}, headers=clin).status_code == 422
    assert client.get(URL.format(99999), headers=clin).status_code == 404
    assert client.post(URL.format(99999), json=ok, headers=clin).status_code == 404
    assert client.get(url, headers=clin).json() == []  # nothing was stored

"""The work-rate and VO2 protocols through the API with clock "fast": create, start, wait, results per
contract,
the patient record they update, the arming rule as a 422 and the clinician-only override as a 403."""

from __future__ import annotations

import time

import pytest

LOW_MARGIN_MODEL = {"A": [1.0, -1.367674, 0.380057], "B": [-0.539624], "k": 4}  # vector margin 0.45


def wait_state(client, h, sid, states, timeout=60.0):  # noqa: ANN001, ANN201
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = client.get(f"/api/v1/sessions/{sid}", headers=h).json()
        if body["state"] in states:
            return body
        time.sleep(0.05)
    raise AssertionError(f"session {sid} never reached {states}: {body}")


def new_patient(client, h, code, **fields):  # noqa: ANN001, ANN003, ANN201
    r = client.post("/api/v1/patients", json={"code": code, **fields}, headers=h)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def run_session(client, h, pid, protocol, preset, params, seed=1):  # noqa: ANN001, ANN201
    r = client.post(
        "/api/v1/sessions",
        json={
            "patient_id": pid,
            "protocol": protocol,
            "params": params,
            "clock": "fast",
            "preset": preset,
            "seed": seed,
        },
        headers=h,
    )
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code == 200
    done = wait_state(client, h, sid, {"completed", "faulted", "aborted"})
    assert done["state"] == "completed", done
    res = client.get(f"/api/v1/sessions/{sid}/results", headers=h)
    assert res.status_code == 200
    return sid, res.json()


def test_max_effort_then_set_through_the_api(client, login) -> None:  # noqa: ANN001
    h = login("clinician")
    pid = new_patient(client, h, "LOKO-1", body_mass_kg=102)
    protos = {p["id"]: p for p in client.get("/api/v1/protocols", headers=h).json()}
    assert {"max_effort", "set", "iet", "vo2_identification", "vo2_control"} <= set(protos)
    assert [p["name"] for p in protos["set"]["phases"]] == ["rest", "passive", "active", "final"]
    # no maximal work rate yet: set is refused at creation with the reason, as a parameter error
    n_before = len(client.get(f"/api/v1/sessions?patient_id={pid}", headers=h).json())
    r = client.post(
        "/api/v1/sessions",
        json={"patient_id": pid, "protocol": "set", "clock": "fast", "preset": "lokomat_s1"},
        headers=h,
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "params", "max_work_rate_w"]
    assert len(client.get(f"/api/v1/sessions?patient_id={pid}", headers=h).json()) == n_before  # nothing stored
    # familiarisation: max_effort stores the maximum on the patient
    _, me = run_session(
        client,
        h,
        pid,
        "max_effort",
        "lokomat_s1",
        {"rest_s": 5, "passive_s": 60, "bouts": 2, "bout_s": 8, "bout_settle_s": 3, "recovery_s": 15},
    )
    assert 20.0 < me["max_work_rate_w"] < 35.0
    patient = client.get(f"/api/v1/patients/{pid}", headers=h).json()
    assert patient["max_work_rate_w"] == pytest.approx(me["max_work_rate_w"])
    # the SET uses it: 40 % of it
    sid, res = run_session(
        client,
        h,
        pid,
        "set",
        "lokomat_s1",
        {"rest_s": 5, "passive_s": 60, "active_s": 60, "final_passive_s": 20, "tracking_settle_s": 20},
        seed=2,
    )
    assert res["protocol"] == "set" and res["max_work_rate_w"] == pytest.approx(
        me["max_work_rate_w"], abs=0.01
    )
    assert set(res["passive_model"]) >= {"type", "order", "fit_pct"}
    assert set(res["tracking"]) >= {"rmse_w", "within_10pct_fraction"}
    assert res["target_w"] == pytest.approx(0.4 * me["max_work_rate_w"], abs=0.01)
    # Table 4.2 row against the max_effort session's model stored on the patient
    assert [row["own"] for row in res["cross_validation"]["rows"]] == [True, False]
    assert "secondary_passive" in res and "simulator_truth" in res
    chans = {c["name"] for c in client.get(f"/api/v1/sessions/{sid}/channels", headers=h).json()}
    assert {"estimate_w", "corrected_w", "displayed_w", "target_work_rate_w", "left_hip_force_n"} <= chans


def test_vo2_identification_then_control_through_the_api(client, login) -> None:  # noqa: ANN001
    h = login("clinician")
    pid = new_patient(client, h, "VO2-1", body_mass_kg=72, max_work_rate_w=98, vo2_peak_ml_min=3456)
    _, ident = run_session(
        client,
        h,
        pid,
        "vo2_identification",
        "vo2_sa",
        {
            "rest_s": 20,
            "passive_s": 60,
            "prbs_s": 420,
            "discard_s": 20,
            "settle_s": 10,
            "passive_vo2_window_s": 40,
        },
    )
    assert {"models", "selected"} <= set(ident)
    assert (
        all({"na", "nb1", "k", "fit_pct"} <= set(m) for m in ident["models"]) and len(ident["models"]) == 16
    )
    assert {"A", "B", "k"} <= set(ident["selected"])
    patient = client.get(f"/api/v1/patients/{pid}", headers=h).json()
    assert "vo2_model" in patient["models"] and "passive_force_model" in patient["models"]
    _, ctl = run_session(
        client,
        h,
        pid,
        "vo2_control",
        "vo2_sa",
        {
            "rest_s": 20,
            "passive_s": 60,
            "armed_s": 40,
            "active_s": 120,
            "square_period_s": 120,
            "settle_s": 10,
            "passive_vo2_window_s": 40,
        },
        seed=2,
    )
    assert {"R", "S", "T"} <= set(ctl["controller"]) and isinstance(ctl["vector_margin"], float)
    assert {"rmse_ml_min", "rmse_vs_ideal_ml_min"} <= set(ctl["tracking"])
    assert ctl["tracking"]["rmse_ml_min"] is not None
    # the stored model was used when usable, else eq. 5.2 with the reason
    if ident["selected"]["fit_pct"] >= 10.0:
        assert ctl["design_model"]["source"].startswith("patient record")
    else:
        assert ctl["design_notes"] and ctl["design_model"]["source"].startswith("thesis eq. 5.2")
    assert ctl["cross_subject_check"][0]["model"] == "design model"


def test_arming_rule_422_and_clinician_only_override_403(client, login) -> None:  # noqa: ANN001
    hc, hr = login("clinician"), login("researcher")
    pid = new_patient(client, hc, "VO2-2", body_mass_kg=72, max_work_rate_w=98)
    body = {
        "patient_id": pid,
        "protocol": "vo2_control",
        "clock": "fast",
        "preset": "vo2_sa",
        "params": {"design_model": "custom", "custom_model": LOW_MARGIN_MODEL},
    }
    # refused at creation (the arming rule is checked before anything is stored)
    r = client.post("/api/v1/sessions", json=body, headers=hr)
    assert r.status_code == 422
    err = r.json()["detail"][0]
    assert (
        err["loc"] == ["body", "params", "vector_margin_override_reason"]
        and "vector margin 0.45" in err["msg"]
    )
    # the override: refused to a researcher, accepted (and audited) for a clinician
    over = {**body, "params": {**body["params"], "vector_margin_override_reason": "supervised, HR monitored"}}
    r = client.post("/api/v1/sessions", json=over, headers=hr)
    assert r.status_code == 403 and "clinician" in r.json()["detail"]
    r = client.post("/api/v1/sessions", json=over, headers=hc)
    assert r.status_code == 201
    sid = r.json()["id"]
    assert client.post(f"/api/v1/sessions/{sid}/start", headers=hc).status_code == 200
    assert client.post(f"/api/v1/sessions/{sid}/abort", headers=hc).status_code in (200, 409)
    wait_state(client, hc, sid, {"aborted", "completed"})
    events = client.get(f"/api/v1/sessions/{sid}/events", headers=hc).json()
    created = events[0]
    assert created["message"] == "created" and created["username"] == "clinician"
    assert created["data"]["params"]["vector_margin_override_reason"] == "supervised, HR monitored"

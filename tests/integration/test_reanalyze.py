"""Results as a pure function of the record (issue 12): the record read back from the database is the record
``compute`` had when the session ended, and re-analysing a stored session reproduces its results exactly.

- ``load_record`` against the runner's own record of a simulated ``device_check`` stored by the real recorder:
  every field, samples bit for bit (missing samples, NaN, where they were);
- every protocol whose ``compute`` is implemented: a short simulated session through the API, then
  ``POST /sessions/{id}/reanalyze``: version 2's results equal version 1's (JSON equality), version 1 is kept.
  Protocols that still give their results from their run are skipped, saying so.
"""

from __future__ import annotations

import os
import time
from typing import Any, Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text, update

from backend.core.database import make_engine, make_session_factory
from backend.core.settings import Settings
from backend.domain.devices.registry import StationRegistry
from backend.domain.protocols.base import ProtocolDefinition
from backend.domain.protocols.device_check import DeviceCheck
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.record import RunRecord
from backend.services.reanalysis import reanalyze
from backend.services.sandbox import Sandbox, SandboxLimits
from backend.services.session_manager import SessionManager
from backend.storage.migrate import upgrade_to_head
from backend.storage.models import Patient, SessionResult, TrainingSession, User
from backend.storage.record_store import RecordUnavailable, computes_results, load_record
from sim_devices import presets as sim_presets

REGISTRY = default_registry()
PG_URL = os.environ.get("REHABLOOP_TEST_POSTGRES_URL")

#: short sessions (fast simulated clock) of every protocol: each phase near its shortest
SHORT: dict[str, dict[str, Any]] = {
    "device_check": {"tare_s": 1, "duration_s": 3},
    "aba_gait": {"tare_s": 1, "a1_s": 30, "b_s": 40, "a2_s": 30, "rest_s": 0, "rest_phase_s": 5},
    "max_effort": {"rest_s": 5, "passive_s": 30, "settle_s": 0, "bouts": 1, "bout_s": 6, "recovery_s": 10},
    "set": {"rest_s": 5, "passive_s": 30, "settle_s": 0, "active_s": 30, "final_passive_s": 10,
            "tracking_settle_s": 0},
    "iet": {"rest_s": 5, "passive_s": 30, "settle_s": 0, "ramp_to_max_s": 60, "max_active_s": 30,
            "final_passive_s": 10, "tracking_settle_s": 0},
    "vo2_identification": {"rest_s": 5, "passive_s": 30, "settle_s": 0, "prbs_s": 600},
    "vo2_control": {"rest_s": 5, "passive_s": 30, "settle_s": 0, "active_s": 60},
}


def assert_same_record(stored: RunRecord, live: RunRecord) -> None:
    """Field by field; samples with ``np.array_equal`` (NaN where it was), the streams in the same order."""
    for name in ("session_id", "protocol", "params", "patient", "station", "seed", "control_rate_hz", "plan",
                 "state", "reason", "end_t_s", "sim_truth", "format"):
        assert getattr(stored, name) == getattr(live, name), name
    assert list(stored.streams) == list(live.streams)
    for name, s in live.streams.items():
        t = stored.streams[name]
        assert t.name == s.name and t.channels == s.channels, name
        assert t.t_s.dtype == s.t_s.dtype == np.float64 and t.values.dtype == s.values.dtype == np.float64
        assert t.values.shape == s.values.shape, name
        assert np.array_equal(t.t_s, s.t_s) and np.array_equal(t.values, s.values, equal_nan=True), name
    assert stored.events == live.events


def test_load_record_is_the_record_compute_had_at_the_end(settings: Settings) -> None:
    _check_record_round_trip(settings.database_url)


@pytest.mark.skipif(not PG_URL, reason="no PostgreSQL server: run through `make test`, which starts one")
def test_load_record_is_the_record_compute_had_at_the_end_on_postgres() -> None:
    """The same on PostgreSQL (JSON columns, float columns and blobs of another database)."""
    assert PG_URL
    engine = make_engine(PG_URL)
    with engine.begin() as conn:  # a clean schema, as tests/integration/test_postgres.py does
        conn.execute(text("DROP SCHEMA public CASCADE"))
        conn.execute(text("CREATE SCHEMA public"))
    engine.dispose()
    upgrade_to_head(PG_URL)
    engine = make_engine(PG_URL)
    with make_session_factory(engine)() as db:
        db.add(User(username="researcher", password_hash="-", role="researcher"))
        db.commit()
    engine.dispose()
    _check_record_round_trip(PG_URL)


def _check_record_round_trip(url: str) -> None:
    """A simulated device_check through the real recorder: ``load_record`` equals the runner's own record."""
    engine = make_engine(url)
    factory = make_session_factory(engine)
    manager = SessionManager(factory, REGISTRY, StationRegistry({}), batch_s=0.5)
    try:
        with factory() as db:
            user_id = db.scalar(select(User.id).where(User.username == "researcher"))
            patient = Patient(code="P-REC", paretic_side="left")
            db.add(patient)
            db.flush()
            s = manager.create(db, patient_id=patient.id, protocol="device_check", params=SHORT["device_check"],
                               clock="fast", preset="bench", seed=3, user_id=user_id)
            db.commit()
            sid = s.id
        manager.start(sid, user_id)
        assert manager.wait(sid, 60)
        runner = manager.runners[sid]
        live = runner.record_data
        assert live is not None and runner.state.value == "completed"
        with factory() as db:
            stored = load_record(db, sid)
            current = db.get(SessionResult, sid)
            assert current is not None
            results = dict(current.data)
    finally:
        manager.close()
        engine.dispose()
    assert_same_record(stored, live)
    # what makes the comparison worth something: gaps, a derived stream, a person's command, the simulator truth
    assert np.isnan(stored.stream("mocap").values).any() and len(stored.stream("tared")) > 100
    assert any(e.user_id == user_id for e in stored.events) and stored.sim_truth
    assert [p.name for p in stored.phases] == ["tare", "stream"]
    # and the same function of it gives the stored results
    assert reanalyze(stored, results) == results == reanalyze(live, results)


def test_a_session_recorded_before_0003_has_no_record(settings: Settings) -> None:
    engine = make_engine(settings.database_url)
    with make_session_factory(engine)() as db:
        db.add(Patient(id=1, code="P-OLD"))
        db.add(TrainingSession(id=5, patient_id=1, protocol="device_check", clock="fast", seed=1, state="completed"))
        db.commit()
        with pytest.raises(RecordUnavailable, match="before revision 0003"):
            load_record(db, 5)
        with pytest.raises(RecordUnavailable, match="no session 6"):
            load_record(db, 6)
    engine.dispose()


@pytest.fixture
def small_sandbox(app) -> Iterator[Sandbox]:  # noqa: ANN001
    """One worker that has imported every protocol before its first job."""
    sb = Sandbox(SandboxLimits(workers=1, max_queued=1, preload=("numpy", "backend.services.reanalysis")))
    app.state.sandbox = sb
    yield sb
    sb.close()


def _wait_ended(client: TestClient, h: dict[str, str], sid: int, timeout: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = client.get(f"/api/v1/sessions/{sid}", headers=h).json()
        if body["state"] in ("completed", "aborted", "faulted", "interrupted"):
            return body
        time.sleep(0.05)
    raise AssertionError(f"session {sid} did not end: {body}")


@pytest.mark.parametrize("protocol", [d.id for d in REGISTRY.all()])
def test_reanalysis_reproduces_the_stored_results_exactly(protocol: str, client: TestClient, login,  # noqa: ANN001
                                                          small_sandbox: Sandbox) -> None:
    definition = REGISTRY.get(protocol)
    # every registered protocol gives its results from the record (a new one that does not fails here)
    assert computes_results(definition), f"{protocol}: compute(record) returns None"
    h = login("clinician")
    preset = next(p for p in sim_presets.all_presets() if protocol in p.protocols)
    r = client.post("/api/v1/patients", json={"code": f"RE-{protocol}", **preset.patient}, headers=h)
    assert r.status_code == 201, r.text
    r = client.post("/api/v1/sessions", json={"patient_id": r.json()["id"], "protocol": protocol, "clock": "fast",
                                              "preset": preset.id, "seed": 3, "params": SHORT.get(protocol, {})},
                    headers=h)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code == 200
    assert _wait_ended(client, h, sid)["state"] == "completed"
    v1 = client.get(f"/api/v1/sessions/{sid}/results/versions/1", headers=h)
    assert v1.status_code == 200, v1.text
    assert v1.json()["analysis_version"] == definition.analysis_version and v1.json()["created_by"] is None

    r = client.post(f"/api/v1/sessions/{sid}/reanalyze", json={"reason": "exactness test"}, headers=h)
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["version"] == 2 and out["analysis_version"] == definition.analysis_version
    assert out["results"] == v1.json()["results"]  # exactly: JSON equality, every number to the last bit
    v2 = client.get(f"/api/v1/sessions/{sid}/results/versions/2", headers=h).json()
    assert v2["results"] == v1.json()["results"] and v2["reason"] == "exactness test" and v2["current"]
    versions = client.get(f"/api/v1/sessions/{sid}/results/versions", headers=h).json()
    assert [(v["version"], v["current"]) for v in versions] == [(1, False), (2, True)]
    assert client.get(f"/api/v1/sessions/{sid}/results/versions/1", headers=h).json() == {**v1.json(),
                                                                                        "current": False}
    current = client.get(f"/api/v1/sessions/{sid}/results", headers=h).json()
    assert current["version"] == 2
    assert {k: v for k, v in current.items() if k not in ("session_id", "protocol", "state", "version")} \
        == out["results"]
    # the contract's form of a version: GET .../results?version=N
    first = client.get(f"/api/v1/sessions/{sid}/results", params={"version": 1}, headers=h).json()
    meta = ("session_id", "protocol", "state", "version")
    assert first["version"] == 1 and {k: v for k, v in first.items() if k not in meta} == v1.json()["results"]
    events = client.get(f"/api/v1/sessions/{sid}/events", headers=h).json()
    (audit,) = [e for e in events if e["message"] == "reanalysed"]
    assert audit["t_s"] is None and audit["data"]["version"] == 2 and audit["username"] == "clinician"


def test_reanalysis_refusals(client: TestClient, login, patient_id: int, small_sandbox: Sandbox,  # noqa: ANN001
                             app, monkeypatch: pytest.MonkeyPatch) -> None:  # noqa: ANN001
    """409 before the end, for a session recorded before 0003 and for a protocol without ``compute``; 403 for a
    researcher on someone else's session; 404 for a version that does not exist."""
    h = login("clinician")
    body = {"patient_id": patient_id, "protocol": "device_check", "clock": "fast", "params": SHORT["device_check"]}
    sid = client.post("/api/v1/sessions", json=body, headers=h).json()["id"]
    r = client.post(f"/api/v1/sessions/{sid}/reanalyze", headers=h)
    assert r.status_code == 409 and "has ended" in r.json()["detail"]
    assert client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code == 200
    _wait_ended(client, h, sid)
    assert client.post(f"/api/v1/sessions/{sid}/reanalyze", headers=login("researcher")).status_code == 403
    assert client.get(f"/api/v1/sessions/{sid}/results/versions/3", headers=h).status_code == 404
    assert client.get(f"/api/v1/sessions/{sid}/results", params={"version": 3}, headers=h).status_code == 404
    assert client.get(f"/api/v1/sessions/{sid}/results", params={"version": 0}, headers=h).status_code == 422
    with monkeypatch.context() as m:  # a protocol that still gives its results from its run
        m.setattr(DeviceCheck, "compute", ProtocolDefinition.compute)
        r = client.post(f"/api/v1/sessions/{sid}/reanalyze", headers=h)
        assert r.status_code == 409 and "cannot be re-analysed yet" in r.json()["detail"]
    with app.state.session_factory() as db:  # as if recorded before revision 0003
        db.execute(update(TrainingSession).where(TrainingSession.id == sid).values(start_doc=None))
        db.commit()
    r = client.post(f"/api/v1/sessions/{sid}/reanalyze", headers=h)
    assert r.status_code == 409 and "before revision 0003" in r.json()["detail"]
    assert [v["version"] for v in client.get(f"/api/v1/sessions/{sid}/results/versions", headers=h).json()] == [1]


@pytest.mark.parametrize("registry_builds", [True, False])
def test_the_recorder_keeps_the_start_document_the_truth_and_version_1(settings: Settings, registry_builds: bool,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """``start_doc`` is the start document's ``stored()``, ``sim_truth`` the stop document's, and the results are
    version 1 with the protocol's analysis version; a registry that does not build costs the version columns,
    never the results."""
    from backend.domain.protocols import registry as registry_module
    from backend.domain.runner.documents import RunStart, RunStop
    from backend.storage.models import SessionResultVersion
    from backend.storage.recorder import Recorder

    if not registry_builds:
        def broken() -> None:
            raise ImportError("a protocol module that does not import")

        monkeypatch.setattr(registry_module, "default_registry", broken)
    engine = make_engine(settings.database_url)
    factory = make_session_factory(engine)
    with factory() as db:
        db.add(Patient(id=1, code="P-RS"))
        db.add(TrainingSession(id=3, patient_id=1, protocol="device_check", clock="fast", seed=1, state="created"))
        db.commit()
    start = RunStart(3, "device_check", [{"name": "tare", "duration_s": 1.0}], [], 200.0, params={"tare_s": 1.0},
                     patient={"paretic_side": None}, station="bench", seed=1)
    recorder = Recorder(factory)
    recorder(start)
    recorder(RunStop(3, "completed", None, 1.5, {"pass": True}, {"tare_offset_lb": {"left": 0.25}}))
    recorder.close()
    with factory() as db:
        s = db.get(TrainingSession, 3)
        v = db.get(SessionResultVersion, (3, 1))
        current = db.get(SessionResult, 3)
        assert s is not None and v is not None and current is not None
        assert s.start_doc == start.stored() and s.sim_truth == {"tare_offset_lb": {"left": 0.25}}
        assert v.data == current.data == {"pass": True} and current.version == 1 and v.created_by is None
        assert (v.analysis_version, v.record_format) == ((1, 1) if registry_builds else (None, None))
    engine.dispose()


def test_device_check_without_its_specification_in_the_record_says_so() -> None:
    """What device_check is judged against is part of its record; a record without it is refused by name (a
    ValueError: 422 from the sandbox), not a StopIteration."""
    import dataclasses

    from backend.domain.protocols.device_check import SPEC_MESSAGE
    from tests.unit.protocols.helpers import run

    runner, _ = run("device_check", sim_presets.get("bench").make_station(2, {}), SHORT["device_check"], {},
                    seed=2, live_fps=0)
    record = runner.record_data
    assert record is not None
    assert DeviceCheck().compute(record).model_dump(mode="json") == {**runner.results_data}
    stripped = dataclasses.replace(record, events=tuple(e for e in record.events if e.message != SPEC_MESSAGE))
    with pytest.raises(ValueError, match="no 'device specification' event"):
        DeviceCheck().compute(stripped)


def test_each_protocols_results_model_is_in_the_openapi_document(client: TestClient) -> None:
    schemas = client.get("/api/v1/openapi.json").json()["components"]["schemas"]
    for definition in REGISTRY.all():
        if definition.Results is not None:
            assert definition.Results.__name__ in schemas, definition.id
            assert definition.id in schemas[definition.Results.__name__]["description"]
    assert "version" in schemas["SessionResultsOut"]["properties"]

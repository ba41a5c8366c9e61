"""aba_gait end to end: simulated sessions through the runner and the API; safety paths release the ropes."""

from __future__ import annotations

import time
from typing import Any

import pytest

from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import StateDoc
from backend.domain.runner.runner import SessionRunner
from sim_devices.ndt.presets import TABLE_II_A
from sim_devices.presets import get

SHORT = {"a1_s": 90, "b_s": 150, "a2_s": 90}


def run(preset: str, seed: int, params: dict[str, Any], on_doc=None):  # noqa: ANN001, ANN201
    d = default_registry().get("aba_gait")
    patient = {"paretic_side": get(preset).patient["paretic_side"], "code": preset}
    station = get(preset).make_station(seed, patient)
    subs = [on_doc] if on_doc else []
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(params), station=station, clock=SimClock(),
                      patient=patient, subscribers=subs)
    if on_doc is not None:
        on_doc.runner, on_doc.station = r, station
    r.run_blocking()
    return r, station


def test_trainer_session_lowers_asymmetry_and_tracks_force() -> None:
    r, station = run("ndt_patient_1", 1, {**SHORT, "guide": "trainer"})
    res = r.results_data
    assert r.state.value == "completed"
    a1, b = res["phases"]["A1"], res["phases"]["B"]
    target_sp = TABLE_II_A["ndt_patient_1"]["asym_sp_pct"][0]
    assert abs(a1["asym_sp_pct"]["mean"] - target_sp) < 4.0  # the preset matches Table II's A column
    assert b["asym_sp_pct"]["mean"] < a1["asym_sp_pct"]["mean"] - 5.0
    assert a1["asym_sp_pct"]["n"] > 40 and b["asym_sp_pct"]["n"] > 70
    # force tracking through the H-infinity loop on this session's (perturbed) plants; the rope also picks up
    # the pelvis motion when taut, which the paper's bench test (load cells fixed to the ground) did not have
    for side in ("left", "right"):
        assert 0.0 < res["force_tracking_rmse_lb"][side] < 0.8
    assert res["profile"]["mode"] == "phase_locked" and res["live_cycles"] > 100
    assert station.safe_calls >= 1  # ropes released at the end


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3, 4])
def test_over_seeds_b_lower_than_a1(seed: int) -> None:
    r, _ = run("ndt_patient_1", seed, {**SHORT, "guide": "trainer"})
    ph = r.results_data["phases"]
    assert ph["B"]["asym_sp_pct"]["mean"] < ph["A1"]["asym_sp_pct"]["mean"]
    assert abs(ph["B"]["asym_sl_pct"]["mean"]) < abs(ph["A1"]["asym_sl_pct"]["mean"])


@pytest.mark.slow
def test_patient_2_a1_matches_table_ii() -> None:
    r, _ = run("ndt_patient_2", 5, {**SHORT, "guide": "trainer"})
    a1 = r.results_data["phases"]["A1"]
    mean, sd = TABLE_II_A["ndt_patient_2"]["asym_sp_pct"]
    assert abs(a1["asym_sp_pct"]["mean"] - mean) < 2.5 * sd / a1["asym_sp_pct"]["n"] ** 0.5 + 2.0
    assert a1["asym_sp_pct"]["sd"] == pytest.approx(sd, rel=0.35)


def test_rope_force_over_limit_faults_and_releases() -> None:
    r, station = run("ndt_patient_1", 1, {"a1_s": 20, "b_s": 60, "a2_s": 20, "guide": "therapist",
                                           "force_limit_lb": 1.0, "over_limit_margin_lb": 0.5})
    assert r.state.value == "faulted" and "above the limit" in r.reason
    assert station.safe_calls >= 1 and all(v == 0.0 for v in station.commands.values())


class _AtPhase:
    def __init__(self, phase: str, action) -> None:  # noqa: ANN001
        self.phase, self.action, self.done = phase, action, False

    def __call__(self, doc) -> None:  # noqa: ANN001
        if isinstance(doc, StateDoc) and doc.phase == self.phase and not self.done:
            self.done = True
            self.action(self)


def test_load_cell_watchdog_releases_ropes_during_b() -> None:
    hook = _AtPhase("B", lambda h: h.station.inject_fault("load_cells", "silent"))
    r, station = run("ndt_patient_1", 1, {"a1_s": 20, "b_s": 60, "a2_s": 20, "guide": "trainer"}, hook)
    assert r.state.value == "faulted" and r.reason.startswith("watchdog") and "load_cells" in r.reason
    assert all(v == 0.0 for v in station.commands.values())


def test_estop_during_b_releases_ropes() -> None:
    hook = _AtPhase("B", lambda h: h.runner.estop(user_id=1))
    r, station = run("ndt_patient_1", 1, {"a1_s": 20, "b_s": 60, "a2_s": 20, "guide": "trainer"}, hook)
    assert r.state.value == "aborted" and r.reason == "estop"
    assert station.safe_calls >= 1 and all(v == 0.0 for v in station.commands.values())


def test_visit_through_api_learns_and_stores_profile(client, login) -> None:  # noqa: ANN001
    h = login("clinician")
    pid = client.post("/api/v1/patients", json={"code": "NDT-P1", "paretic_side": "left",
                                                "rope_force_limit_lb": 12}, headers=h).json()["id"]
    body = {"patient_id": pid, "protocol": "aba_gait", "clock": "fast", "preset": "ndt_patient_1", "seed": 3,
            "params": {"visit": "therapist_then_trainer", "a1_s": 60, "b_s": 90, "a2_s": 60, "rest_phase_s": 5}}
    sid = client.post("/api/v1/sessions", json=body, headers=h).json()["id"]
    assert client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code == 200
    deadline = time.monotonic() + 120
    while client.get(f"/api/v1/sessions/{sid}", headers=h).json()["state"] != "completed":
        assert time.monotonic() < deadline
        time.sleep(0.2)
    res = client.get(f"/api/v1/sessions/{sid}/results", headers=h).json()
    assert res["paretic_side"] == "left" and res["guide"] == "trainer"
    assert set(res["phases"]) == {"A1", "B", "A2"} and set(res["by_guide"]) == {"therapist", "trainer"}
    assert res["profile"]["source"] == "this visit's therapist" and res["force_limit_lb"] == 12
    assert res["table_ii"]["asym_sp_pct"]["rows"][0]["therapist"]["A1"]["n"] > 20
    patient = client.get(f"/api/v1/patients/{pid}", headers=h).json()
    prof = patient["models"]["ndt_force_profile"]
    assert prof["session_id"] == sid and 0.4 < prof["left"]["frequency_hz"] < 0.8
    events = client.get(f"/api/v1/sessions/{sid}/events", headers=h).json()
    assert any(e["message"] == "patient record updated" for e in events)
    csv = client.get(f"/api/v1/sessions/{sid}/samples.csv?channels=gait_cycles.asym_sp_pct", headers=h).text
    assert len(csv.splitlines()) > 100


def test_patient_without_paretic_side_is_refused(client, login) -> None:  # noqa: ANN001
    h = login("clinician")
    pid = client.post("/api/v1/patients", json={"code": "NOSIDE"}, headers=h).json()["id"]
    r = client.post("/api/v1/sessions", json={"patient_id": pid, "protocol": "aba_gait", "preset": "ndt_patient_1"},
                    headers=h)
    assert r.status_code == 422 and "paretic side" in r.json()["detail"][0]["msg"]


@pytest.mark.slow
def test_realtime_session_calibrates_gait_detection_off_the_loop_and_detects_cycles() -> None:
    """RealClock: the gait-axis calibration after 10 s of walking runs in the session's worker (ctx.offload); the
    live detector then finds gait cycles while the force loop keeps running."""
    from backend.domain.runner.clocks import RealClock
    from backend.domain.runner.documents import Chunk, EventDoc

    d = default_registry().get("aba_gait")
    patient = {"paretic_side": get("ndt_patient_1").patient["paretic_side"], "code": "rt"}
    station = get("ndt_patient_1").make_station(5, patient)
    docs: list[Any] = []
    r = SessionRunner(session_id=3, definition=d, params=d.parse_params({"tare_s": 1.0, "a1_s": 60.0}),
                      station=station, clock=RealClock(), patient=patient, subscribers=[docs.append], batch_s=0.2)
    r.command("start")
    deadline = time.monotonic() + 40
    calibrated = None
    while time.monotonic() < deadline and calibrated is None:
        calibrated = next((x for x in docs if isinstance(x, EventDoc) and x.message == "gait detection calibrated"),
                          None)
        time.sleep(0.05)
    assert calibrated is not None, "no calibration within 40 s"
    assert 11.0 <= calibrated.t_s < 14.0  # 1 s tare + 10 s of walking, plus the fit's own time
    cycles: list[Any] = []
    while time.monotonic() < deadline and len(cycles) < 2:
        cycles = [x for x in docs if isinstance(x, Chunk) and x.stream == "gait_cycles"]
        time.sleep(0.1)
    r.command("abort")
    assert r.wait(10)
    assert cycles, "the live detector found no gait cycle after calibration"
    assert min(t for c in cycles for t in c.t_s) > calibrated.t_s
    assert r.results_data["loop_timing"]["period_ms"] == 4.0  # the 250 Hz force loop ran throughout

"""fes_identification end to end (issue 16, step 3): a simulated session on the empty FES trike through the
SessionRunner and SimClock reproduces thesis eq. 3.1 within the calibration's tolerance
(tests/unit/sim/test_fes_trike.py: pole within 0.03, gain within 8 %), stores the model on the patient, and its
results are a pure function of the record."""

from __future__ import annotations

import json

import pytest

from backend.domain.protocols.base import safety_fields
from backend.domain.protocols.fes_identification import (
    MODEL_KEY,
    FesIdentification,
    FesIdentificationParams,
)
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets
from sim_devices.fes_trike.station import FesTrikeStation


def run(seed: int = 2, station: FesTrikeStation | None = None, **params: float) -> SessionRunner:
    runner = SessionRunner(session_id=1, definition=FesIdentification(),
                           params=FesIdentificationParams(**params), station=station or FesTrikeStation(seed),
                           clock=SimClock(), subscribers=[], live_fps=0, seed=seed)
    runner.run_blocking()
    return runner


@pytest.fixture(scope="module")
def session() -> SessionRunner:
    return run(2)


def test_a_simulated_session_reproduces_eq_3_1(session: SessionRunner) -> None:
    res = session.results_data
    assert session.state.value == "completed" and res is not None and not res["partial"]
    assert res["identification_error"] is None
    assert res["n_samples"] == 600 and res["gaps"] == 0
    c = res["compared_with_eq_3_1"]
    assert c["a1"] == pytest.approx(-0.7456, abs=0.03), c
    assert c["b"] == pytest.approx(213.4, rel=0.08), c
    assert c["static_gain_mrad_s_per_v"] == pytest.approx(839.0, rel=0.08), c
    sel = res["selected"]
    assert sel["name"] == "arx112" and sel["k"] == 2
    assert 0.5 < sel["time_constant_s"] < 0.9          # eq. 3.1: -0.2 / ln 0.7456 = 0.68 s
    # thesis 3.4.1: "a rise time of approximately 2 seconds" (eq. 3.1 itself: 10-90 % 1.4 s, step to 90 % 1.8 s)
    assert 1.2 <= sel["rise_time_s"] <= 1.8 and 1.6 <= sel["time_to_90_pct_s"] <= 2.4
    table = {r["name"]: r for r in res["order_table"]}
    assert [r["name"] for r in res["order_table"]] == [f"arx{na}1{k}" for na in (1, 2, 3, 4) for k in (1, 2, 3)]
    assert table["arx112"]["thesis_fit_pct"] == 89.0 and 84.0 <= table["arx112"]["fit_pct"] <= 94.0
    # no stimulation at any time: the rider is absent or passive
    stim = session.record_data.stream("commands") if session.record_data else None
    assert stim is not None and max(abs(v) for v in stim.column("stim_quadriceps_left_ma")) == 0.0


def test_the_model_is_stored_on_the_patient(session: SessionRunner) -> None:
    res = session.results_data
    assert res is not None
    stored = res["patient_updates"]["models"][MODEL_KEY]
    assert stored["name"] == "arx112" and stored["sample_time_s"] == 0.2 and stored["units"].endswith("mrad/s")
    assert stored["A"][0] == 1.0 and len(stored["B"]) == 1 and stored["order_table"]["arx112"] is not None


def test_results_are_a_pure_function_of_the_record(session: SessionRunner) -> None:
    rec = session.record_data
    assert rec is not None
    again = FesIdentification().compute(rec).model_dump(mode="json")
    stored = dict(session.results_data or {})
    stored.pop("force_governor", None)
    assert json.dumps(again, sort_keys=True) == json.dumps(stored, sort_keys=True)
    assert [p.name for p in rec.phases] == ["rest", "spin_up", "prbs", "coast"]


def test_an_aborted_session_stores_nothing() -> None:
    holder: dict[str, SessionRunner] = {}

    def abort_midway(doc: object) -> None:
        r = holder.get("r")
        if r is not None and r.t_s > 60.0 and r.state.value == "running":
            r.command("abort")

    runner = SessionRunner(session_id=1, definition=FesIdentification(), params=FesIdentificationParams(),
                           station=FesTrikeStation(3), clock=SimClock(), subscribers=[abort_midway], live_fps=0,
                           seed=3)
    holder["r"] = runner
    runner.run_blocking()
    res = runner.results_data
    assert runner.state.value == "aborted" and res is not None and res["partial"]
    assert res["patient_updates"] is None


def test_overspeed_pauses_the_session() -> None:
    runner = SessionRunner(session_id=1, definition=FesIdentification(),
                           params=FesIdentificationParams(max_cadence_rpm=20.0, prbs_s=20.0),
                           station=FesTrikeStation(4),
                           clock=SimClock(), subscribers=[], live_fps=0, seed=4)
    docs: list = []
    runner.subscribers.append(docs.append)
    runner.run_blocking()
    sus = [d for d in docs if getattr(d, "kind", None) == "suspender"]
    assert sus and sus[0].data["tripped"] is True
    # the pauses cut the PRBS: only its longest unbroken run is identified, and the gaps are reported
    res = runner.results_data
    assert res is not None and res["gaps"] >= 1 and 0 < res["n_samples"] < 100


def test_registered_with_safety_fields_and_a_preset() -> None:
    assert "fes_identification" in default_registry().protocols
    assert safety_fields(FesIdentificationParams) == ("max_cadence_rpm",)
    assert "fes_identification" in presets.get("fes_trike_empty").protocols
    with pytest.raises(ValueError):
        FesIdentificationParams(prbs_low_v=3.0, prbs_high_v=2.0)

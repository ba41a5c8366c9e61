"""The work-rate tests on the new protocol core (issue 12): results are ``compute(record)``, SET and IET are one
run with a target strategy, the simulator's truth comes through ``ctx.sim`` only, phases are typed."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import pytest

from backend.domain.analysis.passive_force_model import PassiveCalibration
from backend.domain.devices.sim_hooks import SimHooks
from backend.domain.protocols.work_rate_exercise import ExerciseTestRun
from backend.domain.protocols.work_rate_feedback import (
    SIM_TRUTH_STREAM,
    WORK_RATE_RECORD,
    true_active_work_rate_w,
    true_value,
)
from backend.domain.protocols.work_rate_params import RampTarget, StepTarget
from backend.domain.runner.record import EventRecord, RunRecord
from sim_devices.lokomat.presets import make_lokomat_station
from tests.unit.protocols.helpers import REGISTRY, run

#: keys the runner adds to what compute gives (not part of the protocol's results)
RUNNER_KEYS = ("force_governor", "loop_timing")
SHORT = {
    "set": {"rest_s": 10, "passive_s": 80, "active_s": 60, "final_passive_s": 30},
    "iet": {
        "rest_s": 10,
        "passive_s": 80,
        "ramp_to_max_s": 200,
        "max_active_s": 400,
        "final_passive_s": 20,
        "end_after_s": 15,
    },
    "max_effort": {
        "rest_s": 5,
        "passive_s": 80,
        "bouts": 2,
        "bout_s": 10,
        "bout_settle_s": 4,
        "recovery_s": 20,
    },
}
PRESET = {"set": "lokomat_s1", "iet": "lokomat_s3", "max_effort": "lokomat_s2"}


def _protocol_results(results: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in results.items() if k not in RUNNER_KEYS}


def _record(r: Any) -> RunRecord:
    rec = r.record_data
    assert isinstance(rec, RunRecord)
    return rec


@pytest.mark.parametrize("protocol", ["set", "iet", "max_effort"])
def test_compute_of_the_record_is_exactly_the_stored_results(protocol: str) -> None:
    patient = {} if protocol == "max_effort" else {"max_work_rate_w": 30.0}
    r, _ = run(protocol, make_lokomat_station(PRESET[protocol], 1), SHORT[protocol], patient, 1)
    assert r.state.value == "completed"
    d = REGISTRY.get(protocol)
    again = d.compute(_record(r))
    assert again is not None
    stored = _protocol_results(r.results_data)
    assert json.dumps(again.model_dump(mode="json"), sort_keys=True) == json.dumps(stored, sort_keys=True)
    # bit-identical on a second call too (no state, no time, no randomness)
    assert d.compute(_record(r)).model_dump(mode="json") == again.model_dump(mode="json")  # type: ignore[union-attr]
    # the simulator's truth is the labelled block, under the contract's name too; never a measured channel
    assert "sim_truth" not in stored and "note" in stored["simulator_truth"]  # the contract's key, once
    assert stored["partial"] is False


def test_the_calibration_the_run_used_is_in_the_record() -> None:
    r, _ = run("set", make_lokomat_station("lokomat_s1", 2), SHORT["set"], {"max_work_rate_w": 30.0}, 2)
    rec = _record(r)
    ev = [e for e in rec.events_of("setting") if "calibration" in e.data]
    assert len(ev) == 1
    cal = PassiveCalibration.from_dict(ev[0].data["calibration"])
    res = r.results_data
    assert cal.summary() == res["passive_model"]
    # fitted on the orthosis samples of the passive phase after settle_s (first half fits, second validates)
    span = ev[0].data["samples"]
    assert (
        span["n"] == cal.n_train + cal.n_valid and span["t_first_s"] >= rec.phase("passive").t_start_s + 15.0
    )
    assert "error" not in res["cross_validation"]
    # the estimator ran with this model: the estimates start after the passive phase
    est = rec.stream(WORK_RATE_RECORD)
    passive = rec.phase("passive")
    assert passive is not None and passive.t_end_s is not None
    assert est.column("tick_t_s").min() >= passive.t_end_s
    # a record without the calibration event gives no passive model (nothing to recompute it from)
    stripped = dataclasses.replace(rec, events=tuple(e for e in rec.events if e not in ev))
    out = REGISTRY.get("set").compute(stripped)
    assert out is not None and out.model_dump(mode="json").get("passive_model") is None


def test_truth_stream_only_on_a_simulated_station_and_no_truth_block_on_a_real_one() -> None:
    sim = make_lokomat_station("lokomat_s1", 1)
    real = make_lokomat_station("lokomat_s1", 1)
    real.sim = None  # type: ignore[assignment]  # what a real station looks like to the runner: no hooks
    r_sim, _ = run("set", sim, SHORT["set"], {"max_work_rate_w": 30.0}, 1)
    r_real, _ = run("set", real, SHORT["set"], {"max_work_rate_w": 30.0}, 1)
    rec_sim, rec_real = _record(r_sim), _record(r_real)
    assert len(rec_sim.stream(SIM_TRUTH_STREAM)) == len(rec_sim.stream(WORK_RATE_RECORD)) > 0
    assert rec_real.sim_truth is None and len(rec_real.stream(SIM_TRUTH_STREAM)) == 0
    res_sim, res_real = r_sim.results_data, r_real.results_data
    assert "simulator_truth" in res_sim and "simulator_truth" not in res_real and "sim_truth" not in res_real
    # the same subject and seed: the measured results do not depend on whether the truth was looked at
    assert res_real["tracking"] == res_sim["tracking"]
    assert res_real["passive_model"] == res_sim["passive_model"]


def test_lokomat_station_exposes_typed_sim_hooks() -> None:
    st = make_lokomat_station("lokomat_s2", 1)
    assert isinstance(st.sim, SimHooks) and st.sim.truth_now is not None
    st.start(0.0)
    st.write(0.0, 0.1, {"gait_speed_m_s": 0.5, "target_work_rate_w": 500.0, "estimate_visible": 1.0})
    for k in range(1, 200):
        st.read(0.1 * k, 0.1)
    now = st.sim.truth_now()
    assert now["active_work_rate_w"] == st.sim.truth()["active_work_rate_w"]
    assert true_active_work_rate_w(now) == now["active_work_rate_w"]
    # a composite station's hooks are keyed by part name (sim_devices/composite.py)
    assert (
        true_active_work_rate_w({"gas": {"vo2_ml_min": 900.0}, "lokomat": now}) == now["active_work_rate_w"]
    )
    assert math.isnan(true_active_work_rate_w({"gas": {"vo2_ml_min": 900.0}}))
    assert true_value({"lokomat": st.sim.truth()}, "max_work_rate_w") == 40.0
    assert true_value(None, "max_work_rate_w") is None


def test_set_and_iet_are_one_run_with_a_target_strategy() -> None:
    st = make_lokomat_station("lokomat_s1", 1)
    runs = {}
    for pid in ("set", "iet"):
        d = REGISTRY.get(pid)
        runs[pid] = d.create_run(d.parse_params({"max_work_rate_w": 30.0}), st.info, {})
    assert type(runs["set"]) is type(runs["iet"]) is ExerciseTestRun
    step, ramp = runs["set"].strategy, runs["iet"].strategy  # type: ignore[attr-defined]
    assert isinstance(step, StepTarget) and isinstance(ramp, RampTarget)
    assert step.target_w(0.0, 30.0) == step.target_w(500.0, 30.0) == pytest.approx(12.0)
    assert ramp.target_w(0.0, 30.0) == 0.0 and ramp.target_w(300.0, 30.0) == pytest.approx(15.0)
    # the end rule: short of the target by more than 20 %, once the target passed 25 % of the maximum
    assert not ramp.cannot_follow(7.0, 1.0, 30.0)
    assert ramp.cannot_follow(10.0, 7.9, 30.0) and not ramp.cannot_follow(10.0, 8.1, 30.0)
    assert not step.cannot_follow(12.0, 0.0, 30.0) and step.end_after_s == math.inf


def test_phases_are_typed() -> None:
    for pid in ("set", "iet"):
        d = REGISTRY.get(pid)
        ph = d.phases(d.parse_params({}))
        assert [(p.kind, p.role) for p in ph] == [
            ("rest", None),
            ("passive", "calibration"),
            ("active", "step" if pid == "set" else "ramp"),
            ("passive", "secondary"),
        ]
    me = REGISTRY.get("max_effort")
    ph = me.phases(me.parse_params({"bouts": 2}))
    assert [(p.kind, p.role) for p in ph][2:] == [("active", "bout"), ("passive", "recovery")] * 2


def test_a_failed_fit_faults_the_session_and_its_error_is_in_the_results(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The fit runs as a ``ctx.design`` step: when it raises, the session faults in the passive phase (the run
    when it takes the result, or the runner while it holds the phase), and ``compute`` finds the error in the
    record (the run's ``calibration`` event, the runner's ``design`` event)."""
    from backend.domain.protocols.work_rate_feedback import PassiveCollector

    def failing(self: PassiveCollector) -> PassiveCalibration:
        raise ValueError("only 3 passive orthosis samples: the passive phase was too short")

    monkeypatch.setattr(PassiveCollector, "calibrate", failing)
    r, _ = run("set", make_lokomat_station("lokomat_s1", 1), SHORT["set"], {"max_work_rate_w": 30.0}, 1)
    assert r.state.value == "faulted" and "calibration failed" in (r.reason or "")
    rec = _record(r)
    res = r.results_data
    assert res["calibration_error"] == "only 3 passive orthosis samples: the passive phase was too short"
    assert res["partial"] is True and "passive_model" not in res and "patient_updates" not in res
    assert len(rec.stream(WORK_RATE_RECORD)) == 0  # no model, no estimate
    # when the runner faults first (RealClock: it holds the phase while the fit runs), only its design event
    # says why: compute reads it there
    ev = tuple(e for e in rec.events if e.kind != "calibration") + (
        EventRecord(
            rec.end_t_s,
            "design",
            "design passive_calibration failed: boom",
            {"name": "passive_calibration", "ok": False, "error": "boom"},
        ),
    )
    out = REGISTRY.get("set").compute(dataclasses.replace(rec, events=ev))
    assert out is not None and out.model_dump(mode="json")["calibration_error"] == "boom"


@pytest.mark.parametrize("protocol", ["set", "iet", "max_effort"])
def test_a_session_ended_before_any_estimate_has_partial_results_from_its_record(protocol: str) -> None:
    """Aborted in the passive phase (no model, no estimate): compute still gives the results, partial, with
    empty statistics, and the same from the record as stored."""
    from backend.domain.runner.clocks import SimClock
    from backend.domain.runner.runner import SessionRunner

    d = REGISTRY.get(protocol)
    patient = {"max_work_rate_w": 30.0}
    r = SessionRunner(
        session_id=3,
        definition=d,
        params=d.parse_params(SHORT[protocol]),
        station=make_lokomat_station(PRESET[protocol], 1),
        clock=SimClock(),
        patient=patient,
        seed=1,
        max_duration_s=40.0,
        live_fps=0,
    )
    r.run_blocking()
    assert r.state.value == "aborted"
    res = r.results_data
    assert res["partial"] is True and "passive_model" not in res and "patient_updates" not in res
    again = d.compute(_record(r))
    assert again is not None and again.model_dump(mode="json") == _protocol_results(res)
    if protocol == "max_effort":
        assert res["bouts"] == [] and res["max_work_rate_w"] is None
    else:
        assert res["tracking"]["n"] == 0 and res["secondary_passive"]["n"] == 0
    if protocol == "iet":
        assert res["active_end"] == {"reason": None, "elapsed_s": None, "target_w": None}


def test_iet_ended_by_the_clinician() -> None:
    """A person's advance ends the ramp: ``active_end`` says so, with the phase's length and the last target."""
    from backend.domain.runner.documents import EventDoc
    from tests.unit.protocols.helpers import make_runner

    params = {**SHORT["iet"], "end_after_s": 300}  # the end rule cannot fire
    r, _ = make_runner("iet", make_lokomat_station("lokomat_s1", 1), params, {"max_work_rate_w": 30.0}, 1)
    asked: list[float] = []

    def advance_after_40_s(doc: object) -> None:
        if isinstance(doc, EventDoc) and doc.kind == "phase" and doc.message == "phase active started":
            asked.append(doc.t_s or 0.0)
        elif asked and len(asked) == 1 and r.t_s >= asked[0] + 40.0:
            asked.append(r.t_s)
            r.command("advance", user_id=5)

    r.subscribers.append(advance_after_40_s)
    r.run_blocking()
    res = r.results_data
    end = res["active_end"]
    assert r.state.value == "completed" and end["reason"] == "ended by the clinician"
    assert 40.0 <= end["elapsed_s"] <= 42.0
    assert end["target_w"] == pytest.approx(30.0 * end["elapsed_s"] / 200.0, abs=0.2)
    assert REGISTRY.get("iet").compute(_record(r)).model_dump(mode="json") == _protocol_results(res)  # type: ignore[union-attr]

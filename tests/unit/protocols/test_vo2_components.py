"""The VO2 protocols on the runner-owned components (issue 12): the heart-rate suspender with hysteresis and
automatic resume, the RST controller in its slot, the simulator's truth only on a simulated station."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from backend.domain.devices.base import Sample, Station
from backend.domain.protocols.vo2_params import Vo2ControlParams
from backend.domain.protocols.vo2_suspenders import MAX_AUTO_RESUMES, HeldCeiling
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import Chunk, EventDoc
from backend.domain.runner.runner import SessionRunner
from sim_devices.vo2.presets import make_vo2_station
from tests.unit.protocols.helpers import REGISTRY, HoldingCapture, make_runner, run

PATIENT = {"max_work_rate_w": 98.0, "body_mass_kg": 72.0, "vo2_peak_ml_min": 3456.0}
SHORT = {"rest_s": 60, "passive_s": 120, "armed_s": 60, "active_s": 200, "square_period_s": 200}


class ScriptedHeartRate:
    """A station whose heart rate is ``hr(t)`` (the rest delegated); ``real=True`` hides the simulator's hooks,
    as on a real station."""

    def __init__(self, inner: Station, hr: Callable[[float], float], real: bool = False) -> None:
        self.inner, self.info, self.hr = inner, inner.info, hr
        if real:
            self.sim = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        return [Sample(s.stream, s.t_s, {**s.values, "hr_bpm": self.hr(s.t_s)}) if s.stream == "heart_rate" else s
                for s in self.inner.read(t_s, period_s)]


def spike(t0: float, t1: float, high: float = 180.0, low: float = 100.0) -> Callable[[float], float]:
    return lambda t: high if t0 <= t < t1 else low


def test_held_ceiling_holds_then_lets_go_with_hysteresis() -> None:
    s = HeldCeiling("hr", "heart_rate.hr_bpm", "ceil", suspend_at=170.0, resume_at=160.0, resume_after_s=30.0,
                    hold_s=5.0)
    assert [s.observe(t, 175.0) for t in (0.0, 2.0, 4.0)] == [None, None, None]  # not yet held 5 s
    assert s.observe(4.5, 150.0) is None and s.observe(6.0, 175.0) is None  # a dip restarts the hold
    assert s.observe(11.0, 175.0) == "trip"
    assert s.observe(12.0, 165.0) is None  # below the ceiling but above the resume level: still held
    assert [s.observe(t, 159.0) for t in (20.0, 40.0)] == [None, None]
    assert s.observe(50.0, 159.0) == "clear"  # 30 s at or below 160
    with pytest.raises(ValueError, match="hysteresis"):
        HeldCeiling("hr", "heart_rate.hr_bpm", "ceil", suspend_at=170.0, resume_at=175.0)


def test_resume_level_params() -> None:
    p = Vo2ControlParams()
    assert p.hr_resume_level_bpm == p.hr_ceiling_bpm - 10.0
    assert Vo2ControlParams(hr_resume_bpm=150.0).hr_resume_level_bpm == 150.0
    with pytest.raises(ValidationError, match="below hr_ceiling_bpm"):
        Vo2ControlParams(hr_ceiling_bpm=120.0, hr_resume_bpm=125.0)
    assert {"hr_ceiling_bpm", "hr_resume_bpm", "hr_resume_after_s", "hr_auto_resume"} <= set(
        REGISTRY.get("vo2_control").clinician_only_params)


def test_heart_rate_suspender_pauses_and_resumes_by_itself() -> None:
    """Before the port the suspender was the run's and a person had to resume (the session stayed paused)."""
    st = ScriptedHeartRate(make_vo2_station("vo2_sa", 1, PATIENT, use_lokomat=False), spike(100.0, 130.0))
    r, cap = make_runner("vo2_control", st, SHORT, PATIENT, 1, live_fps=0)
    r.command("start")
    assert r.wait(60.0), r.status()
    assert r.state.value == "completed", r.reason
    sus = [e for e in cap.events("suspender")]
    assert [e.data["tripped"] for e in sus] == [True, False]
    assert 105.0 <= sus[0].t_s < 106.5  # held 5 s above the ceiling
    resumed = [e for e in cap.events("command") if e.message == "resume"]
    assert len(resumed) == 1 and resumed[0].data["suspender"] == "hr"
    assert 160.0 <= resumed[0].t_s < 162.0  # 30 s at or below the resume level after the spike
    p = r.results_data["suspender"]["pauses"]
    assert [(x["signal"], x["resumed_by"]) for x in p] == [("hr", "suspender")]
    assert REGISTRY.get("vo2_control").compute(r.record_data).model_dump(mode="json") == r.results_data


def test_no_auto_resume_when_a_person_must_resume() -> None:
    # The loop thread is held at the first recorded chunk past 200 s (40 s after an automatic resume would
    # have come): with the fast clock a paused session otherwise runs on to its maximal duration, and under
    # load it did so before a polling test thread saw it paused (a CI run found it aborted)
    cap = HoldingCapture(lambda d: isinstance(d, Chunk) and len(d.t_s) > 0 and d.t_s[-1] > 200.0)
    st = ScriptedHeartRate(make_vo2_station("vo2_sa", 1, PATIENT, use_lokomat=False), spike(100.0, 130.0))
    r, _ = make_runner("vo2_control", st, {**SHORT, "hr_auto_resume": False}, PATIENT, 1, live_fps=0,
                       capture=cap)
    r.command("start")
    assert cap.wait_held(20.0), r.status()
    assert r.state.value == "paused", r.status()
    assert not [e for e in cap.events("command") if e.message == "resume"]
    r.command("abort")
    cap.release()
    assert r.wait(10.0) and r.results_data["suspender"]["pauses"][0]["resumed_t_s"] is None


def test_rst_controller_in_its_slot() -> None:
    r, cap = run("vo2_control", make_vo2_station("vo2_sa", 1, PATIENT, use_lokomat=False), SHORT, PATIENT, 1)
    assert r.state.value == "completed", r.reason
    slot = r.components.controllers[0]
    assert (slot.name, slot.actuators) == ("rst", ("target_work_rate_w",))
    rec = r.record_data
    assert rec is not None
    armed = rec.phase("armed")
    assert armed is not None
    # designed off the loop before the armed phase needed it, and engaged when it started
    design = next(e for e in rec.events_of("design") if e.data["name"] == "rst")
    assert design.data["ok"] and design.t_s < armed.t_start_s
    engaged = next(e for e in rec.events_of("controller") if "engaged" in e.message)
    assert engaged.t_s == armed.t_start_s
    ctrl = rec.stream("ctrl_rst")
    assert ctrl.t_s[0] == armed.t_start_s and len(ctrl) > 100
    # the runner writes the slot's output: the safe 0 W before, the law's output after
    cmd = rec.stream("commands")
    target = cmd.column("target_work_rate_w")
    assert np.all(target[cmd.t_s < armed.t_start_s] == 0.0)
    after = cmd.t_s >= armed.t_start_s
    np.testing.assert_array_equal(target[after], np.maximum(0.0, ctrl.column("u_w")))
    assert target.max() > 10.0
    d = next(e for e in rec.events_of("controller_design"))
    assert d.data["design"]["R"] == r.results_data["controller"]["R"]


def test_sim_truth_only_on_a_simulated_station() -> None:
    real = ScriptedHeartRate(make_vo2_station("vo2_sa", 1, PATIENT, use_lokomat=False), lambda t: 90.0, real=True)
    r, _ = run("vo2_control", real, SHORT, PATIENT, 1)
    assert r.state.value == "completed" and r.sim is None
    assert r.results_data["simulator_truth"] is None and r.record_data is not None
    assert len(r.record_data.stream("sim_truth_vo2_loop")) == 0
    sim = ScriptedHeartRate(make_vo2_station("vo2_sa", 1, PATIENT, use_lokomat=False), lambda t: 90.0)
    r2, _ = run("vo2_control", sim, SHORT, PATIENT, 1)
    truth = r2.results_data["simulator_truth"]
    assert truth["subject_id"] == "vo2_sa" and truth["nominal_plant"]["stable"]
    # the truth is a separate block: every measured result is the same with or without it
    same = {k: v for k, v in r.results_data.items() if k != "simulator_truth"}
    assert same == {k: v for k, v in r2.results_data.items() if k != "simulator_truth"}


def test_a_session_ended_before_arming_reports_its_controller() -> None:
    """The controller is designed off the loop at the start and recorded at once: a session that ends in its
    passive phase still reports the controller it would have armed (as before the port, when it was designed at
    creation)."""
    d = REGISTRY.get("vo2_control")
    r = SessionRunner(session_id=3, definition=d, params=d.parse_params(SHORT),
                      station=make_vo2_station("vo2_sa", 1, PATIENT, use_lokomat=False), clock=SimClock(),
                      patient=dict(PATIENT), seed=1, live_fps=0, max_duration_s=100.0)
    r.run_blocking()
    res = r.results_data
    assert r.state.value == "aborted" and res is not None and res["partial"] is True
    assert res["controller"]["R"] and res["vector_margin"] == pytest.approx(0.802, abs=0.002)
    assert res["arming"]["armed_at_s"] is None and res["tracking"]["n"] == 0 and res["windows"]["t_s"] == []
    assert d.compute(r.record_data).model_dump(mode="json") == res


def test_vo2_and_work_rate_runs_hold_one_walking_loop_and_record_one_calibration_layout() -> None:
    """Composition (issue 12): both runs hold the same ``WalkingLoop`` and neither derives from the other; the
    calibration is recorded in one layout (a ``setting`` event with the model and the span of samples it was
    fitted on), which ``recorded_calibration`` reads back for both."""
    from backend.domain.protocols.vo2_run import Vo2RunBase
    from backend.domain.protocols.work_rate_calibration import recorded_calibration
    from backend.domain.protocols.work_rate_run import WorkRateRun
    from backend.domain.protocols.work_rate_walk import CALIBRATION_EVENT, WalkingLoop
    from sim_devices import presets
    from sim_devices.lokomat.presets import make_lokomat_station

    assert not issubclass(Vo2RunBase, WorkRateRun) and not issubclass(WorkRateRun, Vo2RunBase)
    pr = presets.get("vo2_sa")
    patient = {**pr.patient, "models": {}}
    short = {"rest_s": 20, "passive_s": 100, "prbs_s": 400, "discard_s": 0}
    vo2, _ = run("vo2_identification", pr.make_station(3, dict(patient)), short, patient, 3)
    wr, _ = run("set", make_lokomat_station("lokomat_s1", 3), {"rest_s": 10, "passive_s": 80, "active_s": 30,
                                                               "final_passive_s": 10}, {"max_work_rate_w": 30.0}, 3)
    layouts = []
    for r in (vo2, wr):
        assert isinstance(r.run.walk, WalkingLoop)
        rec = r.record_data
        assert rec is not None
        ev = [e for e in rec.events_of(CALIBRATION_EVENT) if "calibration" in e.data]
        assert len(ev) == 1 and not rec.events_of("calibration")
        layouts.append(sorted(ev[0].data))
        rc = recorded_calibration(rec)
        assert rc.calibration is not None and rc.validation is not None and rc.error is None
        assert rc.calibration.to_dict() == r.run.walk.feedback.calibration.to_dict()
    assert layouts[0] == layouts[1]
    assert vo2.results_data["cross_validation"]["rows"]


def test_vo2_ceiling_is_a_runner_suspender_on_the_averaging_slot_which_pauses_and_resumes_by_itself() -> None:
    """A VO2 peak of 500 ml/min puts the 80 % ceiling (400 ml/min) below S_A's walking VO2: the runner pauses on a
    20 s average above it; the averaging (a runner estimator slot) goes on while paused, VO2 falls while the
    subject stands, and after two averages at or below the resume level (375 ml/min) the runner resumes by
    itself, with no person."""
    patient = {**PATIENT, "vo2_peak_ml_min": 500.0}
    params = {"rest_s": 60, "passive_s": 120, "prbs_s": 400, "discard_s": 0, "vo2_resume_fraction": 0.75}
    r, cap = run("vo2_identification", make_vo2_station("vo2_sa", 2, patient, use_lokomat=False), params, patient, 2)
    comps = r.run.components()
    assert [e.name for e in comps.estimators] == ["vo2_avg"]
    assert {s.name: s.signal for s in comps.suspenders}["vo2"] == "vo2_avg.vo2_ml_min"
    vo2 = [e for e in cap.events("suspender") if e.data["suspender"] == "vo2"]
    trip = next(e for e in vo2 if e.data["tripped"])
    clear = next(e for e in vo2 if not e.data["tripped"] and e.t_s > trip.t_s)
    assert trip.data["value"] > 400.0 and clear.data["value"] <= 375.0
    resumes = [e for e in cap.events("command") if e.message == "resume"]
    assert resumes and all(e.data.get("suspender") and e.user_id is None for e in resumes)  # nobody resumed
    assert resumes[0].t_s == pytest.approx(clear.t_s + 0.1, abs=0.11)
    # the averages went on while paused (the ones the suspender saw come back), >= 20 s at or below 375
    rec = r.record_data
    assert rec is not None
    avg = rec.stream("vo2_avg")
    paused = [(t, v) for t, v in zip(avg.t_s.tolist(), avg.column("vo2_ml_min").tolist()) if trip.t_s < t <= clear.t_s]
    assert len(paused) >= 2 and paused[-1][1] <= 375.0 and paused[-2][1] <= 375.0
    # S_A walks above this ceiling: the runner resumes by itself MAX_AUTO_RESUMES times, then leaves it to a person
    # (nobody here: the simulated session ends at its maximal duration)
    trips = [e for e in vo2 if e.data["tripped"]]
    assert len(resumes) == min(len(trips), MAX_AUTO_RESUMES)
    if len(trips) > MAX_AUTO_RESUMES:
        assert r.state.value == "aborted" and r.reason == "maximal session duration reached"
        assert any("a person resumes (after 3 automatic resumes)" in e.message for e in vo2)
    else:
        assert r.state.value == "completed"
    p = r.results_data["suspender"]["pauses"]
    vo2_pauses = [x for x in p if x["signal"] == "vo2"]
    by = [x.get("resumed_by") for x in vo2_pauses]
    assert by == ["suspender"] * len(resumes) + [None] * (len(vo2_pauses) - len(resumes))
    assert "400 ml/min" in vo2_pauses[0]["reason"]


def test_vo2_ceiling_without_auto_resume_waits_for_a_person() -> None:
    # held at the VO2 suspender's clear (see test_no_auto_resume_when_a_person_must_resume for why)
    cap = HoldingCapture(lambda d: isinstance(d, EventDoc) and d.kind == "suspender"
                         and d.data["suspender"] == "vo2" and not d.data["tripped"])
    patient = {**PATIENT, "vo2_peak_ml_min": 500.0}
    params = {**SHORT, "vo2_auto_resume": False, "hr_ceiling_bpm": 230.0}
    r, _ = make_runner("vo2_control", make_vo2_station("vo2_sa", 2, patient, use_lokomat=False), params, patient, 2,
                       capture=cap)
    r.command("start")
    assert cap.wait_held(20.0), r.status()
    assert r.state.value == "paused"  # the VO2 is back, but nobody resumed
    r.command("abort")
    cap.release()
    assert r.wait(10.0)
    assert not [e for e in cap.events("command") if e.message == "resume"]

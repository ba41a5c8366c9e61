"""aba_gait's results are a pure function of the recorded run (issue 12): ``compute(record)`` called again on the
run's record gives exactly the stored results, reads nothing of the run object, and the simulator's truth is the
labelled ``sim_truth`` block, absent on a real station."""

from __future__ import annotations

import json
from dataclasses import replace
from typing import Any, Mapping, Sequence

import numpy as np
import pytest

from backend.domain.devices.base import Sample
from backend.domain.protocols.aba_gait import AbaGait, compute
from backend.domain.protocols.aba_gait_params import AbaGaitParams, plan_phases
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.record import RunRecord
from backend.domain.runner.runner import SessionRunner
from sim_devices.presets import get

SHORT = {"tare_s": 2.0, "a1_s": 25.0, "b_s": 30.0, "a2_s": 20.0, "rest_phase_s": 5.0}
PATIENT = {"paretic_side": "left", "code": "ndt_patient_1"}
#: what the runner adds to the protocol's results (not compute's)
RUNNER_KEYS = {"force_governor", "loop_timing"}


def session(params: Mapping[str, Any], seed: int = 1, station: Any = None) -> SessionRunner:
    d = AbaGait()
    st = station if station is not None else get("ndt_patient_1").make_station(seed, PATIENT)
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params({**SHORT, **params}), station=st,
                      clock=SimClock(), patient=PATIENT, seed=seed, live_fps=0)
    r.run_blocking()
    return r


def dumped(record: RunRecord) -> str:
    return json.dumps(compute(record).model_dump(mode="json"), sort_keys=True, allow_nan=False)


@pytest.fixture(scope="module")
def visit() -> SessionRunner:
    return session({"visit": "therapist_then_trainer"}, seed=3)


@pytest.fixture(scope="module")
def trainer() -> SessionRunner:
    return session({"guide": "trainer"}, seed=1)


@pytest.mark.parametrize("which", ["visit", "trainer"])
def test_compute_on_the_record_gives_exactly_the_stored_results(which: str, request: pytest.FixtureRequest) -> None:
    r: SessionRunner = request.getfixturevalue(which)
    assert r.state.value == "completed", r.reason
    assert r.record_data is not None and r.results_data is not None
    stored = {k: v for k, v in r.results_data.items() if k not in RUNNER_KEYS}
    assert set(r.results_data) - set(stored) == {"force_governor"}  # SimClock: no loop_timing
    again = json.loads(dumped(r.record_data))
    assert again == stored
    assert dumped(r.record_data) == dumped(r.record_data)  # bit for bit, no NaN (allow_nan=False)
    assert r.results_data["by_guide"] and r.results_data["force_loop"] is not None  # not an empty comparison


def test_compute_reads_the_record_not_the_run(visit: SessionRunner) -> None:
    """The same record without its run gives the same results; a record that lost its last trainer phase
    end gives the results of what it holds (the trainer's block is not analysed, the therapist's is)."""
    rec = visit.record_data
    assert rec is not None
    res = compute(rec)
    assert set(res.by_guide) == {"therapist", "trainer"}
    assert res.profile.source == "this visit's therapist" and res.learned_profile is not None
    assert res.patient_updates == {"models": {"ndt_force_profile": {
        s: res.learned_profile[s].model_dump() for s in ("left", "right")}}}
    cut = [e for e in rec.events if not (e.kind == "phase" and e.data.get("phase") == "A2_tr"
                                         and "reason" in e.data)]
    partial = compute(replace(rec, events=tuple(cut), state="aborted"))
    assert set(partial.by_guide) == {"therapist"} and partial.partial
    assert partial.by_guide["therapist"] == res.by_guide["therapist"]


def test_tracking_is_over_the_trainer_b_after_its_ramp_in_and_before_its_ramp_out(trainer: SessionRunner) -> None:
    rec = trainer.record_data
    assert rec is not None
    res = compute(rec)
    ev = next(e for e in rec.events if e.message.startswith("trainer guiding"))
    a, b = ev.data["window_s"]
    ph = rec.phase("B")
    assert ph is not None and (a, b) == (ph.t_start_s, ph.t_start_s + SHORT["b_s"])
    fr = rec.stream("force_ref")
    inside = (fr.t_s >= a + 5.0) & (fr.t_s <= b - 5.0)
    e = (fr.column("left_force_tared_lb") - fr.column("left_ref_lb"))[inside]
    assert res.force_tracking_samples["left"] == int(np.isfinite(e).sum()) > 500
    assert res.force_tracking_rmse_lb["left"] == pytest.approx(float(np.sqrt(np.nanmean(e * e))), rel=1e-12)
    assert res.force_loop == ev.data["loop"] and res.profile.used is not None
    # the simulator's truth is its own labelled block
    assert res.sim_truth is not None and res.sim_truth["note"] == "from the simulator, never measured"
    assert set(res.sim_truth["plants"]) == {"left", "right"}


def test_a_plan_stored_without_roles_is_rebuilt_from_the_parameters(trainer: SessionRunner) -> None:
    rec = trainer.record_data
    assert rec is not None
    bare = tuple({k: v for k, v in ph.items() if k not in ("role", "guide", "kind")} for ph in rec.plan)
    assert dumped(replace(rec, plan=bare)) == dumped(rec)


def test_phases_are_typed() -> None:
    p = AbaGaitParams(visit="trainer_then_therapist")
    typed = [(ph.name, ph.kind, ph.role, ph.guide) for ph in plan_phases(p)]
    assert typed == [
        ("tare", "tare", None, "none"),
        ("A1_tr", "walk", "A1", "trainer"), ("B_tr", "guided_walk", "B", "trainer"),
        ("A2_tr", "walk", "A2", "trainer"),
        ("rest", "rest", None, "none"),
        ("A1_th", "walk", "A1", "therapist"), ("B_th", "guided_walk", "B", "therapist"),
        ("A2_th", "walk", "A2", "therapist"),
    ]


class RealNdt:
    """The simulated NDT trainer seen as a real station: the same streams and actuators, no ``sim`` hooks (no
    virtual therapist, no truth); ``therapist`` and ``rest`` must not be reached."""

    def __init__(self, seed: int) -> None:
        self._st = get("ndt_patient_1").make_station(seed, PATIENT)
        self.info = self._st.info
        self.rest_calls = 0

    def start(self, t_s: float) -> None:
        self._st.start(t_s)

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        return self._st.read(t_s, period_s)

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        self._st.write(t_s, period_s, commands)

    def safe(self) -> None:
        self._st.safe()

    def stop(self) -> None:
        self._st.stop()

    @property
    def engaged(self) -> bool:
        return self._st.therapist.engaged


def test_on_a_real_station_no_therapist_is_driven_and_there_is_no_truth_block() -> None:
    st = RealNdt(2)
    r = session({"guide": "therapist", "b_s": 20.0}, station=st)
    assert r.state.value == "completed", r.reason
    assert r.sim is None and not st.engaged
    rec = r.record_data
    assert rec is not None and rec.sim_truth is None
    res = r.results_data
    assert res is not None and res["simulator_truth"] is None and res["by_guide"]
    # no intended pull is known of a real therapist: B's force_ref has no reference
    ph = rec.phase("B")
    assert ph is not None and ph.t_end_s is not None
    fr = rec.stream("force_ref").window(ph.t_start_s, ph.t_end_s)
    assert len(fr) > 100 and np.isnan(fr.column("left_ref_lb")).all()
    guiding = next(e for e in rec.events if e.message == "therapist guiding")
    assert guiding.data == {"virtual_therapist": False}


def test_a_record_without_motion_capture_gives_results_without_gait_analysis(visit: SessionRunner) -> None:
    """E.g. a tracker that never delivered: no block analysis and no learnt profile, the rest as recorded."""
    rec = visit.record_data
    assert rec is not None
    res = compute(replace(rec, streams={k: v for k, v in rec.streams.items() if k != "mocap"}))
    assert res.by_guide == {} and res.table_ii is None and res.learned_profile is None
    assert res.force_tracking_samples == compute(rec).force_tracking_samples

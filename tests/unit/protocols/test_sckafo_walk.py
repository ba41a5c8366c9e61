"""sckafo_walk end to end on the simulated orthosis: results of the contract, a pure function of the record,
the force governor's patient limit, and the foot-sensor fault (knees locked, alarm)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.domain.protocols.base import safety_fields
from backend.domain.protocols.sckafo_walk import SckafoWalk, SckafoWalkParams
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets


def run(preset: str = "sckafo_asia_d", seed: int = 3, **params: object) -> SessionRunner:
    pr = presets.get(preset)
    runner = SessionRunner(session_id=1, definition=SckafoWalk(), params=SckafoWalkParams(**params),  # type: ignore[arg-type]
                           station=pr.make_station(seed, dict(pr.patient)), clock=SimClock(), subscribers=[],
                           live_fps=0, seed=seed, patient=dict(pr.patient))
    runner.run_blocking()
    return runner


def test_walk_results_follow_the_contract_and_the_record() -> None:
    runner = run(walk_s=12.0, include_pid=False)
    res = runner.results_data
    assert runner.state.value == "completed" and res is not None
    for kind in ("i_alpha_pd", "pi_lambda"):
        c = res["controllers"][kind]
        assert 0.5 < c["knee_rmse_deg"] < 4.0   # measured 1.9 / 2.3 deg (seed 3, 15 s walks)
        assert [p["part"] for p in c["by_part"]] == ["initial_swing", "mid_swing", "terminal_swing"]
    assert res["phase_detection"]["accuracy"] > 0.8 and 10.0 < res["phase_detection"]["latency_ms"] < 60.0
    lock = res["lock"]
    assert lock["locked_in_swing_s"] < 2.0 and lock["unlocked_in_stance_s"] < 2.0
    assert res["designs"]["pi_lambda"]["ki"] == pytest.approx(90.0, abs=0.1)   # not the printed 86.87
    assert res["gait"]["i_alpha_pd"]["cadence_steps_min"] > 40.0
    # the governor's limit is the protocol's: 0.18 N m/kg x 70 kg at the knee = 5.02 A of motor current
    assert res["force_governor"]["knee_right_v"]["rule"]["limit"] == pytest.approx(0.18 * 70 / (100 * 0.0251))
    rec = runner.record_data
    assert rec is not None
    cur = np.abs(rec.stream("joints").column("current_right_a"))
    assert cur.max() < 5.02 + 0.5
    again = SckafoWalk().compute(rec).model_dump(mode="json")
    stored = {k: v for k, v in res.items() if k != "force_governor"}
    assert json.dumps(again, sort_keys=True) == json.dumps(stored, sort_keys=True)


def test_a_dead_foot_sensor_locks_both_knees_and_raises_an_alarm() -> None:
    runner = run("sckafo_sensor_fault", walk_s=15.0, include_pid=False)
    rec = runner.record_data
    assert rec is not None and "foot_sensor_fault" in runner.results_data["alarms"]  # type: ignore[index]
    t_alarm = [e.t_s for e in rec.events_of("alarm") if e.data.get("code") == "foot_sensor_fault"][0]
    assert 20.0 <= t_alarm < 23.0
    j = rec.stream("joints")
    after = j.t_s > t_alarm + 0.05
    assert np.all(j.column("lock_right")[after] == 1.0) and np.all(j.column("lock_left")[after] == 1.0)


def test_safety_fields() -> None:
    # the limits, the controllers' design and the knee reference's bounds: a clinician's to change (issue 17)
    assert set(safety_fields(SckafoWalkParams)) == {"assist_nm_per_kg", "v_max_v", "rate_v_per_s", "crossover_rad_s",
                                                    "phase_margin_deg", "toe_off_deg", "peak_deg", "extended_deg"}

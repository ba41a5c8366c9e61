"""The worked example of docs/adding_a_protocol.md (speed step on a simulated motor rig), run end to end: the design
step off the loop, the controller slot, the suspender, and results as a pure function of the record, checked
against an independent computation (scipy's step response of the identified model in closed loop) and the
simulator's truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal

from backend.domain.protocols.base import safety_fields
from backend.domain.protocols.examples.speed_step import SpeedStep, SpeedStepParams
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import Document, EventDoc
from backend.domain.runner.runner import SessionRunner
from sim_devices.example_motor.station import MotorRigStation


def run(seed: int = 3, **params: float) -> tuple[SessionRunner, list[Document]]:
    docs: list[Document] = []
    runner = SessionRunner(session_id=1, definition=SpeedStep(), params=SpeedStepParams(**params),
                           station=MotorRigStation(seed), clock=SimClock(), subscribers=[docs.append], live_fps=0,
                           seed=seed)
    runner.run_blocking()
    return runner, docs


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_identifies_the_rig_and_holds_the_step(seed: int) -> None:
    runner, docs = run(seed, step_rad_s=6.0)  # small enough that the PI never meets the current limit
    res = runner.results_data
    assert runner.state.value == "completed" and res is not None and not res["partial"]
    assert res["force_governor"]["current_a"]["engagements"] == 0  # linear: comparable with the ideal loop
    truth = res["simulator_truth"]
    model = res["model"]
    # the bump identifies the rig: a linear model cannot tell Coulomb friction from gain, so the gain it finds is
    # the effective one at the bump's current, (k_t i - tau_c) / (b i); the time constant J / b
    i = SpeedStepParams().bump_current_a
    kt, tau_c, b = truth["torque_constant_nm_a"], truth["coulomb_friction_nm"], truth["viscous_friction_nm_s"]
    effective = (kt * i - tau_c) / (b * i)
    assert model["gain_rad_s_a"] == pytest.approx(effective, rel=0.05)
    assert model["tau_s"] == pytest.approx(truth["time_constant_s"], rel=0.10)
    # independent check: scipy's step response of the identified model under the same PI, in continuous time
    # (the rig adds Coulomb friction, encoder quantisation and a 10 ms sampled loop: tolerances for those)
    k, tau, kp, ki = model["gain_rad_s_a"], model["tau_s"], model["kp_a_s_rad"], model["ki_a_rad"]
    loop = signal.TransferFunction(np.polymul([kp, ki], [k]), np.polyadd(np.polymul([1, 0], [tau, 1]),
                                                                         np.polymul([kp, ki], [k])))
    t = np.linspace(0, 5, 5001)
    _, y = signal.step(loop, T=t)
    rise_expected = t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)]
    overshoot_expected = 100.0 * (y.max() - y[-1]) / y[-1]
    assert res["rise_time_s"] == pytest.approx(rise_expected, rel=0.15)
    assert res["overshoot_pct"] == pytest.approx(overshoot_expected, abs=3.0)
    assert abs(res["steady_state_error_rad_s"]) < 0.5
    designs = [d for d in docs if isinstance(d, EventDoc) and d.kind == "design"]
    assert [d.data["name"] for d in designs] == ["pi"] and designs[0].data["ok"]


def test_results_are_a_pure_function_of_the_record() -> None:
    runner, _ = run(4)
    rec = runner.record_data
    assert rec is not None
    again = SpeedStep().compute(rec).model_dump(mode="json")
    stored = dict(runner.results_data or {})
    assert "force_governor" in stored  # the runner's own block, added to what compute gave
    del stored["force_governor"]
    assert json.dumps(again, sort_keys=True) == json.dumps(stored, sort_keys=True)
    assert rec.phase("step") is not None and [p.name for p in rec.phases] == ["rest", "bump", "spin_down", "step",
                                                                     "coast"]
    assert [p["kind"] for p in rec.plan] == ["rest", "identification", "rest", "control", "rest"]


def test_overspeed_suspends_and_resumes_by_itself() -> None:
    # a bump of 2 A drives the rig towards 100 rad/s: past an overspeed of 40, then the pause lets it slow
    runner, docs = run(5, bump_current_a=2.0, overspeed_rad_s=40.0, bump_s=8.0)
    sus = [d for d in docs if isinstance(d, EventDoc) and d.kind == "suspender"]
    assert sus and sus[0].data["tripped"] is True
    assert any(d.data["tripped"] is False for d in sus)
    states = [d.message for d in docs if isinstance(d, EventDoc) and d.kind == "command"]
    assert "pause" in states and "resume" in states


def test_the_current_limit_is_a_safety_field() -> None:
    assert set(safety_fields(SpeedStepParams)) == {"max_current_a", "overspeed_rad_s"}

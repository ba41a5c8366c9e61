"""No design or fit runs on the control loop's thread, in any phase transition of any protocol (issue 12).

Every protocol's whole session runs under SimClock with the loop guard strict (``tests/conftest.py``): a
design or fit entry point (``@off_loop``) called on the runner's loop thread, not through ``ctx.offload``,
raises ``LoopThreadViolation`` and is recorded in ``loop_guard.violations``, which each test asserts empty.
The unit tests in ``tests/unit/runner/test_loop_guard.py`` show the check can fail.  Durations are shortened
through the protocols' parameters where they allow it.
"""

from __future__ import annotations

from concurrent.futures import Future
from typing import Any, Iterator

import pytest

from backend.domain.protocols.registry import default_registry
from backend.domain.runner import loop_guard
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import EventDoc
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets

REGISTRY = default_registry()
ABA_SHORT = {"tare_s": 2.0, "a1_s": 30.0, "b_s": 20.0, "a2_s": 20.0, "rest_s": 0.0, "rest_phase_s": 5.0}
VO2_PATIENT = {"max_work_rate_w": 98.0, "body_mass_kg": 72.0, "vo2_peak_ml_min": 3456.0}
WORK_RATE_PATIENT = {"max_work_rate_w": 29.0, "body_mass_kg": 102.0}


@pytest.fixture(autouse=True)
def _strict() -> Iterator[None]:
    assert loop_guard.is_strict(), "tests/conftest.py turns the loop guard's strict mode on"
    loop_guard.violations.clear()
    yield
    loop_guard.violations.clear()


def run_session(protocol: str, preset: str, params: dict[str, Any], patient: dict[str, Any] | None = None,
                seed: int = 1) -> tuple[SessionRunner, list[Any]]:
    pr = presets.get(preset)
    record = {**pr.patient, **(patient or {}), "code": preset}
    docs: list[Any] = []
    d = REGISTRY.get(protocol)
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(params),
                      station=pr.make_station(seed, record), clock=SimClock(), patient=record, seed=seed,
                      subscribers=[docs.append], live_fps=0)
    r.run_blocking()
    return r, docs


def assert_clean(r: SessionRunner, docs: list[Any]) -> None:
    """The session completed, went through every phase, and no design or fit ran on its loop thread."""
    assert loop_guard.violations == []
    assert r.state.value == "completed", r.reason
    started = [e.data["phase"] for e in docs if isinstance(e, EventDoc) and e.kind == "phase"
               and e.message.endswith("started")]
    assert started == [p.name for p in r.phases]


@pytest.mark.parametrize(("guide", "visit"), [("trainer", "single"), ("therapist", "single"),
                                              ("trainer", "therapist_then_trainer"),
                                              ("trainer", "trainer_then_therapist")])
def test_aba_gait_designs_and_fits_off_the_loop(guide: str, visit: str) -> None:
    r, docs = run_session("aba_gait", "ndt_patient_1", {**ABA_SHORT, "guide": guide, "visit": visit})
    assert_clean(r, docs)
    res = r.results_data
    assert res is not None
    if guide == "trainer" or visit != "single":
        # the force loop was designed (off the loop) and ran in every trainer B
        assert res["force_loop"] is not None and res["force_tracking_samples"]["left"] > 0
    if visit != "single" or guide == "therapist":
        assert res["by_guide"], res["analysis_errors"]  # the block analyses (gait-event fits) were done


def test_device_check() -> None:
    for preset in ("bench", "ndt_patient_1", "lokomat_s1", "vo2_sa"):
        r, docs = run_session("device_check", preset, {"tare_s": 1.0, "duration_s": 2.0})
        assert_clean(r, docs)


def test_max_effort() -> None:
    params = {"rest_s": 5, "passive_s": 80, "bouts": 2, "bout_s": 10, "bout_settle_s": 4, "recovery_s": 20}
    r, docs = run_session("max_effort", "lokomat_s2", params)
    assert_clean(r, docs)
    assert r.results_data and r.results_data.get("max_work_rate_w")


@pytest.mark.parametrize("protocol", ["set", "iet"])
def test_work_rate_tests(protocol: str) -> None:
    params: dict[str, Any] = {"rest_s": 10, "passive_s": 120, "final_passive_s": 20}
    if protocol == "set":
        params["active_s"] = 60
    else:
        params["max_active_s"] = 60
    r, docs = run_session(protocol, "lokomat_s1", params, WORK_RATE_PATIENT)
    assert_clean(r, docs)
    assert r.results_data and "passive_calibration" in r.results_data


@pytest.mark.slow
def test_vo2_identification_then_control() -> None:
    r, docs = run_session("vo2_identification", "vo2_sa", {"rest_s": 30, "passive_s": 60, "prbs_s": 600,
                                                           "discard_s": 60}, VO2_PATIENT)
    assert_clean(r, docs)
    r, docs = run_session("vo2_control", "vo2_sa", {"rest_s": 30, "passive_s": 60, "armed_s": 60,
                                                   "active_s": 200,
                                                   "square_period_s": 200}, VO2_PATIENT)
    assert_clean(r, docs)


class _SlowJob(Future):  # type: ignore[type-arg]
    """An offloaded job that finishes only after ``polls`` calls of ``done()`` (a worker taking some ticks),
    so that the waiting is exercised under SimClock; ``fail`` makes it raise instead."""

    def __init__(self, fn: Any, args: tuple[Any, ...], polls: int, fail: bool) -> None:
        super().__init__()
        self.fn, self.args, self.polls, self.fail = fn, args, polls, fail

    def _finish(self) -> None:
        if super().done():
            return
        if self.fail:
            self.set_exception(RuntimeError("no design today"))
            return
        with loop_guard.offloaded():
            self.set_result(self.fn(*self.args))

    def done(self) -> bool:
        self.polls -= 1
        if self.polls <= 0:
            self._finish()
        return super().done()

    def result(self, timeout: float | None = None) -> Any:
        self._finish()
        return super().result(timeout)


def _slow_offload(r: SessionRunner, polls: int, fail: Any = lambda fn: False) -> list[str]:
    jobs: list[str] = []

    def offload(fn: Any, *args: Any) -> Future:  # type: ignore[type-arg]
        jobs.append(getattr(fn, "__name__", str(fn)))
        return _SlowJob(fn, args, polls, fail(fn))

    r.offload = offload  # type: ignore[method-assign]
    return jobs


def _aba_runner(params: dict[str, Any]) -> tuple[SessionRunner, list[Any]]:
    pr = presets.get("ndt_patient_1")
    patient = {**pr.patient, "code": "ndt_patient_1"}
    d = REGISTRY.get("aba_gait")
    docs: list[Any] = []
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params({**ABA_SHORT, **params}),
                      station=pr.make_station(1, patient), clock=SimClock(), patient=patient,
                      subscribers=[docs.append], live_fps=0)
    return r, docs


def test_b_waits_for_a_design_that_takes_some_ticks() -> None:
    """As under RealClock: the design is still running when A is due to end; A is held until it is done, B
    then starts with it, and the session completes (the block analyses are the results', from the record)."""
    r, docs = _aba_runner({"guide": "trainer"})
    jobs = _slow_offload(r, polls=5)
    r.run_blocking()
    assert loop_guard.violations == []
    assert r.state.value == "completed", r.reason
    assert "plan_trainer" in jobs  # the force loop's design step (ctx.design, needed by B)
    ended = {e.data["phase"]: e.t_s for e in docs if isinstance(e, EventDoc) and e.kind == "phase"
             and "ended" in e.message}
    a1_due = ABA_SHORT["tare_s"] + ABA_SHORT["a1_s"]
    assert ended["A1"] > a1_due + 2 * r.period_s  # held some ticks for the design
    res = r.results_data
    assert res is not None and res["force_loop"] is not None and res["force_tracking_samples"]["left"] > 0
    assert res["phases"] and res["analysis_errors"] == []


def test_a_failed_design_faults_instead_of_starting_b() -> None:
    r, _ = _aba_runner({"guide": "trainer"})
    _slow_offload(r, polls=3, fail=lambda fn: getattr(fn, "__name__", "") == "plan_trainer")
    r.run_blocking()
    assert r.state.value == "faulted" and "design force_loop failed" in (r.reason or "")
    assert r.phase is None and r.results_data is not None and r.results_data["force_loop"] is None


@pytest.mark.parametrize("protocol", ["fes_identification", "fes_cadence"])
def test_fes_cycling(protocol: str) -> None:
    params: dict[str, Any] = ({"rest_s": 2, "spin_up_s": 4, "prbs_s": 40, "coast_s": 2}
                              if protocol == "fes_identification" else {"rest_s": 2, "track_s": 20})
    r, docs = run_session(protocol, "fes_child_sci_a", params)
    assert_clean(r, docs)


def test_sckafo_walk() -> None:
    r, docs = run_session("sckafo_walk", "sckafo_asia_d", {"walk_s": 10, "rest_s": 3, "include_pid": False})
    assert_clean(r, docs)
    assert {e.data["name"] for e in docs if isinstance(e, EventDoc) and e.kind == "design"} == {"controllers",
                                                                                           "thresholds"}


#: the protocols this module runs (a new protocol must be added here: the test below says so)
COVERED = {"aba_gait", "device_check", "max_effort", "set", "iet", "vo2_identification", "vo2_control",
           "fes_identification", "fes_cadence", "sckafo_walk"}


def test_every_registered_protocol_is_run_under_the_guard() -> None:
    missing = {d.id for d in REGISTRY.all()} - COVERED
    assert not missing, f"add a session of {sorted(missing)} to tests/integration/test_no_design_on_loop.py"

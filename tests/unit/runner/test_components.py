"""Runner-owned components (backend/domain/runner/components.py): controller slots and their claims, estimators,
suspenders with hysteresis and automatic resume, design steps that hold the phase needing them (SimClock)."""

from __future__ import annotations

import os
from typing import Any, Mapping, Sequence

import pytest

from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext
from backend.domain.runner.clocks import RealClock, SimClock
from backend.domain.runner.components import (
    Components,
    ControllerSlot,
    ControlOutput,
    EstimatorSlot,
    Suspender,
)
from backend.domain.runner.documents import Chunk, Document, EventDoc
from backend.domain.runner.runner import SessionRunner
from tests.unit.runner.motor_station import MotorStation


class Params(ProtocolParams):
    target_rad_s: float = 10.0
    protocol_writes_claimed: bool = False
    suspend_at: float | None = None
    design_s: float = 0.0


class SpeedEstimate:
    """The newest encoder reading as an estimate (a derived stream)."""

    def update(self, t_s: float, samples: Sequence[Sample]) -> Mapping[str, float] | None:
        vals = [s.values["speed_rad_s"] for s in samples if s.stream == "encoder"]
        return {"speed_rad_s": vals[-1]} if vals else None


class PLaw:
    """A proportional law on the estimate (a pure step object: no clock, no I/O)."""

    def __init__(self, ctx: RunContext, target: float, gain: float = 0.5) -> None:
        self.ctx, self.target, self.gain, self.steps = ctx, target, gain, 0

    def step(self, t_s: float) -> ControlOutput:
        self.steps += 1
        y = self.ctx.estimate("speed").get("speed_rad_s", 0.0)
        e = self.target - y
        return ControlOutput({"voltage_v": 2.0 + self.gain * e}, {"error_rad_s": e, "p_v": self.gain * e})


class Run(ProtocolRun):
    control_rate_hz = 100.0

    def __init__(self, p: Params, slots: tuple[ControllerSlot, ...]) -> None:
        self.p, self.slots = p, slots
        self.law: PLaw | None = None
        self.design_result: Any = None

    def components(self) -> Components:
        sus = ()
        if self.p.suspend_at is not None:
            sus = (Suspender("overspeed", "encoder.speed_rad_s", "ceil", self.p.suspend_at, 2.0,
                             resume_after_s=0.5, unit="rad/s"),)
        spec = StreamSpec("speed_est", 100.0, (ChannelSpec("speed_rad_s", "rad/s", -1e3, 1e3),))
        est = EstimatorSlot("speed", spec, SpeedEstimate())
        return Components(controllers=self.slots, estimators=(est,), suspenders=sus)

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "prepare" and self.p.design_s > 0:
            ctx.design("slow_design", lambda: ctx.t_s, needed_by="control")
        if phase.name == "control" and self.slots:
            self.law = PLaw(ctx, self.p.target_rad_s)
            ctx.engage("speed", self.law)

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        if self.p.protocol_writes_claimed and t_s > 0.5:
            return {"voltage_v": 1.0}
        if self.p.suspend_at is not None:
            return {"voltage_v": 12.0}  # drives the motor past the suspender's ceiling
        return {}


class Proto(ProtocolDefinition[Params]):
    id = "components_test"
    title = "components"
    Params = Params

    def __init__(self, slots: tuple[ControllerSlot, ...] = ()) -> None:
        self.slots = slots
        self.run: Run | None = None

    def phases(self, params: Params) -> list[Phase]:
        return [Phase("prepare", "Prepare", 1.0), Phase("control", "Control", 2.0)]

    def create_run(self, params: Params, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        self.run = Run(params, self.slots)
        return self.run


SLOT = ControllerSlot("speed", ("voltage_v",), rate_hz=50.0,
                      terms=(ChannelSpec("error_rad_s", "rad/s", -1e3, 1e3), ChannelSpec("p_v", "V", -1e3, 1e3)))


def make(params: Params, slots: tuple[ControllerSlot, ...] = (SLOT,),
         **kw: Any) -> tuple[SessionRunner, list[Document], MotorStation]:
    docs: list[Document] = []
    station = MotorStation()
    runner = SessionRunner(session_id=1, definition=Proto(slots), params=params, station=station,
                           clock=SimClock(), subscribers=[docs.append], live_fps=0, **kw)
    return runner, docs, station


def test_two_claims_on_one_actuator_are_refused_at_creation() -> None:
    twice = (SLOT, ControllerSlot("other", ("voltage_v",)))
    with pytest.raises(ValueError, match="claimed twice"):
        make(Params(), twice)
    with pytest.raises(ValueError, match="lacks"):
        make(Params(), (ControllerSlot("ghost", ("torque_nm",)),))


def test_slot_writes_safe_value_until_engaged_then_its_law_at_its_rate_and_records_terms() -> None:
    runner, docs, station = make(Params())
    runner.run_blocking()
    assert runner.state.value == "completed"
    before = [v for t, v in station.writes if t < 1.0]
    assert before and all(v == 0.0 for v in before)  # the safe value while no law is engaged
    law = runner.run.law  # type: ignore[attr-defined]
    assert law is not None
    # 2 s of control at 50 Hz (every other 100 Hz tick): 100 steps, not 200
    assert law.steps == 100
    during = [v for t, v in station.writes if t >= 1.0]
    assert len(set(during)) > 10 and any(abs(v - 2.0) > 0.1 for v in during)
    terms = [d for d in docs if isinstance(d, Chunk) and d.stream == "ctrl_speed"]
    assert sum(len(c.t_s) for c in terms) == 100
    est = [d for d in docs if isinstance(d, Chunk) and d.stream == "speed_est"]
    assert sum(len(c.t_s) for c in est) > 250
    engaged = [d for d in docs if isinstance(d, EventDoc) and d.kind == "controller"]
    assert engaged and engaged[0].message == "controller speed engaged"
    # the run's record has the terms too: what compute(record) reads
    rec = runner.record_data
    assert rec is not None and len(rec.stream("ctrl_speed")) == 100
    assert rec.stream("ctrl_speed").column("p_v").tolist() == pytest.approx(
        [0.5 * e for e in rec.stream("ctrl_speed").column("error_rad_s").tolist()])


def test_protocol_writing_a_claimed_actuator_faults_the_session() -> None:
    runner, _, station = make(Params(protocol_writes_claimed=True))
    runner.run_blocking()
    assert runner.state.value == "faulted"
    assert "claimed by controller" in (runner.reason or "")
    assert station.voltage == 0.0


def test_suspender_pauses_then_resumes_by_itself_after_the_signal_is_back_below_its_resume_level() -> None:
    runner, docs, station = make(Params(suspend_at=20.0), slots=(), max_duration_s=20.0)
    runner.run_blocking()
    events = [(d.t_s, d.kind, d.data) for d in docs if isinstance(d, EventDoc)]
    trips = [t for t, k, d in events if k == "suspender" and d.get("tripped")]
    clears = [t for t, k, d in events if k == "suspender" and d.get("tripped") is False]
    pauses = [t for t, k, d in events if k == "command" and d.get("suspender") and "reason" in d
              and not d["reason"].endswith("cleared")]
    resumes = [t for t, k, d in events if k == "command" and str(d.get("reason", "")).endswith("cleared")]
    assert len(trips) >= 2 and len(clears) >= 1 and pauses and resumes
    # resumed only after >= 0.5 s with the speed at or below 2 rad/s (hysteresis: 20 suspends, 2 resumes)
    rec = runner.record_data
    assert rec is not None
    enc = rec.stream("encoder")
    for t_clear in clears:
        w = enc.window(t_clear - 0.5, t_clear)
        assert w.column("speed_rad_s").max() <= 2.0
    # the motor stayed safe while paused: no 12 V write between a trip and the next resume
    t_trip, t_res = trips[0], resumes[0]
    assert all(v == 0.0 for t, v in station.writes if t_trip + 0.02 < t < t_res)


def test_suspender_holds_inside_its_hysteresis_band_and_refuses_a_band_on_the_wrong_side() -> None:
    sus = Suspender("s", "encoder.speed_rad_s", "ceil", 20.0, 2.0, resume_after_s=0.0)
    assert sus.observe(0.0, 25.0) == "trip"
    assert sus.observe(0.1, 10.0) is None  # inside the hysteresis band: still holding
    assert sus.observe(0.2, 1.0) == "clear"
    with pytest.raises(ValueError, match="hysteresis"):
        Suspender("bad", "a.b", "ceil", 10.0, 12.0)
    with pytest.raises(ValueError, match="hysteresis"):
        Suspender("bad", "a.b", "floor", 10.0, 8.0)


def test_design_step_runs_off_the_loop_and_is_recorded() -> None:
    runner, docs, _ = make(Params(design_s=0.1))
    runner.run_blocking()
    designs = [d for d in docs if isinstance(d, EventDoc) and d.kind == "design"]
    assert [d.data["name"] for d in designs] == ["slow_design"] and designs[0].data["ok"] is True
    assert runner.state.value == "completed"



class Level:
    """An estimator whose level rises 0..6 and falls again, once a second (as VO2 averaged over 20 s)."""

    def update(self, t_s: float, samples: Sequence[Sample]) -> Mapping[str, float] | None:
        k = round(t_s * 100)
        return {"level": float(min(k // 100, 12 - k // 100))} if k % 100 == 0 else None


class EstimatedRun(ProtocolRun):
    control_rate_hz = 100.0

    def components(self) -> Components:
        spec = StreamSpec("avg", 1.0, (ChannelSpec("level", "1", -1e3, 1e3, role="estimate"),))
        return Components(estimators=(EstimatorSlot("avg", spec, Level()),),
                          suspenders=(Suspender("level", "avg.level", "ceil", 5.0, 2.0, resume_after_s=0.0),))


def test_a_suspender_watches_an_estimate_which_goes_on_while_paused() -> None:
    class D(Proto):
        def create_run(self, params: Params, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
            return EstimatedRun()

        def phases(self, params: Params) -> list[Phase]:
            return [Phase("only", "Only", 9.0)]

    docs: list[Document] = []
    runner = SessionRunner(session_id=1, definition=D(), params=Params(), station=MotorStation(), clock=SimClock(),
                           subscribers=[docs.append], live_fps=0, max_duration_s=60.0)
    runner.run_blocking()
    sus = [(d.t_s, d.data["tripped"]) for d in docs if isinstance(d, EventDoc) and d.kind == "suspender"]
    assert sus == [(pytest.approx(6.0), True), (pytest.approx(10.0), False)]  # 6 > 5 trips, 2 <= 2 clears
    assert runner.state.value == "completed"
    # the phase ran its 9 s of running time: 6 s, then 4 s paused, then 3 s more
    assert runner.t_s == pytest.approx(13.0, abs=0.02)
    rec = runner.record_data
    assert rec is not None and rec.stream("avg").column("level").tolist()[:13] == [0, 1, 2, 3, 4, 5, 6, 5, 4, 3,
                                                                                    2, 1, 0]


class IsolatedRun(ProtocolRun):
    """Under RealClock, its design step runs in the session's design process: another pid."""

    control_rate_hz = 100.0
    design_process = True

    def __init__(self) -> None:
        self.fut: Any = None

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "prepare":
            self.fut = ctx.design("pid", os.getpid, needed_by="control", isolate=True)


def test_an_isolated_design_runs_in_the_sessions_design_process_under_realclock() -> None:
    class D(Proto):
        def create_run(self, params: Params, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
            self.run_obj = IsolatedRun()
            return self.run_obj

        def phases(self, params: Params) -> list[Phase]:
            return [Phase("prepare", "Prepare", 0.05), Phase("control", "Control", 0.05)]

    d = D()
    docs: list[Document] = []
    runner = SessionRunner(session_id=1, definition=d, params=Params(), station=MotorStation(), clock=RealClock(),
                           subscribers=[docs.append], live_fps=0)
    runner.command("start")
    assert runner.wait(60)
    assert runner.state.value == "completed", runner.reason
    assert d.run_obj.fut.result() != os.getpid()  # not this process: no GIL shared with the loop
    designs = [e for e in docs if isinstance(e, EventDoc) and e.kind == "design"]
    assert [e.data["name"] for e in designs] == ["pid"] and designs[0].data["ok"]
    # the phase before `needed_by` waited for the design (a spawned process takes longer than 0.05 s to start)
    control_start = next(e.t_s for e in docs if isinstance(e, EventDoc) and e.kind == "phase"
                         and e.data.get("phase") == "control" and "index" in e.data)
    assert control_start >= 0.05


class Oscillating:
    """A level that crosses a ceiling of 5 every 4 s: 0, 8, 0, 8, ... (held for 2 s each)."""

    def update(self, t_s: float, samples: Sequence[Sample]) -> Mapping[str, float] | None:
        k = round(t_s * 100)
        return {"level": 8.0 if (k // 200) % 2 else 0.0} if k % 50 == 0 else None


class OscillatingRun(ProtocolRun):
    control_rate_hz = 100.0

    def components(self) -> Components:
        spec = StreamSpec("osc", 2.0, (ChannelSpec("level", "1", -1e3, 1e3, role="estimate"),))
        return Components(estimators=(EstimatorSlot("osc", spec, Oscillating()),),
                          suspenders=(Suspender("osc", "osc.level", "ceil", 5.0, 2.0, resume_after_s=0.5,
                                                max_auto_resumes=2),))


def test_after_its_automatic_resumes_a_suspender_leaves_the_resume_to_a_person() -> None:
    class D(Proto):
        def create_run(self, params: Params, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
            return OscillatingRun()

        def phases(self, params: Params) -> list[Phase]:
            return [Phase("only", "Only", 60.0)]

    docs: list[Document] = []
    runner = SessionRunner(session_id=1, definition=D(), params=Params(), station=MotorStation(), clock=SimClock(),
                           subscribers=[docs.append], live_fps=0, max_duration_s=40.0)
    runner.run_blocking()
    resumes = [e for e in docs if isinstance(e, EventDoc) and e.kind == "command" and e.message == "resume"]
    assert len(resumes) == 2  # the limit: then it stays paused
    cleared = [e.message for e in docs if isinstance(e, EventDoc) and e.kind == "suspender"
               and e.data["tripped"] is False]
    assert "a person resumes (after 2 automatic resumes)" in cleared[2] and len(cleared) > 3
    assert runner.state.value == "aborted" and runner.reason == "maximal session duration reached"
    with pytest.raises(ValueError, match="max_auto_resumes"):
        Suspender("bad", "a.b", "ceil", 5.0, 2.0, max_auto_resumes=-1)


def test_a_simulated_session_has_a_maximal_duration_even_when_none_is_given() -> None:
    runner, _, _ = make(Params())  # phases of 1 s and 2 s
    assert runner.max_duration_s == pytest.approx(3.0 * 3.0 + 600.0)


def test_a_suspender_does_not_resume_a_session_a_person_paused_meanwhile() -> None:
    """A person resumes and pauses again while the suspender's own resume is queued: the session stays paused
    (a person paused it, a person resumes) and the record shows no resume the loop did not apply."""
    class D(Proto):
        def create_run(self, params: Params, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
            return OscillatingRun()

        def phases(self, params: Params) -> list[Phase]:
            return [Phase("only", "Only", 60.0)]

    docs: list[Document] = []
    runner: SessionRunner

    def person_between(doc: Document) -> None:
        docs.append(doc)
        # the first clearing: queued ahead of the suspender's resume, which the loop puts right after this event
        if isinstance(doc, EventDoc) and doc.kind == "suspender" and doc.data["tripped"] is False \
                and sum(1 for d in docs if isinstance(d, EventDoc) and d.kind == "suspender"
                        and d.data["tripped"] is False) == 1:
            runner._commands.put(("resume", 7, {}))
            runner._commands.put(("pause", 7, {}))

    runner = SessionRunner(session_id=1, definition=D(), params=Params(), station=MotorStation(), clock=SimClock(),
                           subscribers=[person_between], live_fps=0, max_duration_s=12.0)
    runner.run_blocking()
    commands = [(e.message, e.user_id, bool(e.data.get("suspender"))) for e in docs
                if isinstance(e, EventDoc) and e.kind == "command"]
    assert commands[:3] == [("pause", None, True), ("resume", 7, False), ("pause", 7, False)], commands
    assert ("resume", None, True) not in commands  # the suspender's resume was dropped, and not recorded
    assert runner.reason == "maximal session duration reached"


def test_the_final_state_goes_out_before_the_loop_leaves_its_priority() -> None:
    """The end state (an e-stop's "aborted") is sent while the loop thread still runs at the loop's priority:
    ``on_loop_end`` (the session process drops to ordinary scheduling there) comes after it, and the results
    after that."""
    from backend.domain.runner.documents import RunStop, StateDoc

    class D(Proto):
        def create_run(self, params: Params, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
            return OscillatingRun()

        def phases(self, params: Params) -> list[Phase]:
            return [Phase("only", "Only", 60.0)]

    order: list[str] = []

    def sub(doc: Document) -> None:
        if isinstance(doc, StateDoc) and doc.state == "aborted":
            order.append("state")
        elif isinstance(doc, RunStop):
            order.append("results")

    runner = SessionRunner(session_id=1, definition=D(), params=Params(), station=MotorStation(), clock=SimClock(),
                           subscribers=[sub], live_fps=0, max_duration_s=2.0,
                           on_loop_end=lambda: order.append("loop end"))
    runner.run_blocking()
    assert order == ["state", "loop end", "results"], order

"""Runner: lifecycle, multi-rate scheduling, watchdog, e-stop, fault latch, command limits (SimClock unless noted)."""

from __future__ import annotations

import threading
import time
from typing import Any, Mapping, Sequence

import pytest
from pydantic import Field

from backend.domain.devices.base import Sample, StationInfo
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext, Task
from backend.domain.runner.clocks import RealClock, SimClock
from backend.domain.runner.documents import Chunk, EventDoc, RunStop, StateDoc
from backend.domain.runner.lifecycle import LifecycleError, SessionState
from backend.domain.runner.runner import SessionRunner, StationLatched
from backend.domain.runner.supervisor import SafetySupervisor
from tests.unit.runner.motor_station import MotorStation


class SpeedParams(ProtocolParams):
    target_rad_s: float = Field(20.0, ge=-50, le=50)
    hold_s: float = Field(2.0, gt=0, le=60)
    fault_at_s: float | None = None
    fault_kind: str = "silent"


class SpeedRun(ProtocolRun):
    """Proportional-integral speed control with a 10 Hz supervisory task counting its calls."""

    control_rate_hz = 200.0

    def __init__(self, params: SpeedParams) -> None:
        self.p = params
        self.integral = 0.0
        self.speed = 0.0
        self.task_calls: list[float] = []
        self.steps = 0
        self.phase_starts: list[tuple[str, float]] = []
        self.stopped_with: str | None = None
        self.speed_at_end: dict[str, float] = {}

    def tasks(self):  # noqa: ANN201
        return [Task("supervise", 10.0, lambda t, ctx: self.task_calls.append(t))]

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self.phase_starts.append((phase.name, ctx.t_s))

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        self.speed_at_end[phase.name] = self.speed

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        self.steps += 1
        for s in samples:
            self.speed = s.values["speed_rad_s"]
        if self.p.fault_at_s is not None and t_s >= self.p.fault_at_s:
            ctx.station.inject_fault("encoder", self.p.fault_kind)
        target = self.p.target_rad_s if ctx.phase.name == "hold" else 0.0
        err = target - self.speed
        self.integral += err / self.control_rate_hz
        return {"voltage_v": 0.05 * err + 2.0 * self.integral}

    def on_stop(self, ctx: RunContext, state: str) -> None:
        self.stopped_with = state

    def results(self, ctx: RunContext) -> dict[str, Any]:
        return {"final_speed_rad_s": self.speed, "steps": self.steps}


class SpeedProtocol(ProtocolDefinition):
    id = "speed_test"
    title = "speed"
    Params = SpeedParams

    def __init__(self) -> None:
        self.last_run: SpeedRun | None = None

    def phases(self, params: ProtocolParams) -> list[Phase]:
        return [Phase("rest", "Rest", 0.5), Phase("hold", "Hold", params.hold_s), Phase("manual", "Manual", None)]

    def create_run(self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        self.last_run = SpeedRun(params)
        return self.last_run


def make(params: dict | None = None, clock=None, station=None, **kw):  # noqa: ANN001, ANN003, ANN201
    definition = SpeedProtocol()
    docs: list = []
    station = station or MotorStation(1)
    r = SessionRunner(session_id=7, definition=definition, params=definition.parse_params(params or {}),
                      station=station, clock=clock or SimClock(), subscribers=[docs.append], **kw)
    return r, definition, station, docs


def run_in_thread(r: SessionRunner) -> None:
    r.command("start")


def test_phases_run_in_order_and_manual_phase_waits_for_advance() -> None:
    r, d, station, docs = make({"hold_s": 1.0})
    r.command("start")
    deadline = time.monotonic() + 10
    while r.phase is None or r.phase.name != "manual":
        assert time.monotonic() < deadline
        time.sleep(0.001)
    # a manual phase has no duration: the session keeps running until advanced
    t_before = r.t_s
    time.sleep(0.05)
    assert r.state == SessionState.RUNNING and r.t_s > t_before
    r.command("advance", user_id=3)
    assert r.wait(5)
    assert r.state == SessionState.COMPLETED
    names = [n for n, _ in d.last_run.phase_starts]
    assert names == ["rest", "hold", "manual"]
    assert d.last_run.phase_starts[1][1] == pytest.approx(0.5, abs=1e-9)
    assert d.last_run.phase_starts[2][1] == pytest.approx(1.5, abs=1e-9)
    # the controller reached its target during hold (closed loop through the simulated motor)
    assert d.last_run.stopped_with == "completed"
    advance = [x for x in docs if isinstance(x, EventDoc) and x.kind == "command" and x.message == "advance"]
    assert advance and advance[0].user_id == 3
    assert isinstance(docs[-1], RunStop) and docs[-1].state == "completed"
    assert station.writes[-1][1] == 0.0 or station.safe_times  # actuators safe at the end


def test_controller_tracks_target_through_simulated_plant() -> None:
    r, d, station, _ = make({"hold_s": 3.0, "target_rad_s": 20.0})
    r.command("start")
    while r.phase is None or r.phase.name != "manual":
        time.sleep(0.001)
        assert not r.done
    r.command("abort")
    r.wait(5)
    speed_at_end_of_hold = d.last_run.speed_at_end["hold"]
    assert speed_at_end_of_hold == pytest.approx(20.0, abs=0.5)


def test_multi_rate_task_runs_at_its_rate() -> None:
    r, d, _, _ = make({"hold_s": 1.5})
    r.command("start")
    while r.phase is None or r.phase.name != "manual":
        time.sleep(0.001)
    r.command("advance")
    r.wait(5)
    calls = d.last_run.task_calls
    gaps = {round(b - a, 9) for a, b in zip(calls, calls[1:])}
    assert gaps == {0.1}
    assert calls[0] == 0.0


def test_task_rate_must_divide_control_rate() -> None:
    definition = SpeedProtocol()

    class Bad(SpeedRun):
        def tasks(self):  # noqa: ANN202
            return [Task("odd", 7.0, lambda t, ctx: None)]

    definition.create_run = lambda params, station, patient: Bad(params)  # type: ignore[method-assign]
    with pytest.raises(ValueError, match="does not divide"):
        SessionRunner(session_id=1, definition=definition, params=definition.parse_params({}),
                      station=MotorStation(), clock=SimClock())


def test_pause_freezes_phase_time_and_holds_actuators_safe() -> None:
    r, d, station, _ = make({"hold_s": 30.0})
    r.command("start")
    while r.phase is None or r.phase.name != "hold" or r.phase_elapsed_s < 1.0:
        time.sleep(0.001)
    r.command("pause")
    while r.state != SessionState.PAUSED:
        time.sleep(0.001)
    elapsed = r.phase_elapsed_s
    t_pause = r.t_s
    time.sleep(0.05)
    assert r.phase_elapsed_s == elapsed  # phase clock frozen
    assert r.t_s > t_pause  # session time (and sensing) goes on
    with station.lock:
        paused_writes = [v for t, v in station.writes if t > t_pause + 0.01]
    assert paused_writes and all(v == 0.0 for v in paused_writes)
    with pytest.raises(LifecycleError):
        r.command("pause")
    r.command("resume")
    while r.state != SessionState.RUNNING:
        time.sleep(0.001)
    r.command("abort", reason="test over")
    r.wait(5)
    assert r.state == SessionState.ABORTED and r.reason == "test over"


@pytest.mark.parametrize("command", ["pause", "resume", "advance"])
def test_commands_refused_before_start(command: str) -> None:
    r, *_ = make()
    with pytest.raises(LifecycleError):
        r.command(command)


def test_commands_refused_after_end() -> None:
    r, *_ = make({"hold_s": 0.5})
    r.command("start")
    r.command("abort")
    r.wait(5)
    for command in ("start", "pause", "resume", "advance", "abort"):
        with pytest.raises(LifecycleError):
            r.command(command)


def test_watchdog_faults_a_silent_stream_within_two_periods() -> None:
    r, d, station, docs = make({"hold_s": 5.0, "fault_at_s": 1.0, "fault_kind": "silent"})
    r.command("start")
    assert r.wait(5)
    assert r.state == SessionState.FAULTED
    assert r.reason.startswith("watchdog")
    # 100 Hz stream: limit = 2 periods + one 5 ms control period = 25 ms after the last sample before 1.0 s
    assert 1.0 < r.t_s <= 1.0 + 0.025 + 0.005 + 1e-9
    assert station.safe_times, "actuators must be made safe"
    assert any(isinstance(x, EventDoc) and x.kind == "alarm" for x in docs)
    # the fault latches: commands stay safe until re-armed
    assert r.supervisor.limit({"voltage_v": 10.0}, 0.005) == {"voltage_v": 0.0}
    r.supervisor.rearm()
    assert r.supervisor.limit({"voltage_v": 10.0}, 0.005)["voltage_v"] > 0


def test_out_of_range_value_faults() -> None:
    r, *_ = make({"hold_s": 5.0, "fault_at_s": 0.7, "fault_kind": "out_of_range"})
    r.command("start")
    r.wait(5)
    assert r.state == SessionState.FAULTED and "out_of_range" in r.reason


def test_isolated_dropouts_do_not_trip_the_watchdog() -> None:
    station = MotorStation(2)
    station.timing.dropout_p = 0.2  # 20 % lost, never two in a row
    r, *_ = make({"hold_s": 20.0}, station=station)
    r.command("start")
    while r.phase is None or r.phase.name != "manual":
        time.sleep(0.001)
        assert not r.done, r.reason
    r.command("abort")
    r.wait(5)
    assert r.state == SessionState.ABORTED
    assert station.timing.dropped > 250


def test_latched_supervisor_refuses_start() -> None:
    station = MotorStation()
    sup = SafetySupervisor(station.info, 0.005)
    from backend.domain.runner.supervisor import Fault

    sup.trip(Fault("estop", "e-stop"))
    r, *_ = make(station=station, supervisor=sup)
    with pytest.raises(StationLatched):
        r.command("start")


def test_command_limits_clamp_and_rate_limit() -> None:
    station = MotorStation()
    sup = SafetySupervisor(station.info, 0.001)
    assert sup.limit({"voltage_v": 100.0}, 0.001) == {"voltage_v": 1.0}  # 1000 V/s * 1 ms
    for _ in range(20):
        out = sup.limit({"voltage_v": 100.0}, 0.001)
    assert out == {"voltage_v": 12.0}  # then the range
    # NaN -> safe, rate-limited
    assert sup.limit({"voltage_v": float("nan")}, 0.001)["voltage_v"] == pytest.approx(11.0)
    with pytest.raises(ValueError):
        sup.limit({"nonexistent": 1.0}, 0.001)


def test_estop_makes_actuators_safe_within_one_control_period_realtime() -> None:
    """RealClock: press e-stop from another thread while the motor is driven; the station is safe at once and the
    loop writes only safe commands from its next tick on."""
    r, d, station, docs = make({"hold_s": 30.0, "target_rad_s": 30.0}, clock=RealClock())
    r.command("start")
    while r.phase is None or r.phase.name != "hold" or r.phase_elapsed_s < 0.3:
        time.sleep(0.005)
    with station.lock:
        assert station.voltage != 0.0
    t_press = r.t_s
    r.estop(user_id=9)
    assert station.voltage == 0.0  # from the caller's thread, immediately
    assert r.wait(2)
    assert r.state == SessionState.ABORTED and r.reason == "estop"
    late_writes = [(t, v) for t, v in station.writes if t > t_press + r.period_s + 1e-9]
    assert all(v == 0.0 for _, v in late_writes)
    assert r.t_s - t_press <= 2 * r.period_s + 0.01  # the loop ended at its next tick(s)
    assert [x for x in docs if isinstance(x, StateDoc)][-1].state == "aborted"


def test_chunks_carry_every_sample_once() -> None:
    r, d, station, docs = make({"hold_s": 12.0})
    r.command("start")
    while r.phase is None or r.phase.name != "manual":
        time.sleep(0.001)
    r.command("advance")
    r.wait(5)
    enc = [x for x in docs if isinstance(x, Chunk) and x.stream == "encoder"]
    times = [t for c in enc for t in c.t_s]
    assert len(times) == station.timing.emitted
    assert times == sorted(times) and len(set(times)) == len(times)
    cmds = [x for x in docs if isinstance(x, Chunk) and x.stream == "commands"]
    assert sum(len(c.t_s) for c in cmds) == len(station.writes)


class FitRun(SpeedRun):
    """Holds the ``hold`` phase on until a slow computation, offloaded at the phase's end, is done."""

    def __init__(self, params: SpeedParams, fit_s: float) -> None:
        super().__init__(params)
        self.fit_s = fit_s
        self.future = None
        self.fit_thread: str | None = None
        self.asked_at: float | None = None
        self.result_at_end: float | None = None

    def _fit(self) -> float:
        self.fit_thread = threading.current_thread().name
        t_end = time.perf_counter() + self.fit_s
        x = 0.0
        while time.perf_counter() < t_end:  # pure Python: holds the GIL as a model fit's bookkeeping does
            x += 1.0
        return x

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        if phase.name != "hold":
            return True
        if self.future is None:
            self.asked_at = ctx.t_s
            self.future = ctx.offload(self._fit)
        return self.future.done()

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        super().on_phase_end(phase, ctx)
        if phase.name == "hold":
            self.result_at_end = self.future.result()


class FitProtocol(SpeedProtocol):
    id = "fit_test"

    def __init__(self, fit_s: float) -> None:
        super().__init__()
        self.fit_s = fit_s

    def phases(self, params: ProtocolParams) -> list[Phase]:
        return [Phase("rest", "Rest", 0.2), Phase("hold", "Hold", params.hold_s), Phase("after", "After", 0.3)]

    def create_run(self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        self.last_run = FitRun(params, self.fit_s)
        return self.last_run


def test_offload_under_simclock_runs_at_once_and_the_phase_ends_on_time() -> None:
    d = FitProtocol(0.01)
    r = SessionRunner(session_id=8, definition=d, params=d.parse_params({"hold_s": 0.5}), station=MotorStation(1),
                      clock=SimClock())
    r.run_blocking()
    run = d.last_run
    assert r.state == SessionState.COMPLETED
    assert run.fit_thread == threading.current_thread().name  # deterministic: in the loop's own thread
    assert run.result_at_end > 0
    assert [n for n, _ in run.phase_starts] == ["rest", "hold", "after"]
    assert run.phase_starts[2][1] == pytest.approx(0.7, abs=1e-9)  # no hold: 0.2 + 0.5
    assert "loop_timing" not in r.results_data  # simulated time has no deadlines


def test_offload_under_realclock_holds_the_phase_without_stalling_the_loop() -> None:
    fit_s = 0.4
    d = FitProtocol(fit_s)
    r = SessionRunner(session_id=9, definition=d, params=d.parse_params({"hold_s": 0.3}), station=MotorStation(1),
                      clock=RealClock())
    r.command("start")
    assert r.wait(10)
    run = d.last_run
    assert r.state == SessionState.COMPLETED
    assert run.fit_thread.startswith("session-9-worker")
    assert run.result_at_end > 0
    # the hold phase lasted its 0.3 s plus the fit's wall time (the patient keeps walking; the data are kept)
    hold_started, after_started = run.phase_starts[1][1], run.phase_starts[2][1]
    assert after_started - hold_started >= 0.3 + fit_s - 0.02
    # the loop kept its ticks while the worker computed: every 5 ms tick ran, none stalled for the fit (a fit in
    # the loop's thread makes one tick ~400 ms late; the bound leaves room for this VM's own pauses, up to tens of ms)
    during = r.lateness_s[int((hold_started + 0.3) * 200): int(after_started * 200)]
    assert len(during) >= int(fit_s * 200) - 2
    # half the fit's time: a fit in the loop thread would make one tick the whole fit late; a loaded machine's own
    # pauses (up to ~0.1 s at load average 15) stay below it
    assert max(during) < 0.5 * fit_s, f"a tick was {max(during) * 1e3:.1f} ms late while the fit ran"
    # the results carry the loop's own account of its deadlines
    timing = r.results_data["loop_timing"]
    assert timing["ticks"] == len(r.lateness_s) and timing["period_ms"] == 5.0
    assert timing["lateness_max_ms"] == round(max(r.lateness_s) * 1e3, 3)
    assert timing["missed_deadlines"] == sum(1 for x in r.lateness_s if x > 0.005)


def test_a_person_advancing_a_held_phase_waits_for_the_fit_too() -> None:
    d = FitProtocol(0.3)
    r = SessionRunner(session_id=10, definition=d, params=d.parse_params({"hold_s": 30.0}),
                      station=MotorStation(1), clock=RealClock())
    r.command("start")
    deadline = time.monotonic() + 5
    while r.phase is None or r.phase.name != "hold":
        assert time.monotonic() < deadline
        time.sleep(0.005)
    r.command("advance", user_id=4)
    time.sleep(0.1)
    assert r.phase.name == "hold"  # the fit is still running
    deadline = time.monotonic() + 5
    while r.phase.name == "hold":
        assert time.monotonic() < deadline
        time.sleep(0.005)
    assert r.phase.name == "after" and d.last_run.result_at_end > 0
    assert r.wait(5) and r.state == SessionState.COMPLETED


def _watched(jitter_s: float) -> SafetySupervisor:
    from backend.domain.devices.base import ChannelSpec, StationInfo, StreamSpec

    spec = StreamSpec("mocap", 100.0, (ChannelSpec("x_mm", "mm", -5000.0, 5000.0),), timestamp_jitter_s=jitter_s)
    sup = SafetySupervisor(StationInfo("jittery", "a 100 Hz stream whose stamps jitter", (spec,), ()), 0.001)
    sup.start(0.0)
    return sup


def test_one_dropped_sample_with_jittered_stamps_does_not_trip_a_1khz_watchdog() -> None:
    """The sample before the dropped one stamped 1.3 ms early (2.6 SD of a 0.5 ms jitter): the gap the watchdog sees
    is 2 periods + 1.2 ms, over the 2 periods + 1 ms a 1 kHz loop allowed before; the stamps' jitter is allowed for
    now (aba_gait at 1 kHz faulted on 2 of 3 seeds in fast simulation, "mocap silent for 21 ms (limit 21 ms)")."""
    from backend.domain.devices.base import Sample

    nominal = [k * 0.010 + 1e-4 for k in range(4)]  # sample 2 is dropped; 3 is read at the tick after its instant
    stamps = {0: nominal[0], 1: nominal[1] - 0.0013, 3: nominal[3]}

    def replay(sup: SafetySupervisor) -> list[object]:
        faults = []
        for tick in range(0, 32):
            t = tick * 0.001
            due = [i for i in stamps if nominal[i] <= t and (tick == 0 or nominal[i] > t - 0.001)]
            faults.append(sup.observe([Sample("mocap", stamps[i], {"x_mm": 1.0}) for i in due], t))
        return [f for f in faults if f is not None]

    assert replay(_watched(0.0))  # the same samples trip a watchdog that allows no jitter (as before)
    sup = _watched(0.0005)
    assert replay(sup) == []
    # a stream that does go silent is still caught: 2 periods + 1 tick + 8 SD of the jitter after its last stamp
    last = stamps[3]
    tripped = None
    for tick in range(32, 80):
        f = sup.observe([], tick * 0.001)
        if f is not None:
            tripped = tick * 0.001
            break
    assert tripped is not None and f is not None and f.code == "watchdog"
    assert tripped - last == pytest.approx(0.020 + 0.001 + 8 * 0.0005, abs=0.0011)


def test_without_declared_jitter_the_watchdog_limit_is_two_periods_and_a_tick() -> None:
    from backend.domain.devices.base import Sample

    sup = _watched(0.0)
    assert sup.observe([Sample("mocap", 0.0, {"x_mm": 1.0})], 0.0) is None
    assert sup.observe([], 0.021) is None
    f = sup.observe([], 0.0215)
    assert f is not None and f.code == "watchdog" and "limit 21 ms" in f.message

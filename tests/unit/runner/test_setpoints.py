"""Live set points (issue 16: the clinician's "throttle"): a value the protocol declares with its bounds and unit,
checked in the caller's thread, queued, handed to the run's ``on_setpoint`` at the next tick on the loop thread,
recorded as a ``command`` event with the user and shown in the live frames (SimClock, deterministic: the set point
is queued from inside a tick, so "the next tick" is known exactly)."""

from __future__ import annotations

import threading
from typing import Any, Callable, Mapping, Sequence

import pytest
from pydantic import Field

from backend.domain.devices.base import Sample, StationInfo
from backend.domain.protocols.base import (
    Phase,
    ProtocolDefinition,
    ProtocolParams,
    ProtocolRun,
    RunContext,
    SetPoint,
    SetpointRejected,
)
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import EventDoc
from backend.domain.runner.lifecycle import LifecycleError, SessionState
from backend.domain.runner.runner import SessionRunner
from tests.unit.runner.motor_station import MotorStation

PERIOD_S = 0.01


class LevelParams(ProtocolParams):
    level_v: float = Field(1.0, ge=0.0, le=5.0)
    with_setpoint: bool = True


class LevelRun(ProtocolRun):
    """Writes the set point as the motor voltage; ``at_tick`` lets a test act from inside a tick."""

    control_rate_hz = 1.0 / PERIOD_S

    def __init__(self, p: LevelParams) -> None:
        self.level = p.level_v
        self.stepped: list[tuple[float, float]] = []
        self.applied: list[tuple[float, str, float, str]] = []
        self.at_tick: Callable[[float], None] | None = None

    def on_setpoint(self, name: str, value: float, ctx: RunContext) -> None:
        self.applied.append((ctx.t_s, name, value, threading.current_thread().name))
        self.level = value

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        self.stepped.append((t_s, self.level))
        if self.at_tick is not None:
            self.at_tick(t_s)
        return {"voltage_v": self.level}


class LevelProtocol(ProtocolDefinition[LevelParams]):
    id = "level_test"
    title = "level"
    Params = LevelParams

    def __init__(self) -> None:
        self.last_run: LevelRun | None = None

    def phases(self, params: LevelParams) -> list[Phase]:
        return [Phase("hold", "Hold", 2.0)]

    def setpoints(self, params: LevelParams) -> Sequence[SetPoint]:
        return (SetPoint("level_v", "Level", "V", 0.0, 4.0, params.level_v),) if params.with_setpoint else ()

    def create_run(self, params: LevelParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        self.last_run = LevelRun(params)
        return self.last_run


def make(**params: Any) -> tuple[SessionRunner, LevelProtocol, list[Any]]:
    d = LevelProtocol()
    docs: list[Any] = []
    r = SessionRunner(session_id=3, definition=d, params=d.parse_params(params), station=MotorStation(1),
                      clock=SimClock(), subscribers=[docs.append], live_fps=0)
    return r, d, docs


def test_a_set_point_reaches_the_run_at_the_next_tick_on_the_loop_thread() -> None:
    r, d, docs = make()
    run = d.last_run
    assert run is not None
    sent: list[float] = []

    def at_tick(t: float) -> None:
        if not sent and t >= 0.5 - 1e-9:
            r.command("setpoint", 9, setpoint="level_v", value=2.5)
            sent.append(t)
            assert run.applied == []  # queued, not called from the caller's thread

    run.at_tick = at_tick
    r.command("start")
    assert r.wait(10)
    assert r.state == SessionState.COMPLETED
    (t_sent,) = sent
    ((t_applied, name, value, thread),) = run.applied
    assert t_applied == pytest.approx(t_sent + PERIOD_S, abs=1e-9) and (name, value) == ("level_v", 2.5)
    assert thread == "session-3" != threading.current_thread().name  # the loop's thread
    before = [lvl for t, lvl in run.stepped if t <= t_sent + 1e-9]
    after = [lvl for t, lvl in run.stepped if t >= t_applied - 1e-9]
    assert set(before) == {1.0} and set(after) == {2.5}
    ev = [x for x in docs if isinstance(x, EventDoc) and x.kind == "command" and x.message.startswith("setpoint")]
    assert len(ev) == 1
    assert ev[0].message == "setpoint level_v = 2.5 V" and ev[0].user_id == 9
    assert ev[0].data == {"setpoint": "level_v", "value": 2.5} and ev[0].t_s == pytest.approx(t_applied)
    assert r._live["setpoints"] == [{"name": "level_v", "title": "Level", "unit": "V", "low": 0.0, "high": 4.0,
                                     "initial": 1.0, "value": 2.5}]


@pytest.mark.parametrize(("name", "value", "field", "match"), [
    ("level_v", 4.5, "value", r"within 0-4 V \(got 4.5\)"),
    ("level_v", -0.1, "value", "within 0-4 V"),
    ("level_v", float("nan"), "value", "finite"),
    ("level_v", True, "value", "finite number"),
    ("speed", 1.0, "name", r"no live set point 'speed' \(accepted: level_v\)"),
])
def test_a_set_point_outside_its_bounds_or_unknown_is_refused_and_never_queued(
        name: str, value: float, field: str, match: str) -> None:
    r, d, docs = make()
    run = d.last_run
    assert run is not None
    refused: list[SetpointRejected] = []

    def at_tick(t: float) -> None:
        if not refused and t >= 0.5 - 1e-9:
            with pytest.raises(SetpointRejected, match=match) as exc:
                r.command("setpoint", 9, setpoint=name, value=value)
            refused.append(exc.value)

    run.at_tick = at_tick
    r.run_blocking()
    assert refused and refused[0].field == field
    assert run.applied == [] and {lvl for _, lvl in run.stepped} == {1.0}
    assert not [x for x in docs if isinstance(x, EventDoc) and x.message.startswith("setpoint")]


def test_a_protocol_without_set_points_refuses_every_name() -> None:
    r, d, _ = make(with_setpoint=False)
    assert "setpoints" not in r._live  # nothing in the live frames either
    run = d.last_run
    assert run is not None
    errors: list[str] = []

    def at_tick(t: float) -> None:
        if not errors:
            try:
                r.command("setpoint", None, setpoint="level_v", value=1.0)
            except SetpointRejected as exc:
                errors.append(str(exc))

    run.at_tick = at_tick
    r.run_blocking()
    assert errors == ["no live set point 'level_v' (accepted: none with these parameters)"]


def test_a_set_point_needs_a_running_or_paused_session() -> None:
    r, _, _ = make()
    with pytest.raises(LifecycleError, match="cannot setpoint a session that is created"):
        r.command("setpoint", None, setpoint="level_v", value=1.0)
    r.run_blocking()
    with pytest.raises(LifecycleError, match="completed"):
        r.command("setpoint", None, setpoint="level_v", value=1.0)

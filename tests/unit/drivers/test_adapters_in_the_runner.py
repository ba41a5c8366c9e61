"""The adapters under the real session runner (SimClock, fake transports): a session completes on an FTMS
ergometer; a machine stopped by its safety key, a silent machine and a stimulator error each fault the session
with the device's safe state written first."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from backend.domain.control.fes_stimulation import current_actuator, pulse_width_actuator
from backend.domain.devices.base import Sample, StationInfo
from backend.domain.devices.station_config import StationConfig
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.lifecycle import SessionState
from backend.domain.runner.runner import SessionRunner
from backend.drivers.ble.ftms import make_ftms_station
from backend.drivers.sciencemode.station import make_sciencemode_station
from tests.unit.drivers.fakes import FakeBle, FakeClock, ftms_accept_all
from tests.unit.drivers.test_ftms_station import ERGO_KIND
from tests.unit.drivers.test_sciencemode import FES_TRIKE, FakeRehaStim, frame


class HoldParams(ProtocolParams):
    pass


class HoldRun(ProtocolRun):
    control_rate_hz = 50.0

    def __init__(self, commands: Mapping[str, float]) -> None:
        self.commands = dict(commands)
        self.seen = 0

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        self.seen += len(samples)
        return self.commands

    def results(self, ctx: RunContext) -> dict[str, Any]:
        return {"samples": self.seen}


class Hold(ProtocolDefinition):
    id = "hold_test"
    title = "hold"
    Params = HoldParams

    def __init__(self, commands: Mapping[str, float]) -> None:
        self.commands = commands

    def phases(self, params: ProtocolParams) -> list[Phase]:
        return [Phase("hold", "Hold", 2.0)]

    def create_run(self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        return HoldRun(self.commands)


class NotifyingBike(FakeBle):
    """An ergometer that sends an Indoor Bike Data notification (200 W) at every read, until ``silent_after``
    reads, and its status ``status`` at read ``status_at``."""

    def __init__(self, silent_after: int = 10**9, status_at: int = -1, status: bytes = b"\x03") -> None:
        super().__init__(ftms_accept_all)
        self.reads = 0
        self.silent_after = silent_after
        self.status_at = status_at
        self.status = status

    def check(self) -> None:
        super().check()
        self.reads += 1
        if self.reads == self.status_at:
            self.notify(0x2ADA, self.status)
        if self.reads < self.silent_after and uuid_data in self.subs:
            self.notify(0x2AD2, bytes.fromhex("44 00 c4 09 b4 00 c8 00"))


uuid_data = "00002ad2-0000-1000-8000-00805f9b34fb"


def run(station: Any, commands: Mapping[str, float]) -> SessionRunner:
    d = Hold(commands)
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params({}), station=station, clock=SimClock())
    r.command("start")
    assert r.wait(20)
    return r


def bike_station(t: FakeBle) -> Any:
    config = StationConfig(name="Ergo 1", kind="ergo", driver="ftms",
                           options={"machine": "indoor_bike", "rate_hz": 5.0})  # this fake notifies every read
    return make_ftms_station(config, ERGO_KIND, {}, transport=t, clock=FakeClock())


def test_session_completes_on_an_ergometer() -> None:
    t = NotifyingBike()
    r = run(bike_station(t), {"target_work_rate_w": 100.0})
    assert r.state == SessionState.COMPLETED, r.reason
    cp = t.cp_writes()
    assert cp[:3] == [b"\x00", b"\x07", bytes.fromhex("05 64 00")]
    assert bytes.fromhex("08 01") in cp[3:], "the session's end made the machine safe (Stop)"


def test_safety_key_faults_the_session() -> None:
    t = NotifyingBike(status_at=20)
    r = run(bike_station(t), {"target_work_rate_w": 100.0})
    assert r.state == SessionState.FAULTED and "safety key" in (r.reason or "")
    assert bytes.fromhex("08 01") in t.cp_writes()


def test_silent_ergometer_is_the_watchdog_fault() -> None:
    t = NotifyingBike(silent_after=20)
    r = run(bike_station(t), {"target_work_rate_w": 100.0})
    assert r.state == SessionState.FAULTED and (r.reason or "").startswith("watchdog"), r.reason
    assert bytes.fromhex("08 01") in t.cp_writes()


def test_stimulator_electrode_error_faults_the_session_and_zeroes_the_current() -> None:
    class Failing(FakeRehaStim):
        def write(self, data: bytes) -> None:
            super().write(data)
            if sum(1 for r in self.received if r[1] == 32) == 30:
                self.outbox += frame(99, 38, [0xFE])  # Stimulation Error: electrode error

    dev = Failing()
    kind = StationInfo("fes_stim", "stimulator", tuple(s for s in FES_TRIKE.streams if s.name == "stim"),
                       tuple(a for a in FES_TRIKE.actuators if a.name.startswith("stim_")))
    st = make_sciencemode_station(StationConfig(name="Stim", kind="fes_stim", driver="sciencemode",
                                                options={"min_update_interval_s": 0.0}), kind, {},
                                  transport=dev, clock=FakeClock(step=0.001), sleep=lambda _s: None)
    qa, qw = current_actuator("quadriceps", "left"), pulse_width_actuator("quadriceps", "left")
    r = run(st, {qa: 20.0, qw: 200.0})
    assert r.state == SessionState.FAULTED and "electrode error" in (r.reason or ""), r.reason
    updates = [p for n, c, p in dev.received if c == 32]
    assert any(p[3] == 20 for p in updates), "stimulation was delivered before the fault"
    assert updates[-1] == [0, 0, 0, 0] * 6, "the last update zeroed every channel"

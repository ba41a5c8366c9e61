"""Force governor (issue 11, finding 5): commands shrink near the patient's limit, a stiff plant is not driven
past it, nothing changes far below it; the runner records what the governor did and asks the protocol before
advancing."""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import pytest

from backend.domain.devices.base import (
    ActuatorSpec,
    ChannelSpec,
    PatientLimit,
    Sample,
    StationInfo,
    StreamSpec,
)
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import Chunk, EventDoc
from backend.domain.runner.force_governor import ForceGovernor
from backend.domain.runner.lifecycle import LifecycleError
from backend.domain.runner.runner import CommandRefused, SessionRunner
from backend.domain.runner.supervisor import SafetySupervisor

GAIN_LB_PER_KHZ = 5.0
LIMIT_LB = 20.0

ROPE = ActuatorSpec("rope_khz", "kHz", -10.0, 10.0, 0.0, None, patient_channels=("cell.force_lb",),
                    patient_limit=40.0, gain_per_unit=GAIN_LB_PER_KHZ)
TORQUE = ActuatorSpec("knee_nm", "N m", -60.0, 60.0, 0.0, None, patient_channels=("joint.torque_nm",),
                      patient_limit=50.0, gain_per_unit=1.0, one_sided=False)
#: a future FES station: stimulation current (mA) acting on the patient through the evoked knee torque
STIM = ActuatorSpec("stim_ma", "mA", 0.0, 100.0, 0.0, None, patient_channels=("joint.torque_nm",),
                    patient_limit=30.0, gain_per_unit=None)
SPEED = ActuatorSpec("belt_m_s", "m/s", 0.0, 1.0, 0.0, None)
INFO = StationInfo(
    "rig", "test rig",
    (StreamSpec("cell", 100.0, (ChannelSpec("force_lb", "lb", -5.0, 100.0),)),
     StreamSpec("joint", 100.0, (ChannelSpec("torque_nm", "N m", -200.0, 200.0),))),
    (ROPE, TORQUE, STIM, SPEED),
)


def sup_with(reading: Mapping[str, float], limits: Sequence[PatientLimit] = ()) -> SafetySupervisor:
    sup = SafetySupervisor(INFO, 0.01)
    sup.start(0.0)
    sup.declare_patient_limits(limits)
    samples = []
    if "force_lb" in reading:
        samples.append(Sample("cell", 0.0, {"force_lb": reading["force_lb"]}))
    if "torque_nm" in reading:
        samples.append(Sample("joint", 0.0, {"torque_nm": reading["torque_nm"]}))
    sup.observe(samples, 0.0)
    return sup


def settle(sup: SafetySupervisor, commands: Mapping[str, float], ticks: int = 60) -> dict[str, float]:
    """The supervisor's answer after ``ticks`` periods of 10 ms at the same reading (the band's scale rises at
    ``ADMIT_RISE_PER_S``: 0.5 s from nothing admitted to all)."""
    out: dict[str, float] = {}
    for _ in range(ticks):
        out = sup.limit(commands, 0.01)
    return out


def test_no_effect_far_below_the_limit() -> None:
    sup = sup_with({"force_lb": 2.0, "torque_nm": 3.0}, [PatientLimit("rope_khz", LIMIT_LB)])
    out = settle(sup, {"rope_khz": 3.0, "knee_nm": -12.0, "stim_ma": 40.0, "belt_m_s": 0.5})
    assert out == {"rope_khz": 3.0, "knee_nm": -12.0, "stim_ma": 40.0, "belt_m_s": 0.5}
    assert all(v == 1.0 for v in sup.governor.admitted.values())


@pytest.mark.parametrize(("force", "expected"), [(15.0, 3.0), (16.0, 3.0), (17.0, 2.25), (18.0, 1.5),
                                                 (19.0, 0.75), (20.0, 0.0), (25.0, 0.0)])
def test_command_shrinks_linearly_in_the_band_below_the_limit(force: float, expected: float) -> None:
    # band = 20 % of 20 lb = 4 lb: full command up to 16 lb, zero (the safe value) at 20 lb and above
    sup = sup_with({"force_lb": force}, [PatientLimit("rope_khz", LIMIT_LB)])
    assert settle(sup, {"rope_khz": 3.0})["rope_khz"] == pytest.approx(expected)
    assert sup.governor.admitted["rope_khz"] == pytest.approx(expected / 3.0)


def test_hard_cap_of_the_commands_contribution() -> None:
    sup = sup_with({"force_lb": 0.0}, [PatientLimit("rope_khz", LIMIT_LB)])
    assert settle(sup, {"rope_khz": 10.0})["rope_khz"] == pytest.approx(LIMIT_LB / GAIN_LB_PER_KHZ)
    # lowering the force (paying out rope) is never limited
    assert settle(sup, {"rope_khz": -10.0})["rope_khz"] == -10.0


def test_offset_band_and_device_ceiling_of_a_declaration() -> None:
    # the reading minus the tare offset is what counts; the band is the protocol's
    sup = sup_with({"force_lb": 19.0}, [PatientLimit("rope_khz", LIMIT_LB, band=2.0, offset=1.0)])
    assert settle(sup, {"rope_khz": 2.0})["rope_khz"] == pytest.approx(2.0 * (20.0 - 18.0) / 2.0)
    # a declared limit above the device's ceiling is taken at the ceiling (40 lb)
    sup = sup_with({"force_lb": 0.0}, [PatientLimit("rope_khz", 100.0)])
    assert sup.governor.rules["rope_khz"].limit == 40.0
    # no declaration: the device's own ceiling applies
    sup = sup_with({"force_lb": 39.0})
    assert sup.governor.rules["rope_khz"].source == "device"
    assert settle(sup, {"rope_khz": 1.0})["rope_khz"] == pytest.approx(1.0 * (40.0 - 39.0) / 8.0)


def test_no_reading_yet_means_no_contribution() -> None:
    sup = sup_with({}, [PatientLimit("rope_khz", LIMIT_LB)])
    out = settle(sup, {"rope_khz": 2.0, "stim_ma": 20.0})
    assert out == {"rope_khz": 0.0, "knee_nm": 0.0, "stim_ma": 0.0, "belt_m_s": 0.0}
    assert sup.governor.reading["rope_khz"] is None


def test_two_sided_torque_limits_the_direction_it_pushes() -> None:
    sup = sup_with({"torque_nm": -45.0}, [PatientLimit("knee_nm", 50.0, band=10.0)])
    out = settle(sup, {"knee_nm": -20.0})
    assert out["knee_nm"] == pytest.approx(-20.0 * (50.0 - 45.0) / 10.0)  # pushing further negative: shrunk
    assert settle(sup, {"knee_nm": 20.0})["knee_nm"] == 20.0  # back towards zero: free
    assert settle(sup, {"knee_nm": -60.0})["knee_nm"] >= -50.0  # and capped at limit / gain


def test_generic_stimulation_current_is_governed_by_its_evoked_torque() -> None:
    sup = sup_with({"torque_nm": 27.0}, [PatientLimit("stim_ma", 30.0, band=6.0)])
    assert settle(sup, {"stim_ma": 60.0})["stim_ma"] == pytest.approx(60.0 * 3.0 / 6.0)
    assert sup.governor.rules["stim_ma"].cap is None  # current -> torque is not proportional: no cap


def test_bad_declarations_are_refused() -> None:
    gov = ForceGovernor(INFO)
    with pytest.raises(ValueError, match="cannot be governed"):
        gov.declare([PatientLimit("belt_m_s", 1.0)])
    with pytest.raises(ValueError, match="no channel"):
        gov.declare([PatientLimit("rope_khz", 10.0, channels=("cell.nope",))])
    with pytest.raises(ValueError, match="positive"):
        gov.declare([PatientLimit("rope_khz", math.nan)])
    with pytest.raises(ValueError, match="band"):
        gov.declare([PatientLimit("rope_khz", 10.0, band=20.0)])


def _drive(plant: str, seconds: float = 5.0) -> list[float]:
    """A controller that wants 2x the limit (integral action, no own limit) on a rope plant: ``stiff`` follows
    the command at once (force = gain x u, the true gain at the spec's bound), ``fast`` with a 20 ms lag, both
    with the supervisor's rate limit off.  Returns the force at every 100 Hz tick."""
    sup = SafetySupervisor(INFO, 0.01)
    sup.start(0.0)
    sup.declare_patient_limits([PatientLimit("rope_khz", LIMIT_LB)])
    force, u_req, forces = 0.0, 0.0, []
    for k in range(int(seconds * 100)):
        t = k * 0.01
        sup.observe([Sample("cell", t, {"force_lb": force}), Sample("joint", t, {"torque_nm": 0.0})], t)
        u_req += 0.5 * (2 * LIMIT_LB - force) * 0.01 * 10  # winds up: the target is never reached
        u = sup.limit({"rope_khz": u_req}, 0.01)["rope_khz"]
        target = GAIN_LB_PER_KHZ * u
        force = target if plant == "stiff" else force + (target - force) * (1 - math.exp(-0.01 / 0.02))
        forces.append(force)
    return forces


@pytest.mark.parametrize("plant", ["stiff", "fast"])
def test_no_overrun_on_a_stiff_plant(plant: str) -> None:
    forces = _drive(plant)
    assert max(forces) <= LIMIT_LB + 1e-9
    assert max(forces) > 0.8 * LIMIT_LB  # it does pull: the governor limits, it does not just switch off


# -- through the runner --------------------------------------------------------------------------------------
class StiffRig:
    """The rope of ``INFO`` on a stiff plant (force = 5 lb/kHz x command, no lag), load cell at 100 Hz."""

    info = INFO

    def __init__(self) -> None:
        self.u = 0.0
        self.max_force = 0.0
        self.forces: list[float] = []

    def start(self, t_s: float) -> None: ...

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        f = GAIN_LB_PER_KHZ * self.u
        self.max_force = max(self.max_force, f)
        self.forces.append(f)
        return [Sample("cell", t_s, {"force_lb": f}), Sample("joint", t_s, {"torque_nm": 0.0})]

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        self.u = commands["rope_khz"]

    def safe(self) -> None:
        self.u = 0.0

    def stop(self) -> None: ...


class PullParams(ProtocolParams):
    pull_khz: float = 10.0
    limit_lb: float = LIMIT_LB


class PullRun(ProtocolRun):
    """Asks for a constant, far too strong pull in phase ``pull``; declares the patient's limit; refuses "next
    phase" out of ``warmup`` until 1 s has passed."""

    control_rate_hz = 100.0

    def __init__(self, p: PullParams) -> None:
        self.p = p
        self.phase = "warmup"

    def patient_limits(self) -> list[PatientLimit]:
        return [PatientLimit("rope_khz", self.p.limit_lb)]

    def advance_refusal(self, phase: Phase, next_phase: Phase | None, ctx: RunContext) -> str | None:
        if phase.name == "warmup" and ctx.t_s < 1.0:
            return f"pull needs 1 s of warm-up: {ctx.t_s:.1f} s done"
        return None

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self.phase = phase.name

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        return {"rope_khz": self.p.pull_khz if self.phase == "pull" else 0.0}


class Pull(ProtocolDefinition):
    id = "pull"
    title = "pull"
    Params = PullParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        return [Phase("warmup", "warm-up", None), Phase("pull", "pull", 3.0)]

    def create_run(self, params: ProtocolParams, station: StationInfo,
                   patient: Mapping[str, object]) -> ProtocolRun:
        assert isinstance(params, PullParams)
        return PullRun(params)


def test_runner_governs_records_and_reports() -> None:
    docs: list[object] = []
    rig = StiffRig()
    d = Pull()
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params({}), station=rig, clock=SimClock(),
                      subscribers=[docs.append], live_fps=0)

    class AdvanceAt:
        """Press "next phase" at 0.5 s (refused) and at 1.5 s (accepted), from inside the loop's read."""

        def __init__(self) -> None:
            self.refusal: str | None = None

        def __call__(self, t: float) -> None:
            if abs(t - 0.5) < 1e-9:
                with pytest.raises(CommandRefused) as exc:
                    r.command("advance", 7)
                assert isinstance(exc.value, LifecycleError)  # the API answers it with 409
                self.refusal = str(exc.value)
            elif abs(t - 1.5) < 1e-9:
                r.command("advance", 7)

    hook = AdvanceAt()
    read = rig.read
    rig.read = lambda t, p: (hook(t), read(t, p))[1]  # type: ignore[method-assign]
    r.run_blocking()
    assert hook.refusal == "pull needs 1 s of warm-up: 0.5 s done"
    assert r.state.value == "completed"
    assert rig.max_force <= LIMIT_LB + 1e-9  # 10 kHz on 5 lb/kHz would be 50 lb
    # capped at limit / gain on the first tick, then the band holds it just under the limit without chattering
    assert max(rig.forces) == pytest.approx(LIMIT_LB)
    settled = rig.forces[-150:-50]
    assert 0.75 * LIMIT_LB < min(settled) and max(settled) - min(settled) < 0.1 * LIMIT_LB
    gov = [c for c in docs if isinstance(c, Chunk) and c.stream == "governor"]
    assert gov and gov[0].n_channels == 3  # rope, knee torque, stimulation
    admitted = [v for c in gov for v in c.values[0::3]]
    assert min(admitted) < 0.5 and max(admitted) == 1.0
    events = [e for e in docs if isinstance(e, EventDoc)]
    assert any(e.kind == "alarm" and e.data["code"] == "force_governor" and "rope_khz" in e.message
               for e in events)
    assert any(e.kind == "setting" and "force governor: rope_khz <= 20" in e.message for e in events)
    summary = r.results_data["force_governor"]["rope_khz"]  # type: ignore[index]
    assert summary["engagements"] >= 1 and summary["engaged_s"] == pytest.approx(3.0, abs=0.05)
    assert summary["lowest_admitted"] == 0.0 and summary["rule"]["source"] == "protocol"


def test_lokomat_gait_speed_is_governed_by_the_drive_forces() -> None:
    """The Lokomat's orthosis drives act on the legs at the gait speed: near the drive-force ceiling (1200 N,
    band from 960 N) the governor slows the gait, at the speed's own rate limit."""
    from sim_devices.lokomat.station import DRIVE_FORCE_CEILING_N
    from sim_devices.presets import get

    info = get("lokomat_s1").make_station(1, {}).info
    spec = info.actuator("gait_speed_m_s")
    assert spec.patient_limit == DRIVE_FORCE_CEILING_N and len(spec.patient_channels) == 4
    sup = SafetySupervisor(info, 0.01)
    sup.start(0.0)
    forces = {c.split(".")[1]: 100.0 for c in spec.patient_channels}
    values = {c.name: 0.0 for c in info.stream("orthosis").channels}
    speed = 0.0
    for k in range(1000):  # 10 s: up to 0.5 m/s at 0.1 m/s^2, then a drive force near the ceiling
        if k == 600:
            forces["right_knee_force_n"] = -1100.0  # magnitude counts: (1200 - 1100) / 240 of the speed
        sup.observe([Sample("orthosis", k * 0.01, {**values, **forces})], k * 0.01)
        speed = sup.limit({"gait_speed_m_s": 0.5, "target_work_rate_w": 0.0, "estimate_work_rate_w": 0.0,
                           "estimate_visible": 0.0}, 0.01)["gait_speed_m_s"]
        if k == 599:
            assert speed == pytest.approx(0.5)
    assert speed == pytest.approx(0.5 * 100.0 / 240.0)

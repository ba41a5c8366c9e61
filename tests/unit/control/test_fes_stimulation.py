"""FES stimulation safety (backend/domain/control/fes_stimulation.py, issue 16 item 2): one test per rule, each
failing if its rule is removed.

The pattern rules (windows, ramps, mirror, advance) are pure functions; the central clamps, the stale-angle
stop and the pause / fault / e-stop stops are checked in sessions run by the real SessionRunner on the simulated
trike (sim_devices/fes_trike) with a probe protocol whose stimulation law is either the real one or a rogue one
that writes whatever it likes (the "unclamped path")."""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pytest

from backend.domain.control.fes_stimulation import (
    CRANK_ESTIMATE,
    DEFAULT_WINDOWS_DEG,
    DEVICE_MAX_CURRENT_MA,
    CrankEstimator,
    CrankReading,
    StimulationLaw,
    StimulationSettings,
    channels,
    crank_reading,
    current_actuator,
    pulse_width_actuator,
    stim_actuators,
    stim_patient_limits,
    stimulation_commands,
    window_for,
    window_gain,
)
from backend.domain.devices.base import PatientLimit, Sample, StationInfo
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.components import Components, ControllerSlot, ControlOutput, EstimatorSlot
from backend.domain.runner.record import RunRecord
from backend.domain.runner.runner import SessionRunner
from sim_devices.fes_trike.rider import RiderParams
from sim_devices.fes_trike.station import FesTrikeStation

SETTINGS = StimulationSettings({"quadriceps": 50.0, "hamstrings": 40.0, "gluteals": 45.0},
                               {"quadriceps": 300.0, "hamstrings": 250.0, "gluteals": 300.0},
                               max_current_ma=60.0, max_pulse_width_us=350.0)


def _inside(angle: float, start: float, end: float) -> bool:
    return (angle - start) % 360.0 < (end - start) % 360.0


# -- rule 1: windows, ramps; mirrored legs; rule 2: advance --------------------------------------------------------
def test_no_stimulation_outside_the_windows() -> None:
    for angle in np.arange(0.0, 360.0, 1.0):
        cmds = stimulation_commands(float(angle), 0.0, SETTINGS)
        for m, side in channels():
            start, end = window_for(m, side)
            if not _inside(float(angle), start, end):
                assert cmds[current_actuator(m, side)] == 0.0, (m, side, angle)
                assert cmds[pulse_width_actuator(m, side)] == 0.0, (m, side, angle)
    # and inside, mid-window, the set values
    mid = stimulation_commands(DEFAULT_WINDOWS_DEG["hamstrings"][0] + 50.0, 0.0, SETTINGS)
    assert mid[current_actuator("hamstrings", "left")] == 40.0
    assert mid[pulse_width_actuator("hamstrings", "left")] == 250.0


def test_ramps_at_the_window_edges() -> None:
    assert window_gain(290.0, 290.0, 60.0, 15.0) == 0.0
    assert window_gain(297.5, 290.0, 60.0, 15.0) == pytest.approx(0.5)
    assert window_gain(305.0, 290.0, 60.0, 15.0) == 1.0
    assert window_gain(52.5, 290.0, 60.0, 15.0) == pytest.approx(0.5)
    assert window_gain(60.0, 290.0, 60.0, 15.0) == 0.0
    start = DEFAULT_WINDOWS_DEG["quadriceps"][0]
    currents = [stimulation_commands(start + d, 0.0, SETTINGS)[current_actuator("quadriceps", "left")]
                for d in (1.0, 5.0, 10.0, 20.0)]
    assert currents == sorted(currents) and currents[0] < 5.0 and currents[-1] == 50.0


def test_the_right_leg_is_the_left_mirrored() -> None:
    for m in DEFAULT_WINDOWS_DEG:
        (a, b), (c, d) = window_for(m, "left"), window_for(m, "right")
        assert (c - a) % 360 == 180.0 and (d - b) % 360 == 180.0
    for angle in (0.0, 33.0, 150.0, 300.0):
        left = stimulation_commands(angle, 0.0, SETTINGS)
        right = stimulation_commands(angle + 180.0, 0.0, SETTINGS)
        for m in DEFAULT_WINDOWS_DEG:
            assert left[current_actuator(m, "left")] == right[current_actuator(m, "right")]


def test_the_window_advances_with_cadence() -> None:
    start = DEFAULT_WINDOWS_DEG["quadriceps"][0]
    before = start - 10.0                   # 10 deg before the window
    ch = current_actuator("quadriceps", "left")
    assert stimulation_commands(before, 0.0, SETTINGS)[ch] == 0.0
    # 40 rpm = 240 deg/s; advance 0.1 s = 24 deg: 10 deg before the window is 14 deg inside it
    assert stimulation_commands(before, 40.0, SETTINGS)[ch] > 0.0


def _constant(reading: CrankReading) -> Callable[[], CrankReading]:
    return lambda: reading


def test_nothing_is_stimulated_while_the_crank_is_stalled() -> None:
    """Rule 6: mid-window, fresh angle, but a stalled crank: no stimulation; turning: stimulation."""
    angle = DEFAULT_WINDOWS_DEG["hamstrings"][0] + 50.0
    for rpm, expected in ((0.0, 0.0), (3.0, 0.0), (-10.0, 0.0), (20.0, 40.0)):
        law = StimulationLaw(SETTINGS, _constant(CrankReading(angle, rpm, 1.0)))
        out = law.step(1.01)
        assert out.commands[current_actuator("hamstrings", "left")] == expected, rpm


# -- sessions on the simulated trike ------------------------------------------------------------------------------
class ProbeParams(ProtocolParams):
    duration_s: float = 6.0


Hook = Callable[[float, RunContext], None]


class ProbeRun(ProtocolRun):
    control_rate_hz = 50.0

    def __init__(self, law: Callable[[RunContext], Any], limits: Sequence[PatientLimit], hook: Hook | None) -> None:
        self.law, self.limits, self.hook = law, limits, hook

    def components(self) -> Components:
        return Components(controllers=(ControllerSlot("stimulation", tuple(stim_actuators())),),
                          estimators=(EstimatorSlot("crank", CRANK_ESTIMATE, CrankEstimator()),))

    def patient_limits(self) -> Sequence[PatientLimit]:
        return self.limits

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        ctx.engage("stimulation", self.law(ctx))

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        if self.hook is not None:
            self.hook(t_s, ctx)
        return {"throttle_v": 3.5}


class Probe(ProtocolDefinition[ProbeParams]):
    id = "fes_probe"
    title = "FES safety probe (tests only)"
    Params = ProbeParams

    def __init__(self, law: Callable[[RunContext], Any], limits: Sequence[PatientLimit] = (),
                 hook: Hook | None = None) -> None:
        self.law, self.limits, self.hook = law, limits, hook

    def phases(self, params: ProbeParams) -> list[Phase]:
        return [Phase("stim", "Stimulation", params.duration_s)]

    def create_run(self, params: ProbeParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        return ProbeRun(self.law, self.limits, self.hook)


def real_law(ctx: RunContext) -> StimulationLaw:
    return StimulationLaw(SETTINGS, lambda: crank_reading(ctx.estimate("crank")))


class Rogue:
    """A law that writes what it likes to every channel (no window, no clamp)."""

    def __init__(self, current_ma: float, pulse_width_us: float) -> None:
        self.c, self.w = current_ma, pulse_width_us

    def step(self, t_s: float) -> ControlOutput:
        out: dict[str, float] = {}
        for m, s in channels():
            out[current_actuator(m, s)] = self.c
            out[pulse_width_actuator(m, s)] = self.w
        return ControlOutput(out)


def session(definition: Probe, station: FesTrikeStation, seed: int = 1,
            on_doc: Callable[[SessionRunner], None] | None = None) -> tuple[SessionRunner, RunRecord]:
    holder: dict[str, SessionRunner] = {}

    def sub(doc: Any) -> None:
        if on_doc is not None and "r" in holder:
            on_doc(holder["r"])

    runner = SessionRunner(session_id=1, definition=definition, params=ProbeParams(), station=station,
                           clock=SimClock(), subscribers=[sub], live_fps=0, seed=seed)
    holder["r"] = runner
    runner.run_blocking()
    assert runner.record_data is not None
    return runner, runner.record_data


def delivered(rec: RunRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, max delivered current over channels, max delivered pulse width over channels)."""
    st = rec.stream("stim")
    cur = np.nanmax(np.column_stack([st.column(f"{m}_{s}_ma") for m, s in channels()]), axis=1)
    pw = np.nanmax(np.column_stack([st.column(f"{m}_{s}_us") for m, s in channels()]), axis=1)
    return st.t_s, cur, pw


def commanded(rec: RunRecord) -> tuple[np.ndarray, np.ndarray]:
    """(max commanded current, max commanded pulse width) over channels, as the supervisor let them through
    to the station (the runner's ``commands`` stream): the central clamp, before the stimulator's own."""
    st = rec.stream("commands")
    cur = np.nanmax(np.column_stack([st.column(current_actuator(m, s)) for m, s in channels()]), axis=1)
    pw = np.nanmax(np.column_stack([st.column(pulse_width_actuator(m, s)) for m, s in channels()]), axis=1)
    return cur, pw


def rider_station(seed: int = 1) -> FesTrikeStation:
    return FesTrikeStation(seed, rider=RiderParams())


# -- rule 3: per-channel limits, clamped centrally ----------------------------------------------------------------
def test_a_rogue_path_cannot_exceed_the_patients_limits() -> None:
    """The governor (PatientLimit on each stimulator actuator) caps a law that ignores every limit."""
    _, rec = session(Probe(lambda ctx: Rogue(110.0, 480.0), stim_patient_limits(40.0, 250.0)), rider_station())
    t, cur, pw = delivered(rec)
    assert cur.max() <= 40.0 + 1e-9 and pw.max() <= 250.0 + 1e-9
    assert cur.max() > 30.0  # it did stimulate: the cap, not a shut-down
    c_cmd, w_cmd = commanded(rec)
    assert c_cmd.max() <= 40.0 + 1e-9 and w_cmd.max() <= 250.0 + 1e-9


def test_without_a_patient_limit_the_device_range_still_clamps() -> None:
    """The stimulator's ActuatorSpec range (0-120 mA, 0-500 us) is clamped by the supervisor on every path."""
    _, rec = session(Probe(lambda ctx: Rogue(400.0, 2000.0)), rider_station())
    t, cur, pw = delivered(rec)
    assert cur.max() <= DEVICE_MAX_CURRENT_MA and pw.max() <= 500.0
    assert cur.max() > 60.0
    c_cmd, w_cmd = commanded(rec)
    assert c_cmd.max() <= DEVICE_MAX_CURRENT_MA and w_cmd.max() <= 500.0


def test_the_real_law_stays_within_its_settings_and_the_windows() -> None:
    _, rec = session(Probe(real_law, stim_patient_limits(60.0, 350.0)), rider_station())
    st, cr = rec.stream("stim"), rec.stream("crank")
    quad = st.column("quadriceps_left_ma")
    assert 0.0 < quad.max() <= 50.0
    # delivered current with the crank far outside the (advanced) quadriceps window: none
    angle = np.interp(st.t_s, cr.t_s, np.unwrap(np.radians(cr.column("crank_angle_deg"))))
    deg = np.degrees(angle) % 360.0
    far_out = (deg > 120.0) & (deg < 230.0)
    assert far_out.sum() > 20 and quad[far_out].max() == 0.0


# -- rule 4: stale crank angle ------------------------------------------------------------------------------------
def _first_zero_after(rec: RunRecord, t0: float) -> float:
    t, cur, _ = delivered(rec)
    after = (t > t0) & (cur == 0.0)
    stays = [ti for ti in t[after] if np.all(cur[t >= ti] == 0.0)]
    return float(stays[0]) - t0


def test_stimulation_stops_within_100_ms_when_the_angle_goes_stale() -> None:
    """The encoder keeps streaming but its angle is invalid (NaN): the watchdog sees samples, the law sees no
    valid angle and stops."""
    station = rider_station()
    fault_t = 3.0

    def hook(t: float, ctx: RunContext) -> None:
        if t >= fault_t and station.crank_fault is None:
            station.crank_fault = "nan_angle"

    runner, rec = session(Probe(real_law, stim_patient_limits(60.0, 350.0), hook), station)
    assert runner.state.value == "completed"   # not a fault: the stream was alive
    t, cur, _ = delivered(rec)
    assert cur[(t > 2.0) & (t < fault_t)].max() > 0.0
    assert _first_zero_after(rec, fault_t) <= 0.1


def test_stimulation_stops_within_100_ms_when_the_encoder_goes_silent() -> None:
    station = rider_station()
    fault_t = 3.0

    def hook(t: float, ctx: RunContext) -> None:
        if t >= fault_t and station.crank_fault is None:
            station.crank_fault = "silent"

    runner, rec = session(Probe(real_law, stim_patient_limits(60.0, 350.0), hook), station)
    assert runner.state.value == "faulted" and "crank" in (runner.reason or "")
    t_fault = runner.t_s
    assert t_fault - fault_t <= 0.1
    assert all(c == 0.0 and w == 0.0 for c, w in station._delivered(t_fault).values())


# -- rule 5: pause, fault, e-stop ---------------------------------------------------------------------------------
def test_stimulation_stops_within_100_ms_of_a_pause() -> None:
    pause_t = 3.0
    station = rider_station()

    def hook(t: float, ctx: RunContext) -> None:
        if abs(t - pause_t) < 1e-9:
            ctx.request_pause("test pause")

    def abort_when_paused_long(r: SessionRunner) -> None:
        if r.state.value == "paused" and r.t_s > pause_t + 1.0:
            r.command("abort")

    runner, rec = session(Probe(real_law, stim_patient_limits(60.0, 350.0), hook), station,
                          on_doc=abort_when_paused_long)
    t, cur, _ = delivered(rec)
    assert cur[(t > 2.0) & (t < pause_t)].max() > 0.0
    assert _first_zero_after(rec, pause_t) <= 0.1
    assert cur[t > pause_t + 0.1].max() == 0.0


@pytest.mark.parametrize("what", ["estop", "fault"])
def test_stimulation_stops_at_once_on_e_stop_and_on_a_fault(what: str) -> None:
    station = rider_station()
    seen: dict[str, float] = {}
    runner_ref: dict[str, SessionRunner] = {}

    def hook(t: float, ctx: RunContext) -> None:
        if t >= 3.0 and "t" not in seen:
            seen["t"] = t
            seen["before"] = max(c for c, _ in station._delivered(t).values())
            if what == "fault":
                ctx.fault("test fault")
            else:
                runner_ref["r"].estop()

    definition = Probe(lambda ctx: Rogue(30.0, 200.0), stim_patient_limits(60.0, 350.0), hook)
    runner = SessionRunner(session_id=1, definition=definition, params=ProbeParams(), station=station,
                           clock=SimClock(), subscribers=[], live_fps=0, seed=1)
    runner_ref["r"] = runner
    runner.run_blocking()
    assert seen["before"] == 30.0
    assert runner.state.value in ("aborted", "faulted")
    assert runner.t_s - seen["t"] <= 0.1
    assert all(c == 0.0 and w == 0.0 for c, w in station._delivered(runner.t_s).values())


def test_every_stimulator_actuator_is_safe_at_zero_and_governed() -> None:
    info = FesTrikeStation(1).info
    for name in stim_actuators():
        spec = info.actuator(name)
        assert spec.safe_value == 0.0 and spec.low == 0.0 and spec.patient_channels and spec.gain_per_unit == 1.0
    assert math.isclose(info.actuator(current_actuator("gluteals", "right")).high, DEVICE_MAX_CURRENT_MA)


def test_the_law_with_its_kept_plan_gives_the_per_call_formula_to_the_bit() -> None:
    """Issue 19: the law keeps the per-channel window, ramp and clamped intensity (``channel_plan``) instead of
    deriving them at every 50 Hz step; every command equals rules 1-3 computed from scratch with
    ``window_for`` and ``window_gain``, across the crank circle, at two cadences and intensities."""
    s = StimulationSettings({"quadriceps": 70.0, "hamstrings": 40.0, "gluteals": 0.0},
                            {"quadriceps": 400.0, "hamstrings": 250.0, "gluteals": 300.0}, 60.0, 350.0,
                            ramp_deg=20.0)
    for rpm in (6.0, 33.3):                 # above the stall limit (rule 6)
        for k in (0.37, 1.0):
            for angle in np.arange(0.0, 360.0, 0.7):
                a = (float(angle) + max(rpm * 6.0 * s.advance_s, 0.0)) % 360.0
                want: dict[str, float] = {}
                for m, side in channels():
                    g = window_gain(a, *window_for(m, side, s.windows_deg), s.ramp_deg) * k
                    cur = min(max(s.current_ma[m], 0.0), s.max_current_ma - 1.0) * g
                    want[current_actuator(m, side)] = cur if g > 0.0 else 0.0
                    want[pulse_width_actuator(m, side)] = min(s.pulse_width_us[m], s.max_pulse_width_us - 5.0) \
                        if g > 0.0 else 0.0
                reading = CrankReading(float(angle), rpm, 0.0)
                law = StimulationLaw(s, lambda r=reading: r, lambda k=k: k)  # type: ignore[misc]
                got = law.step(0.0).commands
                assert list(got) == list(want)
                assert all(got[n] == want[n] for n in want), (rpm, k, angle)

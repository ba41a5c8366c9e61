"""Speed step on a motor rig: the worked example of ``docs/adding_a_protocol.md`` (not a clinical protocol).

The plan: ``rest`` (the rig at rest), ``bump`` (an open-loop current step identifies a first-order model),
``spin_down`` (current off while the PI is designed), ``step`` (the PI controller tuned from that model holds a
speed step), ``coast`` (current off).  It shows every
part of the protocol design in one file:

* a params model with bounds, units in the names and a SAFETY field (clinician-only when changed);
* typed phases (``kind``, ``role``);
* runner-owned components: one controller slot claiming the current actuator (an open-loop law in ``bump``, the PI
  law in ``step``), an estimator, a suspender (overspeed pauses, the session resumes by itself once slow again);
* a design step off the loop thread (``ctx.design``), awaited by the phase that needs it;
* results as a pure function of the record (``compute``), with the simulator's truth in its own block.

Model (first order, sample time h): ``w[k+1] = a w[k] + b u[k]``, so ``K = b / (1 - a)`` and ``tau = -h / ln a``.
PI tuning for ``K / (tau s + 1)`` with closed-loop time constant ``lambda`` by Skogestad's SIMC rules (Skogestad
2003, J. Process Control 13, eqs. 23-24 with no delay): ``kp = tau / (K lambda)``, integral time
``tau_i = min(tau, 4 lambda)`` (the minimum rejects a load disturbance such as Coulomb friction in about
``4 lambda`` instead of ``tau``), ``ki = kp / tau_i``.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import control
import numpy as np
from pydantic import Field

from backend.domain.control.pid import PIDController
from backend.domain.devices.base import ChannelSpec, PatientLimit, Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import (
    SAFETY,
    Phase,
    ProtocolDefinition,
    ProtocolParams,
    ProtocolResults,
    ProtocolRun,
    RunContext,
)
from backend.domain.runner.components import Components, ControllerSlot, ControlOutput, EstimatorSlot, Suspender
from backend.domain.runner.loop_guard import off_loop
from backend.domain.runner.record import RunRecord

RATE_HZ = 100.0
TERMS = tuple(ChannelSpec(n, u, -1e4, 1e4, role=r) for n, u, r in (
    ("reference_rad_s", "rad/s", "reference"), ("speed_rad_s", "rad/s", "measured"),
    ("p_a", "A", "status"), ("i_a", "A", "status"), ("command_a", "A", "command")))


class SpeedStepParams(ProtocolParams):
    bump_current_a: float = Field(0.5, gt=0.0, le=2.0, description="open-loop current of the bump (A)")
    bump_s: float = Field(4.0, ge=1.0, le=30.0, description="duration of the bump (s)")
    step_rad_s: float = Field(10.0, gt=0.0, le=80.0, description="speed step held by the PI controller (rad/s)")
    spin_down_s: float = Field(10.0, ge=0.0, le=60.0, description="current off between bump and step (s)")
    step_s: float = Field(5.0, ge=1.0, le=60.0)
    closed_loop_tau_s: float = Field(0.3, ge=0.05, le=5.0, description="SIMC closed-loop time constant (s)")
    max_current_a: float = Field(2.0, gt=0.0, le=4.0, description="current limit on the rig (A)",
                                 json_schema_extra=SAFETY)
    overspeed_rad_s: float = Field(90.0, gt=0.0, le=150.0, json_schema_extra=SAFETY)


@off_loop
def design_pi(t_s: Sequence[float], speed: Sequence[float], current: Sequence[float],
              lam_s: float, max_current_a: float) -> dict[str, float]:
    """Fit ``w[k+1] = a w[k] + b u[k]`` by least squares to the bump, then tune the PI by SIMC (module docstring)."""
    w, u = np.asarray(speed, dtype=float), np.asarray(current, dtype=float)
    h = float(np.median(np.diff(t_s)))
    (a, b), *_ = np.linalg.lstsq(np.column_stack([w[:-1], u[:-1]]), w[1:], rcond=None)
    if not 0.0 < a < 1.0 or b <= 0.0:
        raise ValueError(f"bump gave no stable first-order model (a={a:.4f}, b={b:.4f})")
    gain, tau = float(b / (1.0 - a)), float(-h / math.log(a))
    kp = tau / (gain * lam_s)
    return {"gain_rad_s_a": gain, "tau_s": tau, "kp_a_s_rad": kp, "ki_a_rad": kp / min(tau, 4.0 * lam_s),
            "sample_time_s": h,
            "max_current_a": max_current_a}


class ConstantCurrent:
    """An open-loop law: the same current every step."""

    def __init__(self, current_a: float) -> None:
        self.current_a = current_a

    def step(self, t_s: float) -> ControlOutput:
        return ControlOutput({"current_a": self.current_a})


class SpeedPI:
    """The PI law on the newest encoder speed (``ctx.estimate``), with its terms for the record."""

    def __init__(self, ctx: RunContext, design: Mapping[str, float], reference_rad_s: float) -> None:
        self.ctx, self.reference = ctx, reference_rad_s
        self.pid = PIDController(design["kp_a_s_rad"], design["ki_a_rad"], 0.0, 1.0 / RATE_HZ,
                                 output_low=-design["max_current_a"], output_high=design["max_current_a"])

    def step(self, t_s: float) -> ControlOutput:
        y = self.ctx.estimate("speed").get("speed_rad_s", 0.0)
        u = self.pid.step(self.reference, y)
        terms = self.pid.terms()
        return ControlOutput({"current_a": u}, {"reference_rad_s": self.reference, "speed_rad_s": y,
                                                "p_a": terms.get("p", 0.0), "i_a": terms.get("i", 0.0),
                                                "command_a": u})


class NewestSpeed:
    def update(self, t_s: float, samples: Sequence[Sample]) -> Mapping[str, float] | None:
        rows = [s.values for s in samples if s.stream == "encoder" and "speed_rad_s" in s.values]
        return {"speed_rad_s": rows[-1]["speed_rad_s"]} if rows else None


class SpeedStepRun(ProtocolRun[SpeedStepParams]):
    control_rate_hz = RATE_HZ

    def __init__(self, params: SpeedStepParams) -> None:
        self.p = params
        self.bump: list[tuple[float, float, float]] = []  # (t, speed, current) for the design, not for results
        self.design: Any = None

    def components(self) -> Components:
        speed = StreamSpec("speed_estimate", RATE_HZ, (ChannelSpec("speed_rad_s", "rad/s", -200, 200,
                                                                   role="estimate"),))
        return Components(
            controllers=(ControllerSlot("speed", ("current_a",), terms=TERMS),),
            estimators=(EstimatorSlot("speed", speed, NewestSpeed()),),
            suspenders=(Suspender("overspeed", "encoder.speed_rad_s", "ceil", self.p.overspeed_rad_s,
                                  0.5 * self.p.overspeed_rad_s, resume_after_s=1.0, unit="rad/s"),))

    def patient_limits(self) -> Sequence[PatientLimit]:
        return (PatientLimit("current_a", self.p.max_current_a),)

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "bump":
            ctx.engage("speed", ConstantCurrent(self.p.bump_current_a))
        elif phase.name == "step":
            design = self.design.result()
            ctx.event("setting", "PI tuned from the bump", {"design": design})
            ctx.engage("speed", SpeedPI(ctx, design, self.p.step_rad_s))
        elif phase.name in ("spin_down", "coast"):
            ctx.disengage("speed")

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "bump":
            t, w, u = zip(*self.bump)
            self.design = ctx.design("pi", design_pi, t, w, u, self.p.closed_loop_tau_s, self.p.max_current_a,
                                     needed_by="step")

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        if ctx.phase is not None and ctx.phase.name == "bump":
            self.bump += [(s.t_s, s.values["speed_rad_s"], s.values["current_a"]) for s in samples
                          if s.stream == "encoder" and len(s.values) == 2]
        return {}


class SpeedStepResults(ProtocolResults):
    model: dict[str, float] | None = None
    rise_time_s: float | None = None
    overshoot_pct: float | None = None
    settling_time_s: float | None = None
    rmse_rad_s: float | None = None
    steady_state_error_rad_s: float | None = None


class SpeedStep(ProtocolDefinition[SpeedStepParams]):
    id = "speed_step"
    title = "Speed step on the motor rig (example)"
    description = "Identifies the rig with an open-loop bump, then holds a speed step with an IMC-tuned PI."
    stations = ("motor_rig",)
    Params = SpeedStepParams
    Results = SpeedStepResults

    def phases(self, params: SpeedStepParams) -> list[Phase]:
        return [Phase("rest", "At rest", 1.0, kind="rest"),
                Phase("bump", "Open-loop bump", params.bump_s, kind="identification"),
                Phase("spin_down", "Spin down", params.spin_down_s, kind="rest"),
                Phase("step", "Speed step (PI)", params.step_s, kind="control", role="step"),
                Phase("coast", "Coast", 2.0, kind="rest")]

    def create_run(self, params: SpeedStepParams, station: StationInfo,
                   patient: Mapping[str, Any]) -> ProtocolRun[SpeedStepParams]:
        return SpeedStepRun(params)

    def compute(self, record: RunRecord) -> SpeedStepResults:
        """Step metrics of the recorded PI terms in ``step`` (python-control's ``step_info``, 10-90 % rise, 2 %
        settling), RMSE after the rise; the model the run designed with, from its event."""
        designs = [e.data["design"] for e in record.events_of("setting") if "design" in e.data]
        phase = record.phase("step")
        out = SpeedStepResults(partial=not record.completed, sim_truth=record.sim_truth,
                               model=designs[-1] if designs else None)
        if phase is None or not record.has("ctrl_speed"):
            return out
        w = record.stream("ctrl_speed").window(phase.t_start_s, phase.t_end_s or record.end_t_s)
        t, y, r = w.t_s - phase.t_start_s, w.column("speed_rad_s"), w.column("reference_rad_s")
        if len(t) < 10:
            return out
        y0 = float(y[0])  # the step starts from (nearly) rest: metrics of the change y - y0
        info = control.step_info(y - y0, t, final_output=float(r[-1]) - y0)
        after = t >= info["RiseTime"]
        tail = y[t >= 0.8 * t[-1]]
        return out.model_copy(update={
            "rise_time_s": round(float(info["RiseTime"]), 4), "overshoot_pct": round(float(info["Overshoot"]), 3),
            "settling_time_s": round(float(info["SettlingTime"]), 4),
            "rmse_rad_s": round(float(np.sqrt(np.mean((y[after] - r[after]) ** 2))), 4),
            "steady_state_error_rad_s": round(float(np.mean(r[-len(tail):] - tail)), 4)})

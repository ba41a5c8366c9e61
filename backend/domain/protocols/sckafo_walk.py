"""``sckafo_walk``: walking in the stance-control knee-ankle-foot orthosis (SCKAFO paper: HosseinNia et al.).

Phases: ``calibration`` (the patient stands and lifts each foot in turn on the display's cue: the foot sensors'
thresholds are set from their unloaded and loaded levels, ``sckafo_gait.calibrate``); ``walk_ipd`` (the
decision-based controller of Fig. 9 with I^alpha(PD), eq. 7); ``rest``; ``walk_pi`` (the same with PI^lambda,
eq. 8); ``walk_pid`` (optional: an integer PID for the same specifications, for comparison).

Designs (off the loop, before the first walk): the plant is eq. 4 as printed (G = 3.58 rad/(V s), T = 0.01 s),
the specifications the paper's: crossover 100 rad/s, phase margin 40 deg.  I^alpha(PD): alpha = 5/9, tau_ref =
7.74e-4 (paper 0.00077).  PI^lambda: lambda = 0.68, Kp = 37.46 (paper 37.48); Ki = 90.0, not the paper's printed
86.87, which does not reproduce from eq. 14 at lambda = 0.68 (``design/fractional.py``); the flat-phase
specification cannot hold for this plant (seeds README), so (I) and (III) are solved.

The runner owns: the estimator ``gait`` (Table 1/2 detection with debouncing and plausibility), the controller
slot ``knee`` (both legs' motors and locks; a law engaged only while walking: otherwise the locks are locked and
the motors at 0 V, their safe values), and the force governor on the motor current (``patient_limits``: the
paper's 0.18 N m/kg of assistance at the knee, ``N_GEAR Kt`` per A).  On a real station ``ctx.sim`` is None:
nothing of the truth is recorded and the results have no phase-detection accuracy (``None``).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from pydantic import Field

from backend.domain.control.sckafo_gait import GAIT_STREAM, GaitPhaseDetector, calibrate
from backend.domain.control.sckafo_knee import DecisionKneeLaw, ReferenceBounds, design_pid
from backend.domain.design.fractional import design_fopi, design_ipd
from backend.domain.design.sckafo_model import EQ4_PUBLISHED, TABLE3
from backend.domain.devices.base import ChannelSpec, PatientLimit, Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import SAFETY, Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext
from backend.domain.protocols.sckafo_results import SckafoWalkResults, compute_results
from backend.domain.runner.components import Components, ControllerSlot, EstimatorSlot
from backend.domain.runner.loop_guard import off_loop
from backend.domain.runner.record import RunRecord

RATE_HZ = 1000.0
#: the simulator's effective gear reduction between motor and knee (``sim_devices/sckafo/station.py``); a real
#: orthosis states its own
N_GEAR = 100.0
WALKS = {"walk_ipd": "i_alpha_pd", "walk_pi": "pi_lambda", "walk_pid": "pid"}
TERMS = tuple([ChannelSpec(n, "", -1e4, 1e4, role="status") for n in ("kind", "part", "fault")]
              + [c for leg in ("right", "left") for c in (
                  ChannelSpec(f"ref_{leg}_deg", "deg", -1e4, 1e4, side=leg, role="reference", part="knee"),
                  ChannelSpec(f"knee_{leg}_deg", "deg", -1e4, 1e4, side=leg, role="joint_angle", part="knee"),
                  ChannelSpec(f"v_{leg}", "V", -1e4, 1e4, side=leg, role="command"),
                  ChannelSpec(f"tracking_{leg}", "", 0, 1, side=leg, role="flag"),
                  ChannelSpec(f"own_part_{leg}", "", 0, 8, side=leg, role="status"))])
#: the foot sensors' channels, right PS1..4 then left (the calibration's rows)
_SENSORS = tuple(f"ps{k}_{leg}_n" for leg in ("right", "left") for k in range(1, 5))
TRUTH_STREAM = StreamSpec("sim_truth", RATE_HZ, tuple(ChannelSpec(n, "", -1e4, 1e4, role="status") for n in (
    "part", "stance_right", "stance_left", "walking")))


class SckafoWalkParams(ProtocolParams):
    calibration_s: float = Field(9.0, ge=8.0, le=60.0, description="standing calibration, weight shifts (s)")
    walk_s: float = Field(30.0, ge=10.0, le=600.0, description="each walking phase (s)")
    rest_s: float = Field(5.0, ge=3.0, le=300.0, description="rest between walks (s)")
    include_pid: bool = Field(True, description="a third walk with the integer PID, for comparison")
    #: the controllers' design and the knee reference's bounds (eq. 1): a clinician's to change (SAFETY)
    crossover_rad_s: float = Field(100.0, ge=20.0, le=200.0, description="design crossover (paper: 100)",
                                   json_schema_extra=SAFETY)
    phase_margin_deg: float = Field(40.0, ge=30.0, le=70.0, description="design phase margin (paper: 40)",
                                    json_schema_extra=SAFETY)
    pi_lambda: float = Field(0.68, gt=0.3, le=1.0, description="order lambda of PI^lambda (paper: 0.68)")
    toe_off_deg: float = Field(35.0, ge=20.0, le=45.0, description="eq. 1: initial swing's lower bound (deg)",
                               json_schema_extra=SAFETY)
    peak_deg: float = Field(60.0, ge=40.0, le=70.0, description="eq. 1: swing peak knee flexion (deg)",
                            json_schema_extra=SAFETY)
    extended_deg: float = Field(5.0, ge=0.0, le=15.0, description="eq. 1: terminal swing's end (deg)",
                                json_schema_extra=SAFETY)
    assist_nm_per_kg: float = Field(0.18, gt=0.0, le=0.25, description="knee assistance limit (paper 0.18 N m/kg)",
                                    json_schema_extra=SAFETY)
    v_max_v: float = Field(12.0, gt=0.0, le=18.0, description="motor voltage limit (V)", json_schema_extra=SAFETY)
    rate_v_per_s: float = Field(1000.0, gt=0.0, le=2000.0, description="motor voltage rate limit (V/s)",
                                json_schema_extra=SAFETY)


@off_loop
def design_controllers(gain: float, time_constant: float, wc: float, pm: float, lam: float
                       ) -> dict[str, dict[str, float]]:
    """The three controllers for eq. 4 at the same specifications (module docstring)."""
    ipd = design_ipd(gain, time_constant, wc, pm)
    fopi = design_fopi(gain, time_constant, wc, pm, lam=lam)
    return {"i_alpha_pd": {"kp": ipd.kp, "kd": ipd.kd, "alpha": ipd.alpha, "tau_ref": ipd.tau_ref},
            "pi_lambda": {"kp": fopi.kp, "ki": fopi.ki, "lam": fopi.lam,
                          "paper_ki": 86.87, "paper_kp": 37.48},
            "pid": design_pid(gain, time_constant, wc, pm)}


class SckafoWalkRun(ProtocolRun):
    control_rate_hz = RATE_HZ

    def __init__(self, params: SckafoWalkParams, patient: Mapping[str, Any]) -> None:
        self.p = params
        self.mass_kg = float(patient.get("body_mass_kg") or 70.0)
        self.detector = GaitPhaseDetector()
        self.calib_rows: list[list[float]] = []
        self.thresholds: Any = None
        self.designs: Any = None
        self.cue = 0.0
        self.fault_raised = False

    def derived_streams(self) -> Sequence[StreamSpec]:
        return (TRUTH_STREAM,)

    def components(self) -> Components:
        acts = ("knee_right_v", "knee_left_v", "lock_right", "lock_left")
        return Components(controllers=(ControllerSlot("knee", acts, terms=TERMS,
                                                      description="decision-based knee control (Fig. 9)"),),
                          estimators=(EstimatorSlot("gait", GAIT_STREAM, self.detector),))

    def current_limit_a(self) -> float:
        """The motor current of the paper's assistance limit (0.18 N m/kg at the knee, ``N_GEAR Kt`` per A)."""
        return self.p.assist_nm_per_kg * self.mass_kg / (N_GEAR * TABLE3.K_t_nm_a)

    def voltage_limit_v(self) -> float:
        """The controllers' output limit: the voltage that drives the current limit through the armature
        (``R i``; Table 3's back-EMF constant is negligible), at most ``v_max_v``.  The governor would cap the
        command there anyway; giving the controllers the same limit keeps their anti-windup consistent with what
        the motor gets (with +-12 V the I^alpha(PD)'s integral wound up behind a 2.07 V cap)."""
        return min(self.p.v_max_v, self.current_limit_a() * TABLE3.R_m_ohm)

    def patient_limits(self) -> Sequence[PatientLimit]:
        return tuple(PatientLimit(f"knee_{leg}_v", self.current_limit_a()) for leg in ("right", "left"))

    def on_start(self, ctx: RunContext) -> None:
        self.designs = ctx.design("controllers", design_controllers, *EQ4_PUBLISHED, self.p.crossover_rad_s,
                                  self.p.phase_margin_deg, self.p.pi_lambda, needed_by="walk_ipd")

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "calibration":
            self.cue = 1.0
        elif phase.name in WALKS:
            if phase.name == "walk_ipd":
                th = self.thresholds.result()
                self.detector.set_thresholds(th)
                ctx.event("setting", "foot-sensor thresholds from the standing calibration",
                          {"thresholds": {"off_n": th.off_n, "on_n": th.on_n}})
                ctx.event("setting", "controllers designed", {"designs": self.designs.result()})
            kind = WALKS[phase.name]
            bounds = ReferenceBounds(self.p.toe_off_deg, self.p.peak_deg, self.p.extended_deg)
            ctx.engage("knee", DecisionKneeLaw(lambda: ctx.estimate("gait"), kind,  # type: ignore[arg-type]
                                               self.designs.result()[kind], bounds, self.voltage_limit_v(),
                                               self.p.rate_v_per_s))
            self.cue = 2.0
        else:
            ctx.disengage("knee")
            self.cue = 0.0

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "calibration":
            self.thresholds = ctx.design("thresholds", calibrate, list(self.calib_rows), needed_by="walk_ipd")
        elif phase.name in WALKS:
            ctx.disengage("knee")
            self.cue = 0.0

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        ph = ctx.phase
        if ph is not None and ph.name == "calibration":
            self.calib_rows += [[s.values[n] for n in _SENSORS] for s in samples if s.stream == "feet"]
        if ctx.sim is not None and ctx.sim.truth_now is not None:
            tr = ctx.sim.truth_now()
            ctx.record("sim_truth", t_s, {k: float(tr[k]) for k in ("part", "stance_right", "stance_left",
                                                                     "walking")})
        if self.detector.fault and not self.fault_raised:
            self.fault_raised = True
            ctx.alarm("high", "foot_sensor_fault", f"foot-sensor fault, both knees locked: "
                                                   f"{self.detector.fault_reason}")
        g = ctx.estimate("gait")
        if g and int(t_s * 1000) % 100 == 0:
            ctx.set_live("display", {"part": g.get("part", 0.0), "cue": self.cue, "fault": g.get("fault", 0.0)})
        return {"cue": self.cue}


class SckafoWalk(ProtocolDefinition[SckafoWalkParams]):
    id = "sckafo_walk"
    title = "SCKAFO walking: foot-sensor gait phases, lock in stance, fractional knee control in swing"
    description = ("Standing calibration of the foot sensors, then walking with I^alpha(PD), rest, PI^lambda and "
                   "(optionally) an integer PID; knee tracking per gait part, phase detection, lock timing.")
    stations = ("sckafo",)
    Params = SckafoWalkParams
    Results = SckafoWalkResults

    def phases(self, params: SckafoWalkParams) -> list[Phase]:
        out = [Phase("calibration", "Standing calibration (shift the weight)", params.calibration_s, kind="tare"),
               Phase("walk_ipd", "Walking, I^alpha(PD)", params.walk_s, kind="walk", role="i_alpha_pd"),
               Phase("rest", "Rest", params.rest_s, kind="rest"),
               Phase("walk_pi", "Walking, PI^lambda", params.walk_s, kind="walk", role="pi_lambda")]
        if params.include_pid:
            out += [Phase("rest_2", "Rest", params.rest_s, kind="rest"),
                    Phase("walk_pid", "Walking, integer PID", params.walk_s, kind="walk", role="pid")]
        return out

    def create_run(self, params: SckafoWalkParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        return SckafoWalkRun(params, patient)

    def compute(self, record: RunRecord) -> SckafoWalkResults:
        return compute_results(record)

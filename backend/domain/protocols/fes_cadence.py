"""FES trike cadence control (thesis 3.3.3-3.4.4): RST pole placement on the cadence model, motor throttle with
anti-windup, stimulation by crank angle, and the thesis's tests as results.

Design (thesis 3.3.3): ``A_m`` from a 2 s rise time with damping 0.99, ``A_o`` from 0.5 s with damping 0.99,
sample time 0.2 s, integral action with anti-windup (Fig. 2.10) and ``u`` constrained to 0-5 V
(``design/rst_design.py``, ``control/rst.py``).  From eq. 3.1 with the printed A_m, A_o (eqs. 3.2-3.3,
``printed_am_ao``) this gives eqs. 3.4-3.6 and a vector margin of 0.745, **not the published 1.00**; from the
rise-time specs (10-90 %) A_m, A_o differ slightly and the margin is 0.737 (the README says so; the results
say so beside the computed value).  The model is the patient's stored ``fes_cadence_model``
(``fes_identification``), or eq. 3.1, or one given in the parameters.  Arming rule (the same as VO2 control):
a design whose vector margin is below ``min_vector_margin`` (0.5) is refused when the session is created.

Plans: ``session = "tracking"`` (the empty-trike tests of Figs. 3.10-3.11: rest, one reference - constant,
square, sine or ramp, the ramp into saturation - then coast); ``session = "clinical"`` (Fig. 3.12: rest,
passive = motor only, "0 W" = stimulation sustains the motion at the trainer's lightest level, active =
stimulation against the trainer's ``active_trainer_level``, cool-down = motor only).  Stimulation
(``control/fes_stimulation.py``) runs in its own 50 Hz slot with the safety rules of that module; intensity is
the clinician's setting (open loop, as in the thesis).  The patient display (live ``display``) shows the
cadence against its target in rpm.  Reference ``"throttle"``: the clinician's live throttle (thesis 3.3.3, the
first of its two throttles): the cadence reference is the live set point ``reference_rpm``
(``POST /sessions/{id}/setpoint``), from ``level_rpm`` at the start, within 0 rpm and 80 % of
``max_cadence_rpm`` (where the overspeed suspender lets a paused session resume), in the tracking session's
controlled phase or all through a clinical session; each change is a step of the results.

Results (``compute``): tracking RMSE per reference segment; rise time and overshoot of each square-wave step;
time in saturation and the recovery time after each saturation episode (no wind-up: the cadence returns to
the reference within a few seconds); the rejection of each push the simulator applied (its peak deviation
and recovery); the motor-voltage trend over the active phase (the fatigue indicator of Fig. 3.12: the voltage
rises as the child's torque falls); the rider's torque per phase; the stimulation dose per channel.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Literal, Mapping, Sequence

from pydantic import BaseModel, Field

from backend.domain.control.fes_stimulation import (
    CRANK_ESTIMATE,
    CrankEstimator,
    StimulationLaw,
    StimulationSettings,
    crank_reading,
    stim_actuators,
    stim_patient_limits,
)
from backend.domain.control.rst import RSTController
from backend.domain.design.rst_design import RSTDesign, RiseTimeSpec, design_rst
from backend.domain.devices.base import ChannelSpec, PatientLimit, Sample, StationInfo
from backend.domain.protocols.base import (
    SAFETY,
    Phase,
    ProtocolDefinition,
    ProtocolParams,
    ProtocolRun,
    RunContext,
    SetPoint,
)
from backend.domain.protocols.fes_identification import MODEL_KEY, MRAD_S_PER_RPM, SAMPLE_TIME_S
from backend.domain.protocols.refusal import refuse
from backend.domain.runner.components import Components, ControllerSlot, ControlOutput, EstimatorSlot, Suspender
from backend.domain.runner.record import RunRecord
from backend.domain.protocols.fes_cadence_results import CONTROLLED, FesCadenceResults, compute_results

CONTROL_RATE_HZ = 50.0
U_MAX_V = 5.0
EQ_3_1_A, EQ_3_1_B, EQ_3_1_K = [1.0, -0.7456], [213.4], 2
TERMS = (ChannelSpec("reference_rpm", "rpm", -200.0, 200.0, role="reference"),
         ChannelSpec("cadence_rpm", "rpm", -200.0, 200.0, role="measured"),
         ChannelSpec("throttle_v", "V", 0.0, 5.0, role="command"),
         ChannelSpec("v_v", "V", -1e6, 1e6, role="status"),
         ChannelSpec("saturated", "", 0.0, 1.0, role="flag"))
#: the cadence loop lets the motor go (0 V) when the newest valid encoder reading is older than this
STALE_CADENCE_S = 0.3
STIMULATED = ("zero_watt", "active")


class GivenModel(BaseModel):
    A: list[float] = Field(default_factory=lambda: list(EQ_3_1_A))
    B: list[float] = Field(default_factory=lambda: list(EQ_3_1_B))
    k: int = Field(2, ge=1, le=10)


class FesCadenceParams(ProtocolParams):
    session: Literal["tracking", "clinical"] = "tracking"
    model: Literal["stored", "eq_3_1", "given"] = Field("eq_3_1", description="the patient's fes_cadence_model, "
                                                         "thesis eq. 3.1, or the one given below")
    given_model: GivenModel | None = None
    am_rise_time_s: float = Field(2.0, ge=0.4, le=20.0)
    am_damping: float = Field(0.99, ge=0.3, le=1.5)
    ao_rise_time_s: float = Field(0.5, ge=0.2, le=10.0)
    ao_damping: float = Field(0.99, ge=0.3, le=1.5)
    printed_am_ao: bool = Field(False, description="use the thesis's printed A_m, A_o (eqs. 3.2-3.3) instead of "
                                "the rise-time specs (which give slightly different polynomials, see "
                                "rst_design.py)")
    anti_windup: bool = True
    min_vector_margin: float = Field(0.5, ge=0.0, le=1.0, json_schema_extra=SAFETY)
    reference: Literal["constant", "square", "sine", "ramp", "throttle"] = Field(
        "square", description="the cadence reference; throttle: the clinician's live set point reference_rpm")
    level_rpm: float = Field(20.0, ge=0.0, le=80.0, description="constant level, or the centre of square/sine")
    amplitude_rpm: float = Field(5.0, ge=0.0, le=40.0)
    period_s: float = Field(20.0, ge=2.0, le=600.0)
    ramp_rpm_s: float = Field(0.5, gt=0.0, le=10.0, description="ramp slope from level_rpm up to ramp_top_rpm "
                              "(into saturation) and back down")
    ramp_top_rpm: float = Field(45.0, ge=0.0, le=80.0)
    rest_s: float = Field(5.0, ge=0.0, le=600.0)
    track_s: float = Field(60.0, ge=5.0, le=3600.0)
    passive_s: float = Field(120.0, ge=5.0, le=3600.0)
    zero_watt_s: float = Field(120.0, ge=5.0, le=3600.0)
    active_s: float = Field(600.0, ge=5.0, le=3600.0)
    cooldown_s: float = Field(60.0, ge=0.0, le=3600.0)
    active_trainer_level: float = Field(3.0, ge=1.0, le=10.0)
    quadriceps_ma: float = Field(50.0, ge=0.0, le=120.0)
    hamstrings_ma: float = Field(40.0, ge=0.0, le=120.0)
    gluteals_ma: float = Field(45.0, ge=0.0, le=120.0)
    pulse_width_us: float = Field(300.0, ge=0.0, le=500.0)
    max_current_ma: float = Field(60.0, gt=1.0, le=120.0, json_schema_extra=SAFETY)
    max_pulse_width_us: float = Field(350.0, gt=5.0, le=500.0, json_schema_extra=SAFETY)
    max_cadence_rpm: float = Field(70.0, gt=5.0, le=120.0, json_schema_extra=SAFETY)


def choose_model(p: FesCadenceParams, patient: Mapping[str, Any]) -> dict[str, Any]:
    if p.model == "stored":
        stored = (patient.get("models") or {}).get(MODEL_KEY)
        if not isinstance(stored, Mapping):
            raise ValueError(f"the patient has no stored {MODEL_KEY}: run fes_identification first")
        return {"A": list(stored["A"]), "B": list(stored["B"]), "k": int(stored["k"]), "source": MODEL_KEY}
    if p.model == "given":
        g = p.given_model or GivenModel()
        return {"A": g.A, "B": g.B, "k": g.k, "source": "given"}
    return {"A": list(EQ_3_1_A), "B": list(EQ_3_1_B), "k": EQ_3_1_K, "source": "thesis eq. 3.1"}


#: thesis eqs. 3.2-3.3
AM_3_2 = (1.0, -1.4526, 0.5276)
AO_3_3 = (1.0, -0.5559, 0.0775)


def design_for(model: Mapping[str, Any], p: FesCadenceParams) -> RSTDesign:
    """Pole placement with integral action (``design_rst``): A_m, A_o from the rise-time specs (10-90 %) or, with
    ``printed_am_ao``, the thesis's printed eqs. 3.2-3.3 (from eq. 3.1 these give eqs. 3.4-3.6)."""
    am: Any = list(AM_3_2) if p.printed_am_ao else RiseTimeSpec(p.am_rise_time_s, p.am_damping)
    ao: Any = list(AO_3_3) if p.printed_am_ao else RiseTimeSpec(p.ao_rise_time_s, p.ao_damping)
    return design_rst(model["A"], model["B"], int(model["k"]), am, ao, SAMPLE_TIME_S)


#: the live set point of the "throttle" reference mode
THROTTLE_SETPOINT = "reference_rpm"


def throttle_setpoint(p: FesCadenceParams) -> SetPoint:
    """The clinician's throttle: the cadence reference, 0 rpm to 80 % of the overspeed ceiling (the level at
    which the overspeed suspender resumes: a reference above it would hold a tripped session paused)."""
    high = round(0.8 * p.max_cadence_rpm, 1)
    return SetPoint(THROTTLE_SETPOINT, "Cadence reference (throttle)", "rpm", 0.0, high, min(p.level_rpm, high))


def reference_rpm(p: FesCadenceParams, t_s: float) -> float:
    """The reference at ``t_s`` seconds into the controlled phase (tracking) or the level (clinical); the
    throttle mode's reference is the run's live set point (``FesCadenceRun.reference``), its start here."""
    if p.reference == "throttle":
        return throttle_setpoint(p).initial
    if p.session == "clinical" or p.reference == "constant":
        return p.level_rpm
    if p.reference == "square":
        return p.level_rpm + (p.amplitude_rpm if math.floor(2.0 * t_s / p.period_s + 1e-9) % 2 == 0
                              else -p.amplitude_rpm)
    if p.reference == "sine":
        return p.level_rpm + p.amplitude_rpm * math.sin(2.0 * math.pi * t_s / p.period_s)
    # up from level_rpm at ramp_rpm_s to ramp_top_rpm (into saturation when the top is out of the motor's reach),
    # straight back down at the same rate, then level_rpm: the recovery after saturation shows any wind-up
    up = max(p.ramp_top_rpm - p.level_rpm, 0.0) / p.ramp_rpm_s
    if t_s <= up:
        return p.level_rpm + p.ramp_rpm_s * t_s
    return max(p.ramp_top_rpm - p.ramp_rpm_s * (t_s - up), p.level_rpm)


class CadenceRST:
    """The RST law in the ``cadence`` slot (5 Hz): ``R u = T r - S y`` with anti-windup, u in 0-5 V, y and r
    in mrad/s (the model's units); terms in rpm and V for the record."""

    def __init__(self, ctx: RunContext, design: RSTDesign, p: FesCadenceParams, t0_s: float, u0: float,
                 reference: Callable[[float], float] | None = None) -> None:
        self.ctx, self.p, self.t0 = ctx, p, t0_s
        #: the reference at a time into the controlled phase (default: the parameters' plan)
        self.reference = reference or (lambda t: reference_rpm(p, t))
        self.rst = RSTController.from_design(design, output_low=0.0, output_high=U_MAX_V,
                                             anti_windup=p.anti_windup)
        self.rst.enable(u0)
        self.stale = False

    def step(self, t_s: float) -> ControlOutput:
        r = self.reference(t_s - self.t0)
        est = self.ctx.estimate("crank")
        y = est.get("cadence_rpm", 0.0)
        if t_s - est.get("angle_t_s", t_s) > STALE_CADENCE_S:
            # no valid encoder reading: a frozen cadence would wind the loop up to 5 V, so the motor is let go
            # (0 V) and the controller restarts bumplessly from 0 V once the encoder is back
            self.stale = True
            return ControlOutput({"throttle_v": 0.0}, {"reference_rpm": r, "cadence_rpm": math.nan,
                                                       "throttle_v": 0.0, "v_v": 0.0, "saturated": 0.0})
        if self.stale:
            self.stale = False
            self.rst.enable(0.0)
        u = self.rst.step(r * MRAD_S_PER_RPM, y * MRAD_S_PER_RPM)
        terms = self.rst.terms()
        return ControlOutput({"throttle_v": u}, {"reference_rpm": r, "cadence_rpm": y, "throttle_v": u,
                                                 "v_v": terms.get("v", u), "saturated": terms.get("saturated", 0.0)})


class FesCadenceRun(ProtocolRun):
    control_rate_hz = CONTROL_RATE_HZ

    def __init__(self, p: FesCadenceParams, model: dict[str, Any]) -> None:
        self.p, self.model = p, model
        self.design: Any = None
        #: when the controlled phases began (the reference's time origin), for the patient display
        self.t0_s: float | None = None
        self.law: CadenceRST | None = None
        #: the clinician's throttle (reference "throttle"): the cadence reference now, in rpm
        self.throttle_rpm = throttle_setpoint(p).initial
        #: the patient display's scale (a function of the parameters: computed once, not every 20 ms)
        self._scale_max = max(60.0, p.level_rpm + 2 * p.amplitude_rpm,
                              throttle_setpoint(p).high if p.reference == "throttle" else 0.0)

    def reference(self, t_s: float) -> float:
        """The cadence reference ``t_s`` seconds into the controlled phases: the live throttle in the throttle
        mode, else the parameters' plan."""
        return self.throttle_rpm if self.p.reference == "throttle" else reference_rpm(self.p, t_s)

    def on_setpoint(self, name: str, value: float, ctx: RunContext) -> None:
        """The clinician moved the throttle (checked by the runner against ``throttle_setpoint``): the RST
        tracks the new reference from its next 5 Hz step."""
        if name == THROTTLE_SETPOINT:
            self.throttle_rpm = float(value)

    def components(self) -> Components:
        return Components(
            controllers=(ControllerSlot("cadence", ("throttle_v",), rate_hz=1.0 / SAMPLE_TIME_S, terms=TERMS,
                                        description="RST cadence controller (thesis 3.3.3)"),
                         ControllerSlot("stimulation", tuple(stim_actuators()),
                                        description="muscle selection by crank angle (thesis Fig. 3.5)")),
            estimators=(EstimatorSlot("crank", CRANK_ESTIMATE, CrankEstimator()),),
            suspenders=(Suspender("overspeed", "crank.cadence_rpm", "ceil", self.p.max_cadence_rpm,
                                  0.8 * self.p.max_cadence_rpm, resume_after_s=2.0, unit="rpm"),))

    def patient_limits(self) -> Sequence[PatientLimit]:
        return stim_patient_limits(self.p.max_current_ma, self.p.max_pulse_width_us)

    def on_start(self, ctx: RunContext) -> None:
        first = "track" if self.p.session == "tracking" else "passive"
        self.design = ctx.design("rst", design_for, self.model, self.p, needed_by=first)

    def settings(self) -> StimulationSettings:
        p = self.p
        return StimulationSettings({"quadriceps": p.quadriceps_ma, "hamstrings": p.hamstrings_ma,
                                    "gluteals": p.gluteals_ma}, {m: p.pulse_width_us for m in
                                                                 ("quadriceps", "hamstrings", "gluteals")},
                                   p.max_current_ma, p.max_pulse_width_us)

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name in ("track", "passive"):
            d: RSTDesign = self.design.result()
            ctx.event("setting", f"RST engaged, vector margin {d.vector_margin:.3f}",
                      {"design": {"R": list(d.R), "S": list(d.S), "T": list(d.T), "Am": list(d.Am),
                                  "Ao": list(d.Ao), "vector_margin": d.vector_margin}})
            self.law = CadenceRST(ctx, d, self.p, ctx.t_s, 0.0, self.reference)
            ctx.engage("cadence", self.law)
            self.t0_s = ctx.t_s
        elif phase.name not in CONTROLLED:
            ctx.disengage("cadence")
            self.t0_s = None
        if phase.name in STIMULATED:
            ctx.engage("stimulation", StimulationLaw(self.settings(), lambda: crank_reading(ctx.estimate("crank"))))
        else:
            ctx.disengage("stimulation")

    def on_resume(self, ctx: RunContext) -> None:
        """The throttle was 0 V while paused (the runner's safe value): the RST restarts bumplessly from there,
        its past ``u`` set to what the motor actually got (no jump back to the pre-pause voltage)."""
        if self.law is not None and self.t0_s is not None:
            self.law.rst.enable(0.0)

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        ph = ctx.phase
        if self.t0_s is not None:  # the patient display: cadence against its target, +-2 rpm band
            r = self.reference(t_s - self.t0_s)
            y = ctx.estimate("crank").get("cadence_rpm")
            ctx.set_live("display", {"unit": "rpm", "target": round(r, 1),
                                     "estimate": None if y is None else round(y, 1), "band": [r - 2.0, r + 2.0],
                                     "scale_max": self._scale_max, "message": ""})
        return {"trainer_level": self.p.active_trainer_level if ph is not None and ph.name == "active" else 1.0}


class FesCadence(ProtocolDefinition[FesCadenceParams]):
    id = "fes_cadence"
    title = "FES trike: cadence control (RST, thesis 3.3.3)"
    description = ("Motor-assisted cadence control with an RST controller (anti-windup, 0-5 V), tracking tests "
                   "or a clinical session with crank-angle stimulation of quadriceps, hamstrings and gluteals.")
    stations = ("fes_trike",)
    Params = FesCadenceParams
    Results = FesCadenceResults

    def phases(self, params: FesCadenceParams) -> list[Phase]:
        p = params
        if p.session == "tracking":
            return [Phase("rest", "Rest", p.rest_s, kind="rest"),
                    Phase("track", f"Tracking ({p.reference})", p.track_s, kind="control", patient_view="target",
                          role=p.reference),
                    Phase("coast", "Coast", 5.0, kind="rest")]
        return [Phase("rest", "Rest (baseline)", p.rest_s, kind="rest"),
                Phase("passive", "Passive (motor only)", p.passive_s, kind="passive", patient_view="target"),
                Phase("zero_watt", "0 W (stimulation sustains the motion)", p.zero_watt_s, kind="active",
                      patient_view="target"),
                Phase("active", "Active (against the trainer)", p.active_s, kind="active", patient_view="target"),
                Phase("cooldown", "Cool-down (motor only)", p.cooldown_s, kind="passive", patient_view="target")]

    def setpoints(self, params: FesCadenceParams) -> Sequence[SetPoint]:
        """The throttle mode's live cadence reference (none in the other modes)."""
        return (throttle_setpoint(params),) if params.reference == "throttle" else ()

    def check_patient(self, params: FesCadenceParams, patient: Mapping[str, Any]) -> None:
        """The arming rule at creation: a model must exist and its design's vector margin be >= the minimum."""
        try:
            model = choose_model(params, patient)
            d = design_for(model, params)
        except ValueError as exc:
            refuse(self.id, "model", str(exc))
        if d.vector_margin < params.min_vector_margin:
            refuse(self.id, "min_vector_margin", f"vector margin {d.vector_margin:.3f} < "
                   f"{params.min_vector_margin:g} (thesis 2.3.11): the controller from {model['source']} is not "
                   "robust enough to arm")

    def create_run(self, params: FesCadenceParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        return FesCadenceRun(params, choose_model(params, patient))

    def compute(self, record: RunRecord) -> FesCadenceResults:
        p = FesCadenceParams.model_validate(record.params)
        out = FesCadenceResults(partial=not record.completed, sim_truth=record.sim_truth)
        try:
            model = choose_model(p, record.patient)
            d = design_for(model, p)
        except ValueError:
            return out
        return compute_results(record, p.reference, model, d, out)

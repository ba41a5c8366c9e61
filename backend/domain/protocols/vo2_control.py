"""``vo2_control`` (thesis 5.3.5-5.3.6, 5.4.4): the RST controller sets the work rate the subject follows.

Rest, passive walking (calibration), then the controller is armed "during the last portion of the passive phase"
with the reference at the passive VO2, so its work-rate output starts near zero; then the active phase with a
square-wave VO2 reference whose levels correspond to work rates inside the identified range.  The RST controller
(:mod:`.vo2_design`) sets the target work rate, saturated to 0-50 % of the maximum with the anti-windup of eq.
2.41.  The ideal response is the nominal closed loop (``q^-k lambda B^- / A_m``, eqs. 2.22-2.23; with the
pre-filter, ``A_f``).

Wiring (issue 12): the model is chosen and the controller designed once at creation, so that the arming rule
(vector margin >= 0.5, thesis 2.3.11) refuses a session before it starts (a 422); the run designs it again
through ``ctx.design(..., needed_by="armed")`` (off the loop) and records the model and the controller it used as
a ``controller_design`` event.  The controller is a runner-owned slot (``rst``) claiming the station's
``target_work_rate_w`` actuator: engaged when the armed phase starts (the runner writes the actuator's safe value,
0 W, before), stepped by the runner at the control rate, its terms recorded in ``ctrl_rst``.  Its law
(:class:`Vo2RstLaw`) updates its output once per 20 s window: ``u(k)`` from ``y(k)`` at ``t0 + kT``.
On a resume after a pause the 20 s grid restarts and the controller is re-enabled bumplessly from its last output.
"""

from __future__ import annotations

import math
from concurrent.futures import Future
from typing import Any, Mapping, Sequence

from backend.domain.analysis.vo2_averaging import IdealResponse
from backend.domain.control.rst import RSTController
from backend.domain.design.rst_design import RSTDesign
from backend.domain.devices.base import ChannelSpec, Sample, StationInfo
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolRun, RunContext
from backend.domain.protocols.refusal import refuse
from backend.domain.protocols.vo2_design import choose_design_model, design_controller, model_static_gain, \
    uncertainty_check
from backend.domain.protocols.vo2_loop import phase_window_mean
from backend.domain.protocols.vo2_params import LOKOMAT_STATIONS, Vo2ControlParams, resolve_max_work_rate
from backend.domain.protocols.vo2_reference_models import REFERENCE_MODELS
from backend.domain.protocols.vo2_results import Vo2ControlResults
from backend.domain.protocols.vo2_run import Vo2RunBase, check_vo2_station, vo2_phases
from backend.domain.protocols.util import json_safe, rounded
from backend.domain.runner.components import ControllerSlot, ControlOutput
from backend.domain.runner.record import RunRecord

RST_SLOT = "rst"
TARGET_ACTUATOR = "target_work_rate_w"
DESIGN_EVENT = "controller_design"
ARMING_EVENT = "arming"


def design_for(model: Mapping[str, Any], params: Vo2ControlParams) -> RSTDesign:
    """Pole placement with integral action from ``model`` and the parameters (``vo2_design.design_controller``)."""
    return design_controller(
        model, sample_time_s=params.averaging_period_s, am_rise_time_s=params.am_rise_time_s,
        am_damping=params.am_damping, ao_rise_time_s=params.ao_rise_time_s, ao_damping=params.ao_damping,
        prefilter=(params.prefilter_rise_time_s, params.prefilter_damping) if params.prefilter else None)


def prepare(protocol_id: str, params: Vo2ControlParams, patient: Mapping[str, Any],
            max_work_rate_w: float) -> tuple[dict[str, Any], list[str], RSTDesign]:
    """Choose the model, design the controller and apply the arming rule (refusals are 422s)."""
    custom = params.custom_model.model_dump() if params.custom_model is not None else None
    try:
        model, notes = choose_design_model(params.design_model, patient, custom, params.min_model_fit_pct,
                                           REFERENCE_MODELS)
    except ValueError as exc:
        refuse(protocol_id, "design_model", str(exc))
    try:
        design = design_for(model, params)
    except ValueError as exc:
        refuse(protocol_id, "design_model", f"the controller cannot be designed from {model.get('source')}: {exc}")
    if design.vector_margin < params.min_vector_margin:
        if not params.vector_margin_override_reason:
            refuse(protocol_id, "vector_margin_override_reason",
                   f"vector margin {design.vector_margin:.3f} < {params.min_vector_margin:g} (thesis 2.3.11): the "
                   f"controller designed from {model.get('source')} is not robust enough to arm; a clinician may "
                   "override it with a reason")
        notes.append(f"vector margin {design.vector_margin:.3f} below {params.min_vector_margin:g}, armed on the "
                     f"clinician's override: {params.vector_margin_override_reason}")
    robust = uncertainty_check(design, model, params.robust_rise_time_band, params.prefilter)
    model["uncertainty_check"] = robust
    if not robust["passed"]:
        if not params.robustness_override_reason:
            refuse(protocol_id, "robustness_override_reason",
                   f"over the design model's 95 % confidence region {robust['reason']} (issue 15): the controller "
                   f"designed from {model.get('source')} is not robust enough to arm; a clinician may override it "
                   "with a reason")
        notes.append(f"the check over the model's confidence region failed ({robust['reason']}), armed on the "
                     f"clinician's override: {params.robustness_override_reason}")
    elif not robust["checked"]:
        notes.append(f"no check over a confidence region: {robust['reason']}")
    rng = model.get("work_rate_range_w")
    if isinstance(rng, (list, tuple)) and len(rng) == 2:
        lo, hi = params.reference_low_fraction * max_work_rate_w, params.reference_high_fraction * max_work_rate_w
        if lo < float(rng[0]) - 1e-6 or hi > float(rng[1]) + 1e-6:
            notes.append(f"the reference levels ask for {lo:.1f}-{hi:.1f} W, outside the identified range "
                         f"{float(rng[0]):.1f}-{float(rng[1]):.1f} W (thesis 5.3.6)")
    if params.reference_high_fraction > params.max_target_fraction:
        notes.append("the high reference level needs more than the saturation limit allows: the target will "
                     "saturate")
    return model, notes, design


class Vo2RstLaw:
    """The RST controller as a control law (``runner.components.ControlLaw``): ``window`` gives it ``y(k)`` and
    computes ``u(k)`` (the reference and the ideal response too); ``step`` holds ``u`` for the runner."""

    def __init__(self, design: RSTDesign, params: Vo2ControlParams, u_max_w: float, y_base: float,
                 levels: tuple[float, float]) -> None:
        self.params = params
        self.controller = RSTController.from_design(design, output_low=0.0, output_high=u_max_w,
                                                    anti_windup=params.anti_windup, use_prefilter=params.prefilter)
        am = design.prefilter_den if params.prefilter and design.prefilter_den else design.Am
        self.ideal = IdealResponse(am, delay_samples=design.delay, b_minus=design.B_minus, y0=0.0)
        self.ideal.reset(y_base)
        self.controller.enable(0.0)
        self.y_base = y_base
        self.levels = levels
        self.active_t0: float | None = None
        self.u = 0.0
        self.v = 0.0
        self.r = y_base
        self.y_ideal = y_base

    def reference_at(self, t_s: float) -> float:
        if self.active_t0 is None:
            return self.y_base
        half = 0.5 * self.params.square_period_s
        i = int(math.floor((t_s - self.active_t0) / half + 1e-9)) + (1 if self.params.square_first == "high" else 0)
        return self.levels[0] if i % 2 == 0 else self.levels[1]

    def window(self, t_s: float, y: float | None) -> dict[str, Any]:
        self.r = self.reference_at(t_s)
        self.y_ideal = self.ideal.step(self.r)
        if y is not None:
            self.u = self.controller.step(self.r, y)
            self.v = self.controller.terms().get("v", self.u)
        return {"reference_ml_min": self.r, "ideal_ml_min": self.y_ideal, "target_w": self.u, "v_w": self.v,
                "saturated": bool(y is not None and abs(self.v - self.u) > 1e-9), "missing": y is None}

    def resume(self) -> None:
        self.controller.enable(self.u)  # bumpless from the last output, at the next measurement

    def step(self, t_s: float) -> ControlOutput:
        return ControlOutput({TARGET_ACTUATOR: max(0.0, self.u)},
                             {"u_w": self.u, "v_w": self.v, "reference_ml_min": self.r, "ideal_ml_min": self.y_ideal})


class Vo2ControlRun(Vo2RunBase):
    def __init__(self, params: Vo2ControlParams, info: StationInfo, patient: Mapping[str, Any],
                 max_work_rate_w: float, model: dict[str, Any], notes: list[str], design: RSTDesign) -> None:
        super().__init__(params, info, patient, max_work_rate_w, target_phases=("armed", "active"),
                         after_passive="armed")
        self.cp = params
        self.model = model
        self.notes = list(notes)
        #: the design at creation (the arming rule's); the run's own comes from ctx.design
        self.design = design
        self.u_max_w = params.max_target_fraction * max_work_rate_w
        self.w_levels = (params.reference_low_fraction * max_work_rate_w,
                         params.reference_high_fraction * max_work_rate_w)
        self.law: Vo2RstLaw | None = None
        self._design: Future[RSTDesign] | None = None
        self._design_recorded = False
        self._arming: tuple[float, tuple[float, float]] | None = None
        #: every window's VO2 so far (this session's passive VO2 at arming)
        self._windows: list[dict[str, Any]] = []

    def controllers(self) -> tuple[ControllerSlot, ...]:
        return (ControllerSlot(RST_SLOT, (TARGET_ACTUATOR,), None, terms=(
            ChannelSpec("u_w", "W", 0.0, 500.0, role="command"),
            ChannelSpec("v_w", "W", -1000.0, 1000.0, role="estimate"),
            ChannelSpec("reference_ml_min", "ml/min", 0.0, 8000.0, role="reference"),
            ChannelSpec("ideal_ml_min", "ml/min", 0.0, 8000.0, role="reference"),
        ), description="RST VO2 controller (thesis 5.3.5): target work rate from the 20 s VO2"),)

    def on_start(self, ctx: RunContext) -> None:
        super().on_start(ctx)
        self._design = ctx.design("rst", design_for, self.model, self.cp, needed_by="armed")

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        super().on_phase_end(phase, ctx)
        if phase.name == "passive":
            self._arm_reference(ctx)

    def _arm_reference(self, ctx: RunContext) -> None:
        """The reference at arming and the square wave's levels (steady VO2 of the level work rates under the
        design model, above it)."""
        session_y = phase_window_mean(self._windows, "passive", self.cp.passive_vo2_window_s)
        stored = self.model.get("passive_vo2_ml_min")
        if self.cp.arming_reference == "identification" and stored is not None:
            y_base: float | None = float(stored)
            src = "identification's passive VO2"
        else:
            y_base = session_y if session_y is not None else (float(stored) if stored else None)
            src = "this session's passive VO2"
        if y_base is None:
            ctx.fault("no passive VO2 measured: the gas analyser delivered no breaths in the passive phase")
            return
        gain = model_static_gain(self.design.A, self.design.B)
        lo, hi = y_base + gain * self.w_levels[0], y_base + gain * self.w_levels[1]
        self._arming = (y_base, (lo, hi))
        ctx.event(ARMING_EVENT, f"VO2 reference at arming {y_base:.0f} ml/min ({src}); square wave "
                  f"{lo:.0f}/{hi:.0f} ml/min",
                  {"arming_reference_ml_min": y_base, "source": src, "session_passive_vo2_ml_min": session_y,
                   "levels_ml_min": [lo, hi]})

    def on_window(self, row: dict[str, Any], ctx: RunContext) -> None:
        self._windows.append({"phase": row["phase"], "t_s": row["t_s"], "vo2_ml_min": row["vo2_ml_min"]})
        if row["phase"] in self.target_phases and self.law is not None:
            row.update(self.law.window(row["t_s"], row["vo2_ml_min"]))
            self.walk.target_w = self.law.u

    def target_phase_started(self, phase: Phase, ctx: RunContext) -> None:
        self.walk.visible = self.cp.show_estimate
        if phase.name == "armed":
            self._engage(ctx)
            self.walk.message = "Walk with the machine; follow the target when it appears."
        elif phase.name == "active":
            self.walk.message = ""
            if self.law is not None:
                self.law.active_t0 = ctx.t_s

    def _record_design(self, ctx: RunContext) -> RSTDesign | None:
        """The controller the run designed (``ctx.design``), recorded as a ``controller_design`` event as soon as
        it is done (so that a session ended before arming still reports the controller it would have used)."""
        fut = self._design
        if fut is None or not fut.done() or fut.exception() is not None:
            return None
        d = fut.result()
        if not self._design_recorded:
            self._design_recorded = True
            ctx.event(DESIGN_EVENT, f"VO2 controller designed, vector margin {d.vector_margin:.3f}", {
                "model": self.model, "notes": self.notes, "A": list(d.A), "B": list(d.B), "design": d.to_dict(),
                "vector_margin": d.vector_margin, "min_vector_margin": self.cp.min_vector_margin,
                "override_reason": self.cp.vector_margin_override_reason, "model_source": self.model["source"]})
        return d

    def _engage(self, ctx: RunContext) -> None:
        """Arm: the controller the run designed (recorded), its law engaged in the runner's slot."""
        self.vo2.reanchor(ctx.t_s)
        d = self._record_design(ctx)
        if d is None or self._arming is None:
            ctx.fault("the controller cannot be armed: no design or no reference at arming")
            return
        y_base, levels = self._arming
        self.law = Vo2RstLaw(d, self.cp, self.u_max_w, y_base, levels)
        ctx.engage(RST_SLOT, self.law)
        ctx.event("setting", f"VO2 controller armed, vector margin {d.vector_margin:.3f}",
                  {"vector_margin": round(d.vector_margin, 4), "R": list(d.R), "S": list(d.S), "T": list(d.T)})

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        if not self._design_recorded:
            self._record_design(ctx)
        return super().step(t_s, samples, ctx)

    def update_target(self, t_s: float) -> None:
        self.walk.target_w = self.law.u if self.law is not None else 0.0

    def on_resume(self, ctx: RunContext) -> None:
        super().on_resume(ctx)
        if self.law is not None:
            self.vo2.reanchor(ctx.t_s)
            self.law.resume()

    def live_extra(self) -> dict[str, Any]:
        law = self.law
        return {"controller": {
            "armed": law is not None, "v_w": rounded(law.v if law else 0.0, 2),
            "saturated": bool(law is not None and abs(law.v - law.u) > 1e-9),
            "limits_w": [0.0, round(self.u_max_w, 2)], "vector_margin": round(self.design.vector_margin, 3)}}


class Vo2Control(ProtocolDefinition[Vo2ControlParams]):
    id = "vo2_control"
    title = "VO2 control (RST, square-wave reference)"
    description = (
        "Rest, passive walking (calibration), the RST controller armed at the passive VO2, then a "
        "square-wave VO2 reference: the controller sets the target work rate (0-50 % of the maximum) "
        "that the patient follows; heart-rate and VO2 ceilings pause the test (thesis 5.3.5-5.4.4)."
    )
    stations = LOKOMAT_STATIONS
    Params = Vo2ControlParams
    Results = Vo2ControlResults

    def phases(self, params: Vo2ControlParams) -> list[Phase]:
        return vo2_phases(params) + [
            Phase("armed", "Passive walking, controller armed", params.armed_s, "target", kind="control",
                  role="arming", guide="none"),
            Phase("active", "Active walking: follow the target", params.active_s, "target", kind="control",
                  role="tracking", guide="none"),
        ]

    def check_station(self, station: StationInfo) -> None:
        super().check_station(station)
        check_vo2_station(station)

    def create_run(self, params: Vo2ControlParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        m, _ = resolve_max_work_rate(self.id, params, patient)
        model, notes, design = prepare(self.id, params, patient, m)
        return Vo2ControlRun(params, station, patient, m, model, notes, design)

    def compute(self, record: RunRecord) -> Vo2ControlResults:
        from backend.domain.protocols.vo2_control_results import control_results

        return Vo2ControlResults.model_validate(json_safe(control_results(record)))

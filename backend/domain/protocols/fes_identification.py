"""FES trike cadence identification (thesis 3.3.2, 3.4.1): PRBS on the motor throttle, the ARX order table of
Table 3.1, and the chosen model stored on the patient for ``fes_cadence``.

The plan: ``rest`` (throttle 0), ``spin_up`` (the throttle at the middle of the PRBS levels, to the operating
point), ``prbs`` (the throttle switches between two levels, thesis 3.3.2: "by applying a PRBS as a voltage
input, a cadence response was elicited"), ``coast`` (throttle 0).  The rider is absent (the thesis's set-up)
or passive: no stimulation controller is declared, so every stimulator channel stays at its safe value (0) for
the whole session.

The identification samples at the thesis's 0.2 s: a runner controller slot at 5 Hz claims the throttle and
records, at each of its steps, the throttle it writes ``u(t)`` (V) and the cadence it has just read ``y(t)``
(mrad/s: the units that make eq. 3.1's static gain of 839 physical, see ``sim_devices/fes_trike/station.py``).
``compute(record)`` then removes the operating point (thesis eqs. 2.1-2.2), estimates each ARX order of Table
3.1 on the first half of the PRBS and scores it on the second (fit of eq. 2.15, simulated as MATLAB's
``compare``: ``backend/domain/design/arx.py``), and picks the model with arx.py's rule (fit minus 4 points per
parameter: the rule that reproduces the thesis's choice of arx112).  PRBS: the thesis does not give its levels
or holds; ours are 2.0/3.5 V with holds of 1-4 s (``prbs.py``'s maximum-length sequence), long enough for the
cadence to approach each level (its time constant is about 0.7 s).

Safety: the throttle is 0-5 V on its ActuatorSpec (the supervisor clamps); an overspeed suspender pauses the
session (throttle 0) above ``max_cadence_rpm`` and resumes by itself once the cadence is back below 80 % of it.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from pydantic import BaseModel, Field, model_validator

from backend.domain.control.fes_stimulation import CRANK_ESTIMATE, CrankEstimator
from backend.domain.design.arx import ArxModel, identify_arx, simulate_arx
from backend.domain.design.prbs import hold_lengths, prbs
from backend.domain.devices.base import ChannelSpec, Sample, StationInfo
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
from backend.domain.runner.record import RunRecord

CONTROL_RATE_HZ = 50.0
SAMPLE_TIME_S = 0.2                       # thesis 3.3.3: "a sample time of 0.2 s was used for all the tests"
MRAD_S_PER_RPM = 2.0 * math.pi / 60.0 * 1000.0
MODEL_KEY = "fes_cadence_model"
#: Table 3.1's orders (na, nb+1, k) and the thesis's fits (%), for the side-by-side comparison
TABLE_3_1: dict[tuple[int, int, int], float] = {
    (1, 1, 1): 81.0, (1, 1, 2): 89.0, (1, 1, 3): 78.0, (2, 1, 1): 90.6, (2, 1, 2): 89.5, (2, 1, 3): 63.7,
    (3, 1, 1): 91.0, (3, 1, 2): 89.5, (3, 1, 3): 70.8, (4, 1, 1): 91.5, (4, 1, 2): 89.3, (4, 1, 3): 70.1}
#: eq. 3.1
THESIS_EQ_3_1 = {"a1": -0.7456, "b": 213.4, "k": 2, "static_gain_mrad_s_per_v": 213.4 / (1.0 - 0.7456)}
TERMS = (ChannelSpec("throttle_v", "V", 0.0, 5.0, role="command"),
         ChannelSpec("cadence_mrad_s", "mrad/s", -25000.0, 25000.0, role="measured"),
         ChannelSpec("prbs", "", 0.0, 1.0, role="flag"))


class FesIdentificationParams(ProtocolParams):
    rest_s: float = Field(5.0, ge=0.0, le=120.0, description="throttle off before the test (s)")
    spin_up_s: float = Field(10.0, ge=2.0, le=120.0, description="throttle at mid-level to the operating point (s)")
    prbs_s: float = Field(120.0, ge=20.0, le=1200.0, description="duration of the PRBS (s)")
    prbs_low_v: float = Field(2.0, ge=0.0, le=5.0, description="low throttle level (V)")
    prbs_high_v: float = Field(3.5, ge=0.0, le=5.0, description="high throttle level (V)")
    prbs_min_hold_s: float = Field(1.0, ge=0.2, le=10.0, description="shortest PRBS hold (s)")
    prbs_max_hold_s: float = Field(4.0, ge=0.4, le=30.0, description="longest PRBS hold (s)")
    coast_s: float = Field(5.0, ge=0.0, le=60.0, description="throttle off after the test (s)")
    split: float = Field(0.5, ge=0.2, le=0.8, description="fraction of the PRBS used for estimation")
    penalty_pct_per_parameter: float = Field(4.0, ge=0.0, le=20.0, description="order choice: fit points per "
                                             "parameter (arx.py)")
    max_cadence_rpm: float = Field(70.0, gt=5.0, le=120.0, description="overspeed: the session pauses (rpm)",
                                   json_schema_extra=SAFETY)

    @model_validator(mode="after")
    def _levels(self) -> "FesIdentificationParams":
        if not self.prbs_high_v > self.prbs_low_v:
            raise ValueError("prbs_high_v must be above prbs_low_v")
        if self.prbs_max_hold_s < 2 * self.prbs_min_hold_s:
            raise ValueError("prbs_max_hold_s must be at least twice prbs_min_hold_s (a maximum-length sequence)")
        return self


def throttle_sequence(p: FesIdentificationParams, seed: int) -> np.ndarray:
    """The PRBS throttle (V), one value per 0.2 s sample (``prbs.py``'s maximum-length sequence)."""
    n = int(round(p.prbs_s / SAMPLE_TIME_S))
    lo, hi = max(1, int(round(p.prbs_min_hold_s / SAMPLE_TIME_S))), int(round(p.prbs_max_hold_s / SAMPLE_TIME_S))
    return prbs(n, low=p.prbs_low_v, high=p.prbs_high_v, min_hold=lo, max_hold=max(hi, 2 * lo), seed=seed,
                sample_time_s=SAMPLE_TIME_S).values


class ThrottleSchedule:
    """An open-loop law on the throttle: ``values[i]`` from ``t0 + i * 0.2 s`` (the last value held), with the
    cadence just read recorded beside it, so that the record holds the aligned ``u(t), y(t)`` pairs."""

    def __init__(self, ctx: RunContext, t0_s: float, values: Sequence[float], prbs_flag: bool) -> None:
        self.ctx, self.t0, self.values, self.flag = ctx, t0_s, list(values), prbs_flag

    def step(self, t_s: float) -> ControlOutput:
        i = min(max(int(round((t_s - self.t0) / SAMPLE_TIME_S)), 0), len(self.values) - 1)
        u = float(self.values[i])
        y = self.ctx.estimate("crank").get("cadence_rpm", math.nan) * MRAD_S_PER_RPM
        return ControlOutput({"throttle_v": u},
                             {"throttle_v": u, "cadence_mrad_s": y, "prbs": 1.0 if self.flag else 0.0})


class FesIdentificationRun(ProtocolRun[FesIdentificationParams]):
    control_rate_hz = CONTROL_RATE_HZ

    def __init__(self, params: FesIdentificationParams) -> None:
        self.p = params

    def components(self) -> Components:
        return Components(
            controllers=(ControllerSlot("throttle", ("throttle_v",), rate_hz=1.0 / SAMPLE_TIME_S, terms=TERMS,
                                        description="open-loop PRBS throttle (thesis 3.3.2)"),),
            estimators=(EstimatorSlot("crank", CRANK_ESTIMATE, CrankEstimator()),),
            suspenders=(Suspender("overspeed", "crank.cadence_rpm", "ceil", self.p.max_cadence_rpm,
                                  0.8 * self.p.max_cadence_rpm, resume_after_s=2.0, unit="rpm"),))

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "spin_up":
            mid = 0.5 * (self.p.prbs_low_v + self.p.prbs_high_v)
            ctx.engage("throttle", ThrottleSchedule(ctx, ctx.t_s, [mid], False))
        elif phase.name == "prbs":
            seq = throttle_sequence(self.p, ctx.seed)
            ctx.event("setting", "PRBS throttle", {"n": int(seq.size), "low_v": self.p.prbs_low_v,
                                                   "high_v": self.p.prbs_high_v})
            ctx.engage("throttle", ThrottleSchedule(ctx, ctx.t_s, seq.tolist(), True))
        else:
            ctx.disengage("throttle")

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        return {}


class OrderRow(BaseModel):
    name: str
    na: int
    nb1: int
    k: int
    A: list[float]
    B: list[float]
    fit_pct: float | None
    thesis_fit_pct: float | None


class CadenceModel(BaseModel):
    """The chosen model ``A(q^-1) y = q^-k B(q^-1) u`` (u in V, y in mrad/s, about the operating point)."""

    name: str
    A: list[float]
    B: list[float]
    k: int
    sample_time_s: float
    fit_pct: float | None
    static_gain_mrad_s_per_v: float | None
    time_constant_s: float | None
    #: 10-90 % of the model's step response, and the time from the step to 90 % (the delay included): eq. 3.1
    #: gives 1.4 s and 1.8 s (on the 0.2 s grid), the latter nearest the thesis's "rise time of approximately
    #: 2 seconds" (3.4.1)
    rise_time_s: float | None
    time_to_90_pct_s: float | None
    u0_v: float
    y0_mrad_s: float
    units: str = "throttle V -> cadence mrad/s"


class FesIdentificationResults(ProtocolResults):
    n_samples: int = 0
    #: interruptions of the PRBS (pauses); only the longest unbroken run is identified
    gaps: int = 0
    prbs: dict[str, Any] | None = None
    order_table: list[OrderRow] = Field(default_factory=list)
    selected: CadenceModel | None = None
    choice_rule: str | None = None
    thesis_eq_3_1: dict[str, float] = Field(default_factory=lambda: dict(THESIS_EQ_3_1))
    compared_with_eq_3_1: dict[str, float] | None = None
    identification_error: str | None = None
    patient_updates: dict[str, Any] | None = None


def _r(x: float | None, n: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), n)


def _model_summary(m: ArxModel, u0: float, y0: float) -> CadenceModel:
    """Gain, time constant (first-order: ``-Ts / ln(-a1)``) and 10-90 % rise time of the model's step."""
    gain = sum(m.B) / sum(m.A) if abs(sum(m.A)) > 1e-9 else None
    tau = -SAMPLE_TIME_S / math.log(-m.A[1]) if m.na == 1 and 0.0 < -m.A[1] < 1.0 else None
    step = simulate_arx(m, np.ones(200))
    rise = to90 = None
    if gain is not None and gain > 0 and np.isfinite(step).all():
        final = step[-1]
        i10, i90 = int(np.argmax(step >= 0.1 * final)), int(np.argmax(step >= 0.9 * final))
        rise, to90 = (i90 - i10) * SAMPLE_TIME_S, i90 * SAMPLE_TIME_S
    return CadenceModel(name=m.name, A=[round(a, 6) for a in m.A], B=[round(b, 4) for b in m.B], k=m.k,
                        sample_time_s=SAMPLE_TIME_S, fit_pct=_r(m.fit_pct, 2), static_gain_mrad_s_per_v=_r(gain, 2),
                        time_constant_s=_r(tau), rise_time_s=_r(rise, 2), time_to_90_pct_s=_r(to90, 2),
                        u0_v=round(u0, 4), y0_mrad_s=round(y0, 2))


class FesIdentification(ProtocolDefinition[FesIdentificationParams]):
    id = "fes_identification"
    title = "FES trike: cadence identification (PRBS, thesis 3.3.2)"
    description = ("PRBS on the hub motor's throttle with the rider absent or passive; ARX order table as thesis "
                   "Table 3.1; the chosen model is stored on the patient for cadence control.")
    stations = ("fes_trike",)
    Params = FesIdentificationParams
    Results = FesIdentificationResults

    def phases(self, params: FesIdentificationParams) -> list[Phase]:
        return [Phase("rest", "Rest (motor off)", params.rest_s, kind="rest"),
                Phase("spin_up", "Spin up to the operating point", params.spin_up_s, kind="passive"),
                Phase("prbs", "PRBS on the throttle", params.prbs_s, kind="prbs", role="identification"),
                Phase("coast", "Coast (motor off)", params.coast_s, kind="rest")]

    def create_run(self, params: FesIdentificationParams, station: StationInfo,
                   patient: Mapping[str, Any]) -> ProtocolRun[FesIdentificationParams]:
        return FesIdentificationRun(params)

    def compute(self, record: RunRecord) -> FesIdentificationResults:
        """The order table and model from the recorded ``u(t), y(t)`` of the PRBS phase (module docstring)."""
        p = FesIdentificationParams.model_validate(record.params)
        out = FesIdentificationResults(partial=not record.completed, sim_truth=record.sim_truth)
        phase = record.phase("prbs")
        if phase is None or not record.has("ctrl_throttle"):
            return out.model_copy(update={"identification_error": "the PRBS phase did not run"})
        w = record.stream("ctrl_throttle").window(phase.t_start_s, phase.t_end_s or record.end_t_s)
        keep = w.column("prbs") == 1.0
        t, u, y = w.t_s[keep], w.column("throttle_v")[keep], w.column("cadence_mrad_s")[keep]
        ok = np.isfinite(u) & np.isfinite(y)
        t, u, y = t[ok], u[ok], y[ok]
        # a pause (the overspeed suspender, a person) leaves a gap: ARX regressors must not span it, so the
        # longest unbroken run of samples is identified
        breaks = np.flatnonzero(np.diff(t) > 1.5 * SAMPLE_TIME_S) + 1
        runs = np.split(np.arange(t.size), breaks) if t.size else []
        longest = max(runs, key=len) if runs else np.arange(0)
        u, y = u[longest], y[longest]
        holds = hold_lengths(u)
        prbs_info = {"low_v": p.prbs_low_v, "high_v": p.prbs_high_v, "samples": int(u.size),
                     "min_hold_s": _r(float(holds[1:-1].min()) * SAMPLE_TIME_S if holds.size > 2 else None, 2),
                     "max_hold_s": _r(float(holds[1:-1].max()) * SAMPLE_TIME_S if holds.size > 2 else None, 2)}
        out = out.model_copy(update={"n_samples": int(u.size), "prbs": prbs_info, "gaps": int(breaks.size)})
        try:
            ident = identify_arx(u, y, list(TABLE_3_1), split=p.split,
                                 penalty_pct_per_parameter=p.penalty_pct_per_parameter)
        except ValueError as exc:
            return out.model_copy(update={"identification_error": str(exc)})
        rows = [OrderRow(name=m.name, na=m.na, nb1=m.nb1, k=m.k, A=[round(a, 6) for a in m.A],
                         B=[round(b, 4) for b in m.B], fit_pct=_r(m.fit_pct, 2),
                         thesis_fit_pct=TABLE_3_1.get((m.na, m.nb1, m.k))) for m in ident.models]
        best = _model_summary(ident.best, ident.u0, ident.y0)
        arx112 = next(m for m in ident.models if m.name == "arx112")
        compared = {"a1": round(arx112.A[1], 4), "b": round(arx112.B[0], 2),
                    "static_gain_mrad_s_per_v": round(arx112.B[0] / (1.0 + arx112.A[1]), 1),
                    "fit_pct": _r(arx112.fit_pct, 2) or 0.0, "thesis_fit_pct": TABLE_3_1[(1, 1, 2)]}
        stored = {**best.model_dump(mode="json"), "order_table": {r.name: r.fit_pct for r in rows},
                  "throttle_range_v": [p.prbs_low_v, p.prbs_high_v]}
        return out.model_copy(update={
            "order_table": rows, "selected": best, "compared_with_eq_3_1": compared,
            "choice_rule": f"maximal fit - {ident.penalty_pct_per_parameter:g} points per parameter (arx.py)",
            "patient_updates": {"models": {MODEL_KEY: stored}} if record.completed else None})

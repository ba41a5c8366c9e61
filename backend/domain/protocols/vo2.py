"""VO2 protocols of thesis chapter 5: ``vo2_identification`` and ``vo2_control``.

The plant (thesis Fig. 5.3) is the subject following a reference work rate by biofeedback (the inner loop of
chapter 4, :mod:`.work_rate_feedback`) and their oxygen uptake responding to the work done; VO2 is measured
breath
by breath and averaged over 20 s periods in real time (5.3.3, Fig. 5.2; ``BreathAverager``).

``vo2_identification`` (5.3.4, 5.3.6): rest (baseline VO2), passive walking (the work-rate estimator's passive
model), then a PRBS reference work rate between 25 % and 50 % of the patient's maximum "such that the longest
time
between a change in work rate levels was approximately equal to the expected rise time" (200 s, 5.5); ARX
models
of the orders of Table 5.2 fitted on the first part and validated on the rest (eq. 2.15), one chosen by
``choose_model`` (fit minus 4 points per parameter, which picks arx111 as the thesis did); stored on the
patient.

``vo2_control`` (5.3.5-5.3.6, 5.4.4): rest, passive walking (calibration), then the controller is armed
"during
the last portion of the passive phase" with the reference at the passive VO2, so its work-rate output starts
near
zero; then the active phase with a square-wave VO2 reference whose levels correspond to work rates inside the
identified range; the RST controller (:mod:`.vo2_design`) sets the target work rate the subject follows,
saturated
to 0-50 % of the maximum with the anti-windup of eq. 2.41.  The ideal response is the nominal closed loop
(``q^-k lambda B^- / A_m``, eqs. 2.22-2.23; with the pre-filter, ``A_f``).

Both have a suspender: heart rate above ``hr_ceiling_bpm`` for ``hr_ceiling_hold_s``, or a 20 s VO2 average
above
``vo2_ceiling_fraction`` of the patient's VO2 peak, pauses the session with an alarm (``ctx.request_pause``);
a
person resumes it.  While paused the station is safe (the orthosis stops); on resume the 20 s grid restarts
and the
controller is re-enabled bumplessly from its last output.

Sample convention (docs/vo2.md): ``u(k)`` is the reference work rate held over ``[t0 + kT, t0 + (k+1)T)``,
``y(k)``
the average over ``[t0 + (k-1)T, t0 + kT)``, available at ``t0 + kT``: the averaging is arx111's one sample of
delay, and at ``t0 + kT`` the controller computes ``u(k)`` from ``y(k)``.

Choices the thesis leaves open (all parameters, stated):

* durations: identification rest 300 s, passive 300 s, PRBS 2000 s with its first 200 s left out of the
  identification (the walk from 0 W to the PRBS levels); control rest 180 s, passive 300 s, armed 120 s,
  active
  1600 s (a square wave of period 800 s, two levels of 400 s, twice the rise time);
* PRBS holds drawn between 40 s and the rise time (``prbs_method="random"``), or a maximum-length sequence;
* the square wave's levels: the steady VO2 of work rates at 30 % and 45 % of the maximum under the design
  model,
  above the VO2 at arming;
* the arming reference: the passive VO2 measured in *this* session's passive phase (``arming_reference =
  "session"``, default, so that the output really starts near zero despite day-to-day variation) or the one
  stored by the identification (``"identification"``, the thesis's literal wording);
* the estimate is shown to the subject (``show_estimate``, default true): the thesis's inner loop is chapter
  4's
  volitional feedback (5.3.5: "the success of the overall control loop depends on the ability of the subject
  to
  match the reference work rate via the volitional feedback control method described in the previous chapter";
  Fig. 5.8 plots the estimated work rates).  With ``show_estimate = false`` the display shows the target only.
  Identification and control must use the same setting: it is part of the plant.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Literal, Mapping, Sequence

import numpy as np
from pydantic import ConfigDict, Field, field_validator, model_validator

from backend.domain.analysis.vo2_averaging import AveragedSample, BreathAverager, IdealResponse
from backend.domain.control.rst import RSTController
from backend.domain.design.arx import ArxModel, identify_arx
from backend.domain.design.prbs import hold_lengths, prbs
from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import (
    SAFETY,
    FiniteModel,
    Phase,
    ProtocolDefinition,
    ProtocolParams,
    ProtocolRun,
    RunContext,
)
from backend.domain.protocols.refusal import refuse
from backend.domain.protocols.vo2_design import (
    VO2_MODEL_KEY,
    choose_design_model,
    closed_loop_check,
    cross_subject_check,
    design_controller,
    model_is_stable,
    model_static_gain,
    model_time_constant_s,
    thesis_model,
)
from backend.domain.protocols.vo2_reference_models import REFERENCE_MODELS
from backend.domain.protocols.work_rate_feedback import (
    FeedbackSample,
    TrackingStats,
    check_work_rate_station,
    json_safe,
    rounded,
)
from backend.domain.protocols.work_rate_tests import (
    LOKOMAT_STATIONS,
    WorkRateParams,
    WorkRateRun,
    resolve_max_work_rate,
    truth_note,
)

BREATH_STREAM = "breath"
HR_STREAM = "heart_rate"
VO2_CHANNEL = "vo2_ml_min"
HR_CHANNEL = "hr_bpm"
VO2_RECORD = "vo2_loop"
#: design_model values besides "reference:<preset>" (vo2_design.py)
DESIGN_MODEL_SOURCES = ("auto", "patient", "thesis_eq_5_2", "custom")

#: thesis Table 5.2's orders (na, nb1, k)
TABLE_5_2_ORDERS: tuple[tuple[int, int, int], ...] = tuple(
    (na, nb1, k) for na in (1, 2, 3, 4) for nb1 in (1,) for k in (1, 2, 3, 4)
)


def vo2_record_spec(period_s: float) -> StreamSpec:
    return StreamSpec(
        VO2_RECORD,
        1.0 / period_s,
        (
            ChannelSpec("vo2_avg_ml_min", "ml/min", 0.0, 8000.0),
            ChannelSpec("n_breaths", "1", 0.0, 100.0),
            ChannelSpec("reference_w", "W", 0.0, 500.0),
            ChannelSpec("reference_ml_min", "ml/min", 0.0, 8000.0),
            ChannelSpec("ideal_ml_min", "ml/min", 0.0, 8000.0),
            ChannelSpec("target_w", "W", 0.0, 500.0),
            ChannelSpec("controller_v_w", "W", -1000.0, 1000.0),
            ChannelSpec("mean_estimate_w", "W", -200.0, 500.0),
        ),
    )


# ============================================================================================== parameters


class Vo2Params(WorkRateParams):
    rest_s: float = Field(300.0, ge=5.0, le=1800.0, description="rest phase: baseline VO2 (s)")
    passive_s: float = Field(
        300.0, ge=30.0, le=1800.0, description="passive walking: calibration, passive VO2 (s)"
    )
    averaging_period_s: float = Field(
        20.0, ge=5.0, le=60.0, description="VO2 averaging period = sample time (thesis: 20 s)"
    )
    breath_max_hold_s: float = Field(
        30.0,
        ge=5.0,
        le=120.0,
        description="a breath value is held at most this long (a silent analyser "
        "gives missing samples, not a constant VO2) (s)",
    )
    passive_vo2_window_s: float = Field(
        60.0, ge=20.0, le=900.0, description="end of the passive phase averaged for the passive VO2 (s)"
    )
    show_estimate: bool = Field(
        True,
        description="show the work-rate estimate with the target (chapter 4's "
        "volitional feedback); false: target only",
    )
    hr_ceiling_bpm: float = Field(
        170.0, json_schema_extra=SAFETY,
        ge=60.0, le=230.0, description="suspender: heart-rate ceiling (1/min)"
    )
    hr_ceiling_hold_s: float = Field(5.0, json_schema_extra=SAFETY, ge=0.0, le=60.0,
                                     description="... exceeded for this long (s)")
    vo2_ceiling_fraction: float = Field(
        0.8, json_schema_extra=SAFETY,
        ge=0.05, le=1.0, description="suspender: 20 s VO2 above this fraction of the VO2 peak"
    )
    vo2_peak_ml_min: float | None = Field(
        None, json_schema_extra=SAFETY,
        ge=100.0, le=8000.0, description="VO2 peak (ml/min); default: the patient record's"
    )


class Vo2IdentificationParams(Vo2Params):
    prbs_s: float = Field(2000.0, ge=200.0, le=7200.0, description="PRBS phase (s)")
    low_fraction: float = Field(0.25, ge=0.0, lt=1.0, description="PRBS low level, fraction of the maximum")
    high_fraction: float = Field(0.5, gt=0.0, le=1.0, description="PRBS high level, fraction of the maximum")
    expected_rise_time_s: float = Field(
        200.0, ge=20.0, le=1200.0, description="longest PRBS hold (the expected rise time, thesis 5.3.4)"
    )
    min_hold_s: float = Field(40.0, ge=5.0, le=600.0, description="shortest PRBS hold (s)")
    prbs_method: Literal["random", "mls"] = Field("random", description="PRBS generator (design/prbs.py)")
    discard_s: float = Field(
        200.0, ge=0.0, le=1800.0, description="start of the PRBS left out of the identification (s)"
    )
    split: float = Field(0.5, ge=0.2, le=0.8, description="fraction of the samples used for estimation")
    orders: list[tuple[int, int, int]] | None = Field(
        None, description="ARX orders [na, nb1, k]; default Table 5.2's"
    )

    @model_validator(mode="after")
    def _checks(self) -> "Vo2IdentificationParams":
        if self.high_fraction <= self.low_fraction:
            raise ValueError("high_fraction must be above low_fraction")
        if self.min_hold_s > self.expected_rise_time_s:
            raise ValueError("min_hold_s must not exceed expected_rise_time_s")
        if self.prbs_s - self.discard_s < 20 * self.averaging_period_s:
            raise ValueError("prbs_s - discard_s must leave at least 20 averaging periods")
        return self


class ModelIn(FiniteModel):
    """A VO2 model given in the parameters: finite coefficients (no NaN stored), bounded lengths."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    A: list[float] = Field(min_length=1, max_length=64)
    B: list[float] = Field(min_length=1, max_length=64)
    k: int = Field(ge=1, le=10)
    label: str = Field("custom", max_length=200)
    sample_time_s: float = Field(20.0, gt=0.0, le=3600.0)


class Vo2ControlParams(Vo2Params):
    rest_s: float = Field(180.0, ge=5.0, le=1800.0, description="rest phase (s)")
    armed_s: float = Field(
        120.0,
        ge=20.0,
        le=1200.0,
        description="end of the passive walking with the controller armed (thesis 5.3.6) (s)",
    )
    active_s: float = Field(1600.0, ge=60.0, le=7200.0, description="active phase, square-wave reference (s)")
    square_period_s: float = Field(
        800.0, ge=80.0, le=3600.0, description="period of the square-wave reference (s)"
    )
    reference_low_fraction: float = Field(
        0.3, ge=0.0, le=1.0, description="low level: steady VO2 of this fraction of the maximal work rate"
    )
    reference_high_fraction: float = Field(0.45, ge=0.0, le=1.0, description="high level, the same")
    square_first: Literal["low", "high"] = Field("low", description="level of the first half period")
    arming_reference: Literal["session", "identification"] = Field(
        "session", description="reference at arming: this session's passive VO2, or the identification's"
    )
    max_target_fraction: float = Field(
        0.5, json_schema_extra=SAFETY,
        ge=0.01, le=1.0, description="work-rate target saturated to [0, this x maximum] (thesis: 0.5)"
    )
    design_model: str = Field(
        "auto",
        description="'auto', 'patient', 'thesis_eq_5_2', 'reference:<preset>' or 'custom' (vo2_design.py)",
    )
    custom_model: ModelIn | None = Field(None, description="the model for design_model = 'custom'")
    min_model_fit_pct: float = Field(
        10.0, json_schema_extra=SAFETY,
        ge=-100.0, le=100.0, description="a stored model needs this validation fit to design from"
    )
    am_rise_time_s: float = Field(200.0, ge=20.0, le=2000.0, description="A_m rise time (thesis 200 s)")
    am_damping: float = Field(0.9, gt=0.0, le=2.0, description="A_m damping (thesis 0.9)")
    ao_rise_time_s: float = Field(50.0, ge=10.0, le=2000.0, description="A_o rise time (thesis 50 s)")
    ao_damping: float = Field(0.9, gt=0.0, le=2.0, description="A_o damping (thesis 0.9)")
    prefilter: bool = Field(
        False, description="pre-filter F = lambda_f A_m / A_f on the reference (thesis 2.3.10)"
    )
    prefilter_rise_time_s: float = Field(300.0, ge=20.0, le=3000.0, description="A_f rise time (s)")
    prefilter_damping: float = Field(1.0, gt=0.0, le=2.0, description="A_f damping")
    anti_windup: bool = Field(True, description="anti-windup realisation of thesis eq. 2.41 (false: naive)")
    min_vector_margin: float = Field(0.5, json_schema_extra=SAFETY, ge=0.0, le=2.0,
                                     description="arming rule (thesis 2.3.11: 0.5)")
    vector_margin_override_reason: str | None = Field(
        None, json_schema_extra=SAFETY,
        max_length=500,
        description="clinician only: arm although the vector margin is below the minimum",
    )
    cross_check_models: list[ModelIn] = Field(
        default_factory=list, description="more models for the cross-subject check (5.4.3)"
    )

    @field_validator("design_model")
    @classmethod
    def _known_model_source(cls, v: str) -> str:
        if v in DESIGN_MODEL_SOURCES:
            return v
        if v.startswith("reference:") and v.split(":", 1)[1] in REFERENCE_MODELS:
            return v
        raise ValueError(
            f"design_model must be one of {list(DESIGN_MODEL_SOURCES)} or 'reference:<preset>' with "
            f"a preset in {sorted(REFERENCE_MODELS)}"
        )

    @field_validator("vector_margin_override_reason")
    @classmethod
    def _blank_is_none(cls, v: str | None) -> str | None:
        return v if v is None or v.strip() else None

    @model_validator(mode="after")
    def _checks(self) -> "Vo2ControlParams":
        if self.reference_high_fraction < self.reference_low_fraction:
            raise ValueError("reference_high_fraction must not be below reference_low_fraction")
        if self.design_model == "custom" and self.custom_model is None:
            raise ValueError("design_model 'custom' needs custom_model")
        return self


# ============================================================================================== the runs


class Vo2Run(WorkRateRun):
    """Breath averaging, heart rate, suspender and live VO2 on top of the work-rate loop."""

    target_phases: tuple[str, ...] = ()

    def __init__(
        self,
        params: Vo2Params,
        info: StationInfo,
        patient: Mapping[str, Any],
        max_work_rate_w: float,
        max_source: str,
        protocol_id: str,
    ) -> None:
        super().__init__(params, info, patient, max_work_rate_w, max_source)
        self.protocol_id = protocol_id
        self.vp = params
        self.T = params.averaging_period_s
        self.averager = BreathAverager(self.T, 0.0, max_hold_s=params.breath_max_hold_s)
        self.windows: list[dict[str, Any]] = []  # every closed window of the session
        self.last_breath: tuple[float, float] | None = None
        self.breaths = 0
        self.last_hr: float | None = None
        self._hr_above_since: float | None = None
        peak = (
            params.vo2_peak_ml_min if params.vo2_peak_ml_min is not None else patient.get("vo2_peak_ml_min")
        )
        self.vo2_peak_ml_min = float(peak) if peak else None
        self.vo2_ceiling_ml_min = (
            params.vo2_ceiling_fraction * self.vo2_peak_ml_min if self.vo2_peak_ml_min else None
        )
        self.pauses: list[dict[str, Any]] = []
        self.resumes: list[float] = []
        self._period_est: dict[int, list[float]] = {}
        self._period_truth: dict[int, list[float]] = {}
        self.grid_t0 = 0.0
        self.inner = TrackingStats()
        self._vo2_probe: Callable[[], Mapping[str, Any]] | None = None

    # -- set-up -------------------------------------------------------------------------------------------
    def derived_streams(self) -> Sequence[StreamSpec]:
        return (*super().derived_streams(), vo2_record_spec(self.T))

    def on_start(self, ctx: RunContext) -> None:
        super().on_start(ctx)
        self._vo2_probe = _gas_truth_probe(ctx.station)
        if self.vo2_ceiling_ml_min is None:
            ctx.event(
                "warning",
                "no VO2 peak on the patient record: the VO2 ceiling of the suspender is off "
                "(the heart-rate ceiling stays on)",
                {"hr_ceiling_bpm": self.vp.hr_ceiling_bpm},
            )
        ctx.event(
            "setting",
            "suspender armed",
            {
                "hr_ceiling_bpm": self.vp.hr_ceiling_bpm,
                "hr_ceiling_hold_s": self.vp.hr_ceiling_hold_s,
                "vo2_ceiling_ml_min": rounded(self.vo2_ceiling_ml_min, 1),
            },
        )

    def has_target(self, kind: str) -> bool:
        return kind in self.target_phases

    def scale_max_w(self) -> float:
        return max(10.0, 0.65 * (self.max_work_rate_w or 0.0))

    def reanchor(self, t_s: float) -> None:
        """Restart the 20 s grid at ``t_s``, holding the latest breath value across (Fig. 5.2's hold)."""
        self.averager = BreathAverager(self.T, t_s, max_hold_s=self.vp.breath_max_hold_s)
        lb = self.last_breath
        if lb is not None and t_s - lb[0] < self.vp.breath_max_hold_s:
            self.averager.add_breath(t_s, lb[1])
        self.grid_t0 = t_s
        self._period_est = {}
        self._period_truth = {}

    def period_index(self, t_s: float) -> int:
        return int(math.floor((t_s - self.grid_t0) / self.T + 1e-9))

    # -- loop ------------------------------------------------------------------------------------------------
    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        # the work-rate loop first, so that a window closing now sees this tick's estimates
        cmds = dict(super().step(t_s, samples, ctx))
        closed: list[AveragedSample] = []
        for s in samples:
            if s.stream == BREATH_STREAM:
                v = s.values.get(VO2_CHANNEL)
                if v is not None and math.isfinite(v):
                    closed += self.averager.add_breath(s.t_s, v)
                    self.last_breath = (s.t_s, v)
                    self.breaths += 1
            elif s.stream == HR_STREAM:
                hr = s.values.get(HR_CHANNEL)
                if hr is not None and math.isfinite(hr):
                    self.last_hr = hr
                    self._check_hr(s.t_s, hr, ctx)
        closed += self.averager.update(t_s)
        for w in closed:
            self._window(w, ctx)
        if closed and self.phase is not None and self.has_target(self.phase_kind(self.phase)):
            cmds["target_work_rate_w"] = max(0.0, self.target_w)  # a new controller output applies at once
        self._publish_vo2(ctx)
        return cmds

    def _window(self, w: AveragedSample, ctx: RunContext) -> None:
        phase = self.phase.name if self.phase else None
        k = self.period_index(w.t_s)
        est = self._period_est.pop(k - 1, None)
        tru = self._period_truth.pop(k - 1, None)
        row: dict[str, Any] = {
            "t_s": w.t_s,
            "k": k,
            "phase": phase,
            "vo2_ml_min": w.value,
            "n_breaths": w.n_breaths,
            "mean_estimate_w": (sum(est) / len(est)) if est else None,
            "mean_true_w": (sum(tru) / len(tru)) if tru else None,
        }
        self.on_period(row, ctx)
        self.windows.append(row)
        rec = {
            "vo2_avg_ml_min": w.value if w.value is not None else math.nan,
            "n_breaths": float(w.n_breaths),
        }
        for key, ch in (
            ("reference_w", "reference_w"),
            ("reference_ml_min", "reference_ml_min"),
            ("ideal_ml_min", "ideal_ml_min"),
            ("target_w", "target_w"),
            ("v_w", "controller_v_w"),
            ("mean_estimate_w", "mean_estimate_w"),
        ):
            v = row.get(key)
            if v is not None:
                rec[ch] = v
        ctx.record(VO2_RECORD, w.t_s, rec)
        if w.value is not None and self.vo2_ceiling_ml_min is not None and w.value > self.vo2_ceiling_ml_min:
            self._suspend(
                ctx,
                f"VO2 {w.value:.0f} ml/min above the ceiling {self.vo2_ceiling_ml_min:.0f} ml/min "
                f"({100 * self.vp.vo2_ceiling_fraction:.0f} % of the VO2 peak)",
                "vo2",
            )

    def on_period(self, row: dict[str, Any], ctx: RunContext) -> None:
        """A 20 s window closed (``row`` is recorded after this; subclasses add their columns)."""

    def on_estimate(self, fs: FeedbackSample, elapsed_s: float, ctx: RunContext) -> None:
        if self.phase is None or self.phase.name not in self.target_phases:
            return
        k = self.period_index(fs.t_s)
        self._period_est.setdefault(k, []).append(fs.displayed_w)
        if self._truth_w is not None and math.isfinite(self._truth_w):
            self._period_truth.setdefault(k, []).append(self._truth_w)
        if self.target_w > 0.0:
            self.inner.add(self.target_w, fs.displayed_w)

    # -- suspender ------------------------------------------------------------------------------------------
    def _check_hr(self, t_s: float, hr: float, ctx: RunContext) -> None:
        if hr > self.vp.hr_ceiling_bpm:
            if self._hr_above_since is None:
                self._hr_above_since = t_s
            if t_s - self._hr_above_since >= self.vp.hr_ceiling_hold_s:
                self._suspend(
                    ctx,
                    f"heart rate {hr:.0f} /min above the ceiling {self.vp.hr_ceiling_bpm:.0f} /min "
                    f"for {self.vp.hr_ceiling_hold_s:g} s",
                    "hr",
                )
        else:
            self._hr_above_since = None

    def _suspend(self, ctx: RunContext, reason: str, signal: str) -> None:
        if self.pauses and self.pauses[-1].get("resumed_t_s") is None and self.pauses[-1]["signal"] == signal:
            return  # already asked; the runner pauses at its next tick
        self.pauses.append(
            {"t_s": round(ctx.t_s, 2), "signal": signal, "reason": reason, "resumed_t_s": None}
        )
        ctx.request_pause(reason)

    def on_pause(self, ctx: RunContext) -> None:
        self._hr_above_since = None

    def on_resume(self, ctx: RunContext) -> None:
        for p in self.pauses:
            if p.get("resumed_t_s") is None:
                p["resumed_t_s"] = round(ctx.t_s, 2)
        self.resumes.append(ctx.t_s)
        self._hr_above_since = None

    # -- live ------------------------------------------------------------------------------------------------
    def _publish_vo2(self, ctx: RunContext) -> None:
        last = self.windows[-1] if self.windows else None
        lb = self.last_breath
        ctx.set_live(
            "vo2",
            {
                "breath_ml_min": rounded(lb[1], 1) if lb else None,
                "breath_t_s": rounded(lb[0], 2) if lb else None,
                "average_ml_min": rounded(last["vo2_ml_min"], 1) if last else None,
                "average_t_s": last["t_s"] if last else None,
                "reference_ml_min": rounded(last.get("reference_ml_min"), 1) if last else None,
                "ideal_ml_min": rounded(last.get("ideal_ml_min"), 1) if last else None,
                "reference_w": rounded(last.get("reference_w"), 2) if last else None,
                "target_w": rounded(self.target_w, 2),
                "estimate_w": rounded(self.feedback.displayed_w, 2),
                "hr_bpm": rounded(self.last_hr, 1),
                "hr_ceiling_bpm": self.vp.hr_ceiling_bpm,
                "vo2_ceiling_ml_min": rounded(self.vo2_ceiling_ml_min, 1),
                **self.live_extra(),
            },
        )

    def live_extra(self) -> dict[str, Any]:
        return {}

    # -- results helpers
    # ---------------------------------------------------------------------------------------
    def phase_window_mean(self, phase: str, last_s: float) -> float | None:
        rows = [w for w in self.windows if w["phase"] == phase and w["vo2_ml_min"] is not None]
        if not rows:
            return None
        t_end = rows[-1]["t_s"]
        vals = [w["vo2_ml_min"] for w in rows if w["t_s"] > t_end - last_s - 1e-9]
        return sum(vals) / len(vals) if vals else None

    def vo2_common_results(self, ctx: RunContext) -> dict[str, Any]:
        out = self.common_results(ctx)
        out["averaging_period_s"] = self.T
        out["rest_vo2_ml_min"] = rounded(self.phase_window_mean("rest", self.vp.passive_vo2_window_s), 1)
        out["passive_vo2_ml_min"] = rounded(
            self.phase_window_mean("passive", self.vp.passive_vo2_window_s), 1
        )
        out["inner_loop_tracking"] = self.inner.to_dict()
        out["breaths"] = self.breaths
        out["suspender"] = {
            "hr_ceiling_bpm": self.vp.hr_ceiling_bpm,
            "hr_ceiling_hold_s": self.vp.hr_ceiling_hold_s,
            "vo2_ceiling_ml_min": rounded(self.vo2_ceiling_ml_min, 1),
            "vo2_peak_ml_min": rounded(self.vo2_peak_ml_min, 1),
            "pauses": self.pauses,
        }
        return out

    def gas_truth(self) -> dict[str, Any]:
        if self._vo2_probe is None:
            return {}
        try:
            t = self._vo2_probe()
        except Exception:  # noqa: BLE001
            return {}
        keys = (
            "vo2_gain_ml_min_per_w",
            "tau2_s",
            "delay2_s",
            "vo2_rest_ml_min",
            "vo2_passive_walking_ml_min",
            "vo2_peak_ml_min",
            "max_work_rate_w",
            "subject_id",
        )
        return {k: (rounded(t[k], 4) if isinstance(t.get(k), float) else t.get(k)) for k in keys if k in t}


def _gas_truth_probe(station: Any) -> Callable[[], Mapping[str, Any]] | None:
    parts = getattr(station, "parts", None) or [station]
    for p in parts:
        fn = getattr(p, "truth", None)
        if callable(fn):
            try:
                d = fn()
            except Exception:  # noqa: BLE001
                continue
            if isinstance(d, Mapping) and "vo2_gain_ml_min_per_w" in d:
                return fn
    return None


# ------------------------------------------------------------------------------------------ identification


class Vo2IdentificationRun(Vo2Run):
    target_phases = ("prbs",)

    def __init__(
        self,
        params: Vo2IdentificationParams,
        info: StationInfo,
        patient: Mapping[str, Any],
        max_work_rate_w: float,
        max_source: str,
    ) -> None:
        super().__init__(params, info, patient, max_work_rate_w, max_source, "vo2_identification")
        self.ip = params
        self.low_w = params.low_fraction * max_work_rate_w
        self.high_w = params.high_fraction * max_work_rate_w
        self.u: list[float] = []
        self.prbs_t0: float | None = None
        self.rows: list[dict[str, Any]] = []

    def on_start(self, ctx: RunContext) -> None:
        super().on_start(ctx)
        p = self.ip
        n = int(math.ceil(p.prbs_s / self.T)) + 1
        seq = prbs(
            n,
            low=self.low_w,
            high=self.high_w,
            min_hold=max(1, round(p.min_hold_s / self.T)),
            max_hold=max(2, round(p.expected_rise_time_s / self.T)),
            seed=ctx.seed,
            method=p.prbs_method,
            sample_time_s=self.T,
        )
        self.u = [float(x) for x in seq.values]
        self.prbs_info = {
            "low_w": round(self.low_w, 3),
            "high_w": round(self.high_w, 3),
            "method": p.prbs_method,
            "min_hold_s": seq.min_hold * self.T,
            "max_hold_s": seq.max_hold * self.T,
            "holds_s": [int(h) * self.T for h in hold_lengths(seq.values)],
        }

    def phase_started(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "prbs":
            self.reanchor(ctx.t_s)
            self.prbs_t0 = ctx.t_s
            self.visible = self.ip.show_estimate
            self.message = ""
            self.target_w = self.u[0]

    def update_target(self, t_s: float, elapsed_s: float, ctx: RunContext) -> None:
        k = min(max(self.period_index(t_s), 0), len(self.u) - 1)
        self.target_w = self.u[k]

    def on_period(self, row: dict[str, Any], ctx: RunContext) -> None:
        if row["phase"] != "prbs":
            return
        k = row["k"]
        if 0 <= k < len(self.u):
            row["reference_w"] = self.u[k]  # u(k): held over the period that starts now
            self.rows.append(row)

    def live_extra(self) -> dict[str, Any]:
        return {"prbs_low_w": round(self.low_w, 2), "prbs_high_w": round(self.high_w, 2)}

    # -- identification
    # ---------------------------------------------------------------------------------------
    def identification_data(self) -> tuple[list[int], list[float], list[float | None], list[float | None]]:
        """``k``, ``u(k)``, ``y(k)``, mean true work rate over period k (sim) for k >= the discarded start."""
        k_d = int(math.ceil(self.ip.discard_s / self.T - 1e-9))
        ks, us, ys, ts = [], [], [], []
        by_k = {r["k"]: r for r in self.rows}
        for k in sorted(by_k):
            if k < max(k_d, 1):
                continue
            r = by_k[k]
            ks.append(k)
            us.append(self.u[k])
            ys.append(r["vo2_ml_min"])
            nxt = by_k.get(k + 1)  # the true mean work rate over period k arrives with window k+1
            ts.append(nxt.get("mean_true_w") if nxt else None)
        return ks, us, ys, ts

    def results(self, ctx: RunContext) -> dict[str, Any]:
        return json_safe(self._results(ctx))

    def _results(self, ctx: RunContext) -> dict[str, Any]:
        out = self.vo2_common_results(ctx)
        out["prbs"] = getattr(self, "prbs_info", None)
        ks, us, ys, trues = self.identification_data()
        out["data"] = {
            "k": ks,
            "u_w": [round(u, 3) for u in us],
            "y_ml_min": [rounded(y, 2) for y in ys],
            "sample_time_s": self.T,
            "t0_s": rounded(self.prbs_t0, 3),
            "discard_s": self.ip.discard_s,
        }
        y_filled, n_missing = _fill_gaps(ys)
        out["data"]["missing_samples"] = n_missing
        orders = self.ip.orders or list(TABLE_5_2_ORDERS)
        if y_filled is None or len(ks) < 20:
            out["identification_error"] = (
                f"{n_missing} of {len(ys)} VO2 samples missing"
                if y_filled is None
                else f"only {len(ks)} samples after the discarded start"
            )
            return out
        try:
            ident = identify_arx(us, y_filled, orders, split=self.ip.split)
        except ValueError as exc:
            out["identification_error"] = str(exc)
            return out
        out["models"] = [_model_row(m) for m in ident.models]
        out["order_table"] = {m.name: rounded(m.fit_pct, 1) for m in ident.models}
        best = ident.best
        out["selected"] = _selected(best, self.T)
        out["choice_rule"] = (
            f"maximal fit - {ident.penalty_pct_per_parameter:g} points per parameter (arx.py)"
        )
        out["operating_point"] = {"u0_w": round(ident.u0, 3), "y0_ml_min": round(ident.y0, 2)}
        out["split_index"] = ident.split_index
        stored = {
            **out["selected"],
            "sample_time_s": self.T,
            "units": "W -> ml/min",
            "u0_w": round(ident.u0, 3),
            "y0_ml_min": round(ident.y0, 2),
            "passive_vo2_ml_min": out["passive_vo2_ml_min"],
            "rest_vo2_ml_min": out["rest_vo2_ml_min"],
            "work_rate_range_w": [round(self.low_w, 3), round(self.high_w, 3)],
            "max_work_rate_w": self.max_work_rate_w,
            "feedback_estimate": out["feedback_estimate"],
            "show_estimate": self.ip.show_estimate,
            "order_table": out["order_table"],
        }
        models = self.patient_model_update(ctx)
        models[VO2_MODEL_KEY] = stored
        out["patient_updates"] = {"models": models}
        truth = self.gas_truth()
        if truth or self._probe is not None:
            st: dict[str, Any] = {"note": truth_note(), **truth}
            pairs = [(u, t) for u, t in zip(us, trues) if t is not None]
            if len(pairs) > 10:
                uu = np.array([p[0] for p in pairs])
                tt = np.array([p[1] for p in pairs])
                slope = float(np.polyfit(uu, tt, 1)[0]) if np.ptp(uu) > 0 else None
                st["inner_loop_gain_true_w_per_reference_w"] = rounded(slope, 4)
                st["mean_true_work_rate_w"] = rounded(float(tt.mean()), 3)
                if slope is not None and "vo2_gain_ml_min_per_w" in truth:
                    st["expected_model_static_gain_ml_min_per_w"] = rounded(
                        slope * truth["vo2_gain_ml_min_per_w"], 4
                    )
                # the same identification with the true work rate as input: checks the ARX step on its own
                n_t = len(trues)
                while n_t and trues[n_t - 1] is None:  # the last period's truth arrives after the session
                    n_t -= 1
                filled_t, _ = _fill_gaps(trues[:n_t])
                if filled_t is not None and n_t > 20:
                    try:
                        ident_t = identify_arx(filled_t, y_filled[:n_t], [(1, 1, 1)], split=self.ip.split)
                        m = ident_t.best
                        st["arx111_on_true_work_rate"] = {
                            "A": [round(x, 5) for x in m.A],
                            "B": [round(x, 5) for x in m.B],
                            "fit_pct": rounded(m.fit_pct, 2),
                            "static_gain_ml_min_per_w": rounded(model_static_gain(m.A, m.B), 4),
                            "time_constant_s": rounded(model_time_constant_s(m.A, self.T), 1),
                        }
                    except ValueError:
                        pass
            out["simulator_truth"] = st
        return out


def _fill_gaps(ys: Sequence[float | None], max_gap: int = 2) -> tuple[list[float] | None, int]:
    """Linear interpolation over runs of at most ``max_gap`` missing samples; None if a longer run (or the ends)."""
    n_missing = sum(1 for y in ys if y is None)
    if n_missing == 0:
        return [float(y) for y in ys], 0  # type: ignore[arg-type]
    out = list(ys)
    i = 0
    while i < len(out):
        if out[i] is not None:
            i += 1
            continue
        j = i
        while j < len(out) and out[j] is None:
            j += 1
        if i == 0 or j == len(out) or j - i > max_gap:
            return None, n_missing
        a, b = out[i - 1], out[j]
        for m in range(i, j):
            out[m] = a + (b - a) * (m - i + 1) / (j - i + 1)  # type: ignore[operator]
        i = j
    return [float(y) for y in out], n_missing  # type: ignore[arg-type]


def _model_row(m: ArxModel) -> dict[str, Any]:
    return {
        "na": m.na,
        "nb1": m.nb1,
        "k": m.k,
        "name": m.name,
        "fit_pct": rounded(m.fit_pct, 2),
        "A": [round(x, 6) for x in m.A],
        "B": [round(x, 6) for x in m.B],
    }


def _selected(m: ArxModel, ts: float) -> dict[str, Any]:
    g = model_static_gain(m.A, m.B)
    tau = model_time_constant_s(m.A, ts)
    return {
        "A": [round(x, 6) for x in m.A],
        "B": [round(x, 6) for x in m.B],
        "k": m.k,
        "na": m.na,
        "nb1": m.nb1,
        "name": m.name,
        "fit_pct": rounded(m.fit_pct, 2),
        "stable": model_is_stable(m.A),
        "static_gain_ml_min_per_w": rounded(g, 4) if math.isfinite(g) else None,
        "time_constant_s": rounded(tau, 1),
        "rise_time_10_90_s": rounded(math.log(9.0) * tau, 1) if tau else None,
    }


# ------------------------------------------------------------------------------------------ control


class Vo2ControlRun(Vo2Run):
    target_phases = ("armed", "active")

    def __init__(
        self,
        params: Vo2ControlParams,
        info: StationInfo,
        patient: Mapping[str, Any],
        max_work_rate_w: float,
        max_source: str,
        model: dict[str, Any],
        notes: list[str],
        design: Any,
    ) -> None:
        super().__init__(params, info, patient, max_work_rate_w, max_source, "vo2_control")
        self.cp = params
        self.model = model
        self.notes = list(notes)
        self.design = design
        self.u_max_w = params.max_target_fraction * max_work_rate_w
        self.controller = RSTController.from_design(
            design,
            output_low=0.0,
            output_high=self.u_max_w,
            anti_windup=params.anti_windup,
            use_prefilter=params.prefilter,
        )
        am = design.prefilter_den if params.prefilter and design.prefilter_den else design.Am
        self.ideal = IdealResponse(am, delay_samples=design.delay, b_minus=design.B_minus, y0=0.0)
        self.gain = model_static_gain(design.A, design.B)
        self.y_base: float | None = None
        self.levels: tuple[float, float] | None = None
        self.w_levels = (
            params.reference_low_fraction * max_work_rate_w,
            params.reference_high_fraction * max_work_rate_w,
        )
        self.u = 0.0
        self.v = 0.0
        self.armed_t_s: float | None = None
        self.active_t0: float | None = None
        self.control_rows: list[dict[str, Any]] = []
        self._reinit = True

    # -- arming
    # ---------------------------------------------------------------------------------------------------
    def phase_ended(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "passive":
            session_y = self.phase_window_mean("passive", self.vp.passive_vo2_window_s)
            stored = self.model.get("passive_vo2_ml_min")
            if self.cp.arming_reference == "identification" and stored is not None:
                self.y_base = float(stored)
                src = "identification's passive VO2"
            else:
                self.y_base = session_y if session_y is not None else (float(stored) if stored else None)
                src = "this session's passive VO2"
            if self.y_base is None:
                ctx.fault(
                    "no passive VO2 measured: the gas analyser delivered no breaths in the passive phase"
                )
                return
            lo = self.y_base + self.gain * self.w_levels[0]
            hi = self.y_base + self.gain * self.w_levels[1]
            self.levels = (lo, hi)
            ctx.event(
                "setting",
                f"VO2 reference at arming {self.y_base:.0f} ml/min ({src}); square wave "
                f"{lo:.0f}/{hi:.0f} ml/min",
                {
                    "arming_reference_ml_min": round(self.y_base, 1),
                    "source": src,
                    "session_passive_vo2_ml_min": rounded(session_y, 1),
                    "levels_ml_min": [round(lo, 1), round(hi, 1)],
                },
            )

    def phase_started(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "armed":
            self.reanchor(ctx.t_s)
            self.armed_t_s = ctx.t_s
            self.controller.enable(0.0)
            self.ideal.reset(self.y_base or 0.0)
            self.u = 0.0
            self.visible = self.cp.show_estimate
            self.message = "Walk with the machine; follow the target when it appears."
            d = self.design
            ctx.event(
                "setting",
                f"VO2 controller armed, vector margin {d.vector_margin:.3f}",
                {
                    "vector_margin": round(d.vector_margin, 4),
                    "min_vector_margin": self.cp.min_vector_margin,
                    "override_reason": self.cp.vector_margin_override_reason,
                    "model_source": self.model["source"],
                    "R": list(d.R),
                    "S": list(d.S),
                    "T": list(d.T),
                },
            )
        elif phase.name == "active":
            self.active_t0 = ctx.t_s
            self.visible = self.cp.show_estimate
            self.message = ""

    def reference_at(self, t_s: float) -> float:
        base = self.y_base or 0.0
        if self.phase is None or self.phase.name != "active" or self.active_t0 is None or self.levels is None:
            return base
        half = 0.5 * self.cp.square_period_s
        i = int(math.floor((t_s - self.active_t0) / half + 1e-9)) + (
            1 if self.cp.square_first == "high" else 0
        )
        return self.levels[0] if i % 2 == 0 else self.levels[1]

    def update_target(self, t_s: float, elapsed_s: float, ctx: RunContext) -> None:
        self.target_w = self.u

    def on_period(self, row: dict[str, Any], ctx: RunContext) -> None:
        if row["phase"] not in self.target_phases or self.y_base is None:
            return
        r = self.reference_at(row["t_s"])
        ideal = self.ideal.step(r)
        y = row["vo2_ml_min"]
        if y is not None:
            self.u = self.controller.step(r, y)
            self.v = self.controller.terms().get("v", self.u)
        row.update(
            {
                "reference_ml_min": r,
                "ideal_ml_min": ideal,
                "target_w": self.u,
                "v_w": self.v,
                "saturated": bool(y is not None and abs(self.v - self.u) > 1e-9),
                "missing": y is None,
            }
        )
        self.target_w = self.u
        self.control_rows.append(row)

    def on_resume(self, ctx: RunContext) -> None:
        super().on_resume(ctx)
        if self.armed_t_s is not None:
            self.reanchor(ctx.t_s)
            self.controller.enable(self.u)  # bumpless from the last output, at the next measurement

    def live_extra(self) -> dict[str, Any]:
        return {
            "controller": {
                "armed": self.armed_t_s is not None,
                "v_w": rounded(self.v, 2),
                "saturated": abs(self.v - self.u) > 1e-9,
                "limits_w": [0.0, round(self.u_max_w, 2)],
                "vector_margin": round(self.design.vector_margin, 3),
            }
        }

    # -- results ---------------------------------------------------------------------------------------------
    def results(self, ctx: RunContext) -> dict[str, Any]:
        return json_safe(self._results(ctx))

    def _results(self, ctx: RunContext) -> dict[str, Any]:
        out = self.vo2_common_results(ctx)
        d = self.design
        out["controller"] = {
            "R": list(d.R),
            "S": list(d.S),
            "T": list(d.T),
            "Ao": list(d.Ao),
            "Am": list(d.Am),
            "Ro": list(d.Ro),
            "anti_windup": self.cp.anti_windup,
            "prefilter": self.cp.prefilter,
            "limits_w": [0.0, round(self.u_max_w, 3)],
        }
        out["vector_margin"] = round(d.vector_margin, 4)
        out["design"] = d.to_dict()
        out["design_model"] = {
            k: v
            for k, v in self.model.items()
            if k in ("A", "B", "k", "source", "fit_pct", "name", "session_id", "units", "work_rate_range_w")
        }
        out["design_model"]["static_gain_ml_min_per_w"] = rounded(self.gain, 4)
        out["design_notes"] = self.notes
        out["arming"] = {
            "vector_margin": round(d.vector_margin, 4),
            "min_vector_margin": self.cp.min_vector_margin,
            "override_reason": self.cp.vector_margin_override_reason,
            "armed_at_s": rounded(self.armed_t_s, 2),
            "reference_ml_min": rounded(self.y_base, 1),
            "arming_reference": self.cp.arming_reference,
        }
        out["reference"] = {
            "levels_ml_min": [round(x, 1) for x in self.levels] if self.levels else None,
            "levels_work_rate_w": [round(x, 2) for x in self.w_levels],
            "square_period_s": self.cp.square_period_s,
        }
        act = [r for r in self.control_rows if r["phase"] == "active" and r["vo2_ml_min"] is not None]
        if act:
            y = np.array([r["vo2_ml_min"] for r in act])
            rr = np.array([r["reference_ml_min"] for r in act])
            yi = np.array([r["ideal_ml_min"] for r in act])
            out["tracking"] = {
                "rmse_ml_min": round(float(np.sqrt(np.mean((y - rr) ** 2))), 2),
                "rmse_vs_ideal_ml_min": round(float(np.sqrt(np.mean((y - yi) ** 2))), 2),
                "mean_error_ml_min": round(float(np.mean(y - rr)), 2),
                "n": len(act),
            }
        else:
            out["tracking"] = {"rmse_ml_min": None, "rmse_vs_ideal_ml_min": None, "n": 0}
        sat = [r for r in self.control_rows if r["phase"] == "active" and not r.get("missing")]
        out["saturation"] = {
            "fraction_of_active_periods": round(sum(r["saturated"] for r in sat) / len(sat), 3)
            if sat
            else None,
            "limits_w": [0.0, round(self.u_max_w, 3)],
        }
        designed = self.cp.prefilter_rise_time_s if self.cp.prefilter else self.cp.am_rise_time_s
        out["rise_time_s"] = _rise_times(self.control_rows, self.T, designed)
        out["windows"] = {
            k: [
                rounded(r.get(k), 3) if not isinstance(r.get(k), str) else r.get(k) for r in self.control_rows
            ]
            for k in (
                "t_s",
                "vo2_ml_min",
                "reference_ml_min",
                "ideal_ml_min",
                "target_w",
                "v_w",
                "mean_estimate_w",
                "phase",
            )
        }
        out["cross_subject_check"] = cross_subject_check(d, self.cross_models())
        truth = self.gas_truth()
        if truth:
            st: dict[str, Any] = {"note": truth_note(), **truth}
            if "vo2_gain_ml_min_per_w" in truth and "tau2_s" in truth:
                # the simulated subject's nominal plant: first order with its gain and tau2 at Ts (no phase I,
                # no delay): a check of stability on the truth, next to the identified models
                a = math.exp(-self.T / float(truth["tau2_s"]))
                st["nominal_plant"] = {
                    "A": [1.0, -round(a, 5)],
                    "B": [round(float(truth["vo2_gain_ml_min_per_w"]) * (1 - a), 5)],
                    "k": 1,
                    "note": "reference -> VO2 needs the inner-loop gain too; this is per true W",
                }
                st["nominal_plant"].update(
                    closed_loop_check(d, st["nominal_plant"]["A"], st["nominal_plant"]["B"], 1)
                )
            out["simulator_truth"] = st
        return out

    def cross_models(self) -> list[tuple[str, Mapping[str, Any]]]:
        models: list[tuple[str, Mapping[str, Any]]] = [("design model", self.model)]
        mass = self.patient.get("body_mass_kg")
        models.append(("thesis eq. 5.2", thesis_model(mass)))
        stored = (self.patient.get("models") or {}).get(VO2_MODEL_KEY)
        if isinstance(stored, Mapping) and not str(self.model.get("source", "")).startswith("patient"):
            models.append(("patient's identified model", stored))
        for label, m in REFERENCE_MODELS.items():
            models.append((f"{label} (reference identification)", m))
        for cm in self.cp.cross_check_models:
            models.append((cm.label, cm.model_dump()))
        return models


def _rise_times(rows: list[dict[str, Any]], ts: float, designed_s: float) -> dict[str, Any]:
    """10-90 % rise time of the measured and of the ideal VO2 after the reference steps of the active phase,
    from the ensemble average of the normalised step responses (thesis 5.4.4: "the ideal response has a rise
    time of 200 s").  Each response is normalised from the mean of the (up to) three samples before its step
    to the new reference, so a level not quite reached before the step does not bias the next one."""
    pre = [r for r in rows if r["phase"] == "armed"][-3:]  # before the first step (arming ref -> low level)
    act = pre + [r for r in rows if r["phase"] == "active"]
    steps = [
        i
        for i in range(max(1, len(pre)), len(act))
        if abs(act[i]["reference_ml_min"] - act[i - 1]["reference_ml_min"]) > 1e-6
    ]
    meas, ideal = [], []
    for n, i in enumerate(steps):
        end = steps[n + 1] if n + 1 < len(steps) else len(act)
        r1 = act[i]["reference_ml_min"]
        before = [x["vo2_ml_min"] for x in act[max(0, i - 3) : i] if x["vo2_ml_min"] is not None]
        if not before:
            continue
        y_pre = sum(before) / len(before)
        i_pre = act[i - 1]["ideal_ml_min"]
        if abs(r1 - y_pre) < 1e-6 or abs(r1 - i_pre) < 1e-6:
            continue
        seg = act[i - 1 : end]  # from the last sample before the step
        meas.append([None if x["vo2_ml_min"] is None else (x["vo2_ml_min"] - y_pre) / (r1 - y_pre) for x in seg])
        ideal.append([(x["ideal_ml_min"] - i_pre) / (r1 - i_pre) for x in seg])
    if not meas:
        return {"measured": None, "ideal": None, "designed": designed_s, "n_steps": 0}
    # a step cut short by the end of the phase would shorten the ensemble: leave it out
    longest = max(len(m) for m in meas)
    keep = [j for j, m in enumerate(meas) if len(m) >= 0.8 * longest]
    meas, ideal = [meas[j] for j in keep], [ideal[j] for j in keep]
    n_len = min(len(m) for m in meas)
    avg_m = [_mean([m[j] for m in meas]) for j in range(n_len)]
    avg_i = [_mean([m[j] for m in ideal]) for j in range(n_len)]
    return {
        "measured": _rise(avg_m, ts),
        "ideal": _rise(avg_i, ts),
        "designed": designed_s,
        "n_steps": len(meas),
        "window_s": (n_len - 1) * ts,
        "note": "10-90 % of the ensemble-averaged normalised step responses, linear interpolation between the "
        "20 s samples",
    }


def _mean(xs: list[float | None]) -> float | None:
    v = [x for x in xs if x is not None]
    return sum(v) / len(v) if v else None


def _rise(z: list[float | None], ts: float) -> float | None:
    """Time from the first reaching of 10 % to the first reaching of 90 % (linear interpolation)."""

    def cross(level: float) -> float | None:
        for j, v in enumerate(z):
            if v is None or v < level:
                continue
            a = z[j - 1] if j > 0 else None
            if a is None or a >= level:
                return j * ts
            return (j - 1 + (level - a) / (v - a)) * ts
        return None

    t10, t90 = cross(0.1), cross(0.9)
    return None if t10 is None or t90 is None else round(t90 - t10, 1)


# ============================================================================================== definitions


def _vo2_phases(p: Vo2Params) -> list[Phase]:
    return [
        Phase("rest", "Rest: stand in the Lokomat (baseline VO2)", p.rest_s, "phase"),
        Phase("passive", "Passive walking (calibration)", p.passive_s, "phase"),
    ]


def _check_vo2_station(station: StationInfo) -> None:
    check_work_rate_station(station)
    names = {s.name for s in station.streams}
    if BREATH_STREAM not in names:
        raise ValueError(f"station {station.name} has no {BREATH_STREAM!r} stream (gas analyser)")


class Vo2Identification(ProtocolDefinition):
    id = "vo2_identification"
    title = "VO2 identification (PRBS work rate)"
    description = (
        "Rest, passive walking (calibration), a PRBS reference work rate between 25 % and 50 % of the "
        "maximum followed by biofeedback; 20 s VO2 averages; ARX models of Table 5.2 on the first part, "
        "validated on the rest; the chosen model is stored on the patient (thesis 5.3.3-5.3.6)."
    )
    stations = LOKOMAT_STATIONS
    Params = Vo2IdentificationParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        assert isinstance(params, Vo2IdentificationParams)
        return _vo2_phases(params) + [
            Phase("prbs", "Active walking: follow the target", params.prbs_s, "target")
        ]

    def check_station(self, station: StationInfo) -> None:
        super().check_station(station)
        _check_vo2_station(station)

    def create_run(
        self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]
    ) -> ProtocolRun:
        assert isinstance(params, Vo2IdentificationParams)
        m, src = resolve_max_work_rate(self.id, params, patient)
        assert m is not None
        return Vo2IdentificationRun(params, station, patient, m, src)


class Vo2Control(ProtocolDefinition):
    id = "vo2_control"
    title = "VO2 control (RST, square-wave reference)"
    description = (
        "Rest, passive walking (calibration), the RST controller armed at the passive VO2, then a "
        "square-wave VO2 reference: the controller sets the target work rate (0-50 % of the maximum) "
        "that the patient follows; heart-rate and VO2 ceilings pause the test (thesis 5.3.5-5.4.4)."
    )
    stations = LOKOMAT_STATIONS
    Params = Vo2ControlParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        assert isinstance(params, Vo2ControlParams)
        return _vo2_phases(params) + [
            Phase("armed", "Passive walking, controller armed", params.armed_s, "target"),
            Phase("active", "Active walking: follow the target", params.active_s, "target"),
        ]

    def check_station(self, station: StationInfo) -> None:
        super().check_station(station)
        _check_vo2_station(station)

    def prepare(
        self, params: Vo2ControlParams, patient: Mapping[str, Any]
    ) -> tuple[dict[str, Any], list[str], Any]:
        """Choose the model, design the controller and apply the arming rule (refusals are 422s)."""
        custom = params.custom_model.model_dump() if params.custom_model is not None else None
        try:
            model, notes = choose_design_model(
                params.design_model, patient, custom, params.min_model_fit_pct, REFERENCE_MODELS
            )
        except ValueError as exc:
            refuse(self.id, "design_model", str(exc))
        try:
            design = design_controller(
                model,
                sample_time_s=params.averaging_period_s,
                am_rise_time_s=params.am_rise_time_s,
                am_damping=params.am_damping,
                ao_rise_time_s=params.ao_rise_time_s,
                ao_damping=params.ao_damping,
                prefilter=(params.prefilter_rise_time_s, params.prefilter_damping)
                if params.prefilter
                else None,
            )
        except ValueError as exc:
            refuse(
                self.id,
                "design_model",
                f"the controller cannot be designed from {model.get('source')}: {exc}",
            )
        if design.vector_margin < params.min_vector_margin and not params.vector_margin_override_reason:
            refuse(
                self.id,
                "vector_margin_override_reason",
                f"vector margin {design.vector_margin:.3f} < {params.min_vector_margin:g} (thesis 2.3.11): the "
                f"controller designed from {model.get('source')} is not robust enough to arm; a clinician may "
                "override it with a reason",
            )
        if design.vector_margin < params.min_vector_margin:
            notes.append(
                f"vector margin {design.vector_margin:.3f} below {params.min_vector_margin:g}, armed on the "
                f"clinician's override: {params.vector_margin_override_reason}"
            )
        return model, notes, design

    def create_run(
        self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]
    ) -> ProtocolRun:
        assert isinstance(params, Vo2ControlParams)
        m, src = resolve_max_work_rate(self.id, params, patient)
        assert m is not None
        model, notes, design = self.prepare(params, patient)
        rng = model.get("work_rate_range_w")
        if isinstance(rng, (list, tuple)) and len(rng) == 2:
            lo, hi = params.reference_low_fraction * m, params.reference_high_fraction * m
            if lo < float(rng[0]) - 1e-6 or hi > float(rng[1]) + 1e-6:
                notes.append(
                    f"the reference levels ask for {lo:.1f}-{hi:.1f} W, outside the identified range "
                    f"{float(rng[0]):.1f}-{float(rng[1]):.1f} W (thesis 5.3.6)"
                )
        if params.reference_high_fraction > params.max_target_fraction:
            notes.append(
                "the high reference level needs more than the saturation limit allows: the target will "
                "saturate"
            )
        return Vo2ControlRun(params, station, patient, m, src, model, notes, design)

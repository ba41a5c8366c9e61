"""Parameters of the VO2 protocols (thesis chapter 5) and the names they share.

The walking part of the parameters (rest, passive calibration, gait speed, the estimate shown, the maximal work
rate, the loop rate) is ``work_rate_params.LokomatWalkParams``, shared with the work-rate tests (VO2's plant
contains chapter 4's inner loop, Fig. 5.3); the VO2 protocols rest and calibrate longer by default (300 s each).
The stations and the maximal work rate's rule are the work-rate tests' too (``LOKOMAT_STATIONS``,
``resolve_max_work_rate``).

The heart-rate suspender (``hr_*``) is a runner-owned suspender (``vo2_suspenders.py``): the session pauses when
the heart rate stays above ``hr_ceiling_bpm`` for ``hr_ceiling_hold_s`` and resumes by itself once it has stayed
at or below ``hr_resume_bpm`` (default 10/min below the ceiling: hysteresis) for ``hr_resume_after_s``
(``hr_auto_resume = false``: a person resumes).  The VO2 suspender (``vo2_*``) is one too, on the 20 s averages:
above ``vo2_ceiling_fraction`` of the VO2 peak it pauses, at or below ``vo2_resume_fraction`` (default 0.1 of the
peak below the ceiling) for ``vo2_resume_after_s`` it resumes (``vo2_auto_resume``).  All of them are safety
fields (clinician only).
"""

from __future__ import annotations

from typing import Any, Literal, Mapping

from pydantic import ConfigDict, Field, field_validator, model_validator

from backend.domain.protocols.base import SAFETY, FiniteModel
from backend.domain.protocols.vo2_reference_models import REFERENCE_MODELS
from backend.domain.protocols.work_rate_params import LOKOMAT_STATIONS, LokomatWalkParams, resolve_max_work_rate

__all__ = [
    "BREATH_STREAM", "DESIGN_MODEL_SOURCES", "HR_CHANNEL", "HR_STREAM", "LOKOMAT_STATIONS", "SIM_TRUTH_RECORD",
    "TABLE_5_2_ORDERS", "VO2_CHANNEL", "VO2_RECORD", "ModelIn", "Vo2ControlParams", "Vo2IdentificationParams",
    "Vo2Params", "resolve_max_work_rate", "vo2_peak",
]
BREATH_STREAM = "breath"
HR_STREAM = "heart_rate"
VO2_CHANNEL = "vo2_ml_min"
HR_CHANNEL = "hr_bpm"
#: the run's 20 s VO2 stream (one row per closed averaging window)
VO2_RECORD = "vo2_loop"
#: the simulator's truth averaged over each window (recorded only on a simulated station)
SIM_TRUTH_RECORD = "sim_truth_vo2_loop"
#: design_model values besides "reference:<preset>" (vo2_design.py)
DESIGN_MODEL_SOURCES = ("auto", "patient", "thesis_eq_5_2", "custom")
#: default distance of the heart-rate resume level below the ceiling (1/min)
HR_RESUME_BELOW_BPM = 10.0
#: default distance of the VO2 resume level below the ceiling (fraction of the VO2 peak)
VO2_RESUME_BELOW_FRACTION = 0.1

#: thesis Table 5.2's orders (na, nb1, k)
TABLE_5_2_ORDERS: tuple[tuple[int, int, int], ...] = tuple(
    (na, nb1, k) for na in (1, 2, 3, 4) for nb1 in (1,) for k in (1, 2, 3, 4)
)


class Vo2Params(LokomatWalkParams):
    """Shared by both VO2 protocols (see the module docstring)."""

    # -- the walking part (LokomatWalkParams), longer by default ----------------------------------------
    rest_s: float = Field(300.0, ge=5.0, le=1800.0, description="rest phase: baseline VO2 (s)")
    passive_s: float = Field(300.0, ge=30.0, le=1800.0, description="passive walking: calibration, passive VO2 (s)")
    # -- VO2 --------------------------------------------------------------------------------------------
    averaging_period_s: float = Field(
        20.0, ge=5.0, le=60.0, description="VO2 averaging period = sample time (thesis: 20 s)"
    )
    breath_max_hold_s: float = Field(
        30.0, ge=5.0, le=120.0,
        description="a breath value is held at most this long (a silent analyser gives missing samples, not a "
        "constant VO2) (s)",
    )
    passive_vo2_window_s: float = Field(
        60.0, ge=20.0, le=900.0, description="end of the passive phase averaged for the passive VO2 (s)"
    )
    show_estimate: bool = Field(
        True, description="show the work-rate estimate with the target (chapter 4's volitional feedback); false: "
        "target only",
    )
    hr_ceiling_bpm: float = Field(
        170.0, json_schema_extra=SAFETY, ge=60.0, le=230.0, description="suspender: heart-rate ceiling (1/min)"
    )
    hr_ceiling_hold_s: float = Field(5.0, json_schema_extra=SAFETY, ge=0.0, le=60.0,
                                     description="... exceeded for this long (s)")
    hr_resume_bpm: float | None = Field(
        None, json_schema_extra=SAFETY, ge=50.0, le=229.0,
        description="suspender: resume once the heart rate is at or below this (1/min; below the ceiling: "
        f"hysteresis); default {HR_RESUME_BELOW_BPM:g}/min below the ceiling",
    )
    hr_resume_after_s: float = Field(
        30.0, json_schema_extra=SAFETY, ge=0.0, le=600.0,
        description="... for this long before the session resumes by itself (s)",
    )
    hr_auto_resume: bool = Field(
        True, json_schema_extra=SAFETY, description="resume by itself (false: a person resumes)"
    )
    vo2_ceiling_fraction: float = Field(
        0.8, json_schema_extra=SAFETY, ge=0.05, le=1.0,
        description="suspender: 20 s VO2 above this fraction of the VO2 peak",
    )
    vo2_resume_fraction: float | None = Field(
        None, json_schema_extra=SAFETY, ge=0.0, le=0.99,
        description="suspender: resume once the 20 s VO2 is at or below this fraction of the VO2 peak (below the "
        f"ceiling: hysteresis); default {VO2_RESUME_BELOW_FRACTION:g} below the ceiling (at least half of it)",
    )
    vo2_resume_after_s: float = Field(
        20.0, json_schema_extra=SAFETY, ge=0.0, le=600.0,
        description="... for this long before the session resumes by itself (s; 20: two 20 s averages in a row)",
    )
    vo2_auto_resume: bool = Field(
        True, json_schema_extra=SAFETY, description="VO2 ceiling: resume by itself (false: a person resumes)"
    )
    vo2_peak_ml_min: float | None = Field(
        None, json_schema_extra=SAFETY, ge=100.0, le=8000.0,
        description="VO2 peak (ml/min); default: the patient record's",
    )

    @model_validator(mode="after")
    def _hr_checks(self) -> "Vo2Params":
        if self.hr_resume_bpm is not None and self.hr_resume_bpm >= self.hr_ceiling_bpm:
            raise ValueError("hr_resume_bpm must be below hr_ceiling_bpm (hysteresis)")
        if self.vo2_resume_fraction is not None and self.vo2_resume_fraction >= self.vo2_ceiling_fraction:
            raise ValueError("vo2_resume_fraction must be below vo2_ceiling_fraction (hysteresis)")
        return self

    @property
    def hr_resume_level_bpm(self) -> float:
        """The heart rate at or below which the suspender lets go."""
        if self.hr_resume_bpm is not None:
            return self.hr_resume_bpm
        return self.hr_ceiling_bpm - HR_RESUME_BELOW_BPM

    @property
    def vo2_resume_level_fraction(self) -> float:
        """The fraction of the VO2 peak at or below which the VO2 suspender lets go."""
        if self.vo2_resume_fraction is not None:
            return self.vo2_resume_fraction
        c = self.vo2_ceiling_fraction
        return max(c - VO2_RESUME_BELOW_FRACTION, 0.5 * c)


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
        120.0, ge=20.0, le=1200.0,
        description="end of the passive walking with the controller armed (thesis 5.3.6) (s)",
    )
    active_s: float = Field(1600.0, ge=60.0, le=7200.0, description="active phase, square-wave reference (s)")
    square_period_s: float = Field(800.0, ge=80.0, le=3600.0, description="period of the square-wave reference (s)")
    reference_low_fraction: float = Field(
        0.3, ge=0.0, le=1.0, description="low level: steady VO2 of this fraction of the maximal work rate"
    )
    reference_high_fraction: float = Field(0.45, ge=0.0, le=1.0, description="high level, the same")
    square_first: Literal["low", "high"] = Field("low", description="level of the first half period")
    arming_reference: Literal["session", "identification"] = Field(
        "session", description="reference at arming: this session's passive VO2, or the identification's"
    )
    max_target_fraction: float = Field(
        0.5, json_schema_extra=SAFETY, ge=0.01, le=1.0,
        description="work-rate target saturated to [0, this x maximum] (thesis: 0.5)",
    )
    design_model: str = Field(
        "auto", description="'auto', 'patient', 'thesis_eq_5_2', 'reference:<preset>' or 'custom' (vo2_design.py)",
    )
    custom_model: ModelIn | None = Field(None, description="the model for design_model = 'custom'")
    min_model_fit_pct: float = Field(
        10.0, json_schema_extra=SAFETY, ge=-100.0, le=100.0,
        description="a stored model needs this validation fit to design from",
    )
    am_rise_time_s: float = Field(200.0, ge=20.0, le=2000.0, description="A_m rise time (thesis 200 s)")
    am_damping: float = Field(0.9, gt=0.0, le=2.0, description="A_m damping (thesis 0.9)")
    ao_rise_time_s: float = Field(50.0, ge=10.0, le=2000.0, description="A_o rise time (thesis 50 s)")
    ao_damping: float = Field(0.9, gt=0.0, le=2.0, description="A_o damping (thesis 0.9)")
    prefilter: bool = Field(False, description="pre-filter F = lambda_f A_m / A_f on the reference (thesis 2.3.10)")
    prefilter_rise_time_s: float = Field(300.0, ge=20.0, le=3000.0, description="A_f rise time (s)")
    prefilter_damping: float = Field(1.0, gt=0.0, le=2.0, description="A_f damping")
    anti_windup: bool = Field(True, description="anti-windup realisation of thesis eq. 2.41 (false: naive)")
    min_vector_margin: float = Field(0.5, json_schema_extra=SAFETY, ge=0.0, le=2.0,
                                     description="arming rule (thesis 2.3.11: 0.5)")
    vector_margin_override_reason: str | None = Field(
        None, json_schema_extra=SAFETY, max_length=500,
        description="clinician only: arm although the vector margin is below the minimum",
    )
    robust_rise_time_band: float = Field(
        0.5, json_schema_extra=SAFETY, ge=0.05, le=5.0,
        description="arming rule over the model's 95 % confidence region (issue 15): the loop must be stable and "
        "its 10-90 % rise time within this fraction of the nominal design's",
    )
    robustness_override_reason: str | None = Field(
        None, json_schema_extra=SAFETY, max_length=500,
        description="clinician only: arm although the loop fails the check over the model's confidence region",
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

    @field_validator("vector_margin_override_reason", "robustness_override_reason")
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


def vo2_peak(params: Vo2Params, patient: Mapping[str, Any]) -> float | None:
    """The VO2 peak the VO2 ceiling is a fraction of (the parameter, else the patient record's; None: none)."""
    peak = params.vo2_peak_ml_min if params.vo2_peak_ml_min is not None else patient.get("vo2_peak_ml_min")
    return float(peak) if peak else None

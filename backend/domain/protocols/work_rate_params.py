"""Parameters of the Lokomat work-rate protocols (thesis chapter 4) and the exercise tests' target strategies.

``set`` and ``iet`` are one protocol with a target strategy chosen by the params (:meth:`SetParams.target`,
:meth:`IetParams.target`): a step from 0 to ``step_fraction`` of the maximal work rate (SET), or a ramp that
reaches the maximum in ``ramp_to_max_s`` and ends when the subject can no longer follow (IET, thesis 4.3.11).
Choices the thesis leaves open are documented in :mod:`backend.domain.protocols.work_rate_tests`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Mapping, overload

from pydantic import Field, model_validator

from backend.domain.protocols.base import SAFETY, ProtocolParams
from backend.domain.protocols.refusal import refuse
from backend.domain.protocols.util import rounded

LOKOMAT_STATIONS = ("lokomat", "lokomat_vo2")


class LokomatWalkParams(ProtocolParams):
    """The walking part shared by every Lokomat protocol that runs chapter 4's inner loop (thesis Fig. 4.11):
    the work-rate tests and the VO2 protocols, whose plant contains that loop (Fig. 5.3).  A protocol's params
    derive from it and may change a default (the VO2 protocols rest and calibrate longer)."""

    rest_s: float = Field(120.0, ge=5.0, le=1800.0, description="rest phase, standing in the Lokomat (s)")
    passive_s: float = Field(
        240.0, ge=30.0, le=1800.0, description="primary passive walking phase: passive model calibration (s)"
    )
    settle_s: float = Field(
        15.0, ge=0.0, le=120.0, description="start of the passive phase left out of the calibration (s)"
    )
    gait_speed_m_s: float = Field(0.5, ge=0.1, le=0.9, description="treadmill and reference-gait speed (m/s)")
    feedback_estimate: Literal["active", "corrected", "thesis"] = Field(
        "active",
        description="estimate shown to the subject: 'active' (signed, gait-phase-resolved, bias bounded and "
        "stated in docs/work_rate.md; default), 'corrected' (rectification-corrected) or 'thesis' (eq. 4.41 "
        "exactly)",
    )
    max_work_rate_w: float | None = Field(
        None,
        json_schema_extra=SAFETY,
        ge=1.0,
        le=500.0,
        description="maximal work rate (W); default: the patient record's (max_effort)",
    )
    control_rate_hz: float = Field(10.0, ge=5.0, le=100.0, description="loop rate (Hz)")

    @model_validator(mode="after")
    def _settle_inside_passive(self) -> "LokomatWalkParams":
        if self.settle_s > 0.5 * self.passive_s:
            raise ValueError(
                "settle_s must be at most half of passive_s (the rest calibrates the passive model)"
            )
        return self


class WorkRateParams(LokomatWalkParams):
    """The work-rate tests' parameters (thesis chapter 4): the walking part as it is."""


# ------------------------------------------------------------------------------------------ target strategies


@dataclass(frozen=True)
class StepTarget:
    """SET (thesis 4.3.11): the target steps from 0 to ``fraction`` of the maximum at the active phase's first
    tick and stays there; no end rule (the phase lasts ``active_s``)."""

    fraction: float

    name: ClassVar[str] = "step"
    #: no end rule: the step lasts the whole active phase
    end_after_s: ClassVar[float] = math.inf

    def target_w(self, elapsed_s: float, max_w: float) -> float:
        return self.fraction * max_w

    def scale_max_w(self, max_w: float) -> float:
        """Top of the patient display's scale."""
        return max(10.0, 1.6 * self.fraction * max_w)

    def bias_level_w(self, max_w: float) -> float:
        """The work rate at which the results quote the thesis estimate's expected bias: the step."""
        return self.fraction * max_w

    def cannot_follow(self, target_w: float, displayed_w: float, max_w: float) -> bool:
        return False

    def end_reason(self) -> str:
        return "duration reached"

    def results(self, max_w: float, peak_w: float | None, active_end: dict[str, Any]) -> dict[str, Any]:
        """The SET's own results: the step's level (``peak_w``, ``active_end``: not reported for a step)."""
        return {"target_w": rounded(max_w * self.fraction, 2), "step_fraction": self.fraction}


@dataclass(frozen=True)
class RampTarget:
    """IET (thesis 4.3.11): a ramp from ``start_fraction`` of the maximum reaching it in ``ramp_to_max_s``.  It
    ends when the subject "can no longer follow": the displayed estimate below ``(1 - shortfall_fraction)`` of
    the target for ``end_after_s`` once the target is above ``min_target_fraction`` of the maximum."""

    start_fraction: float
    ramp_to_max_s: float
    shortfall_fraction: float
    end_after_s: float
    min_target_fraction: float

    name: ClassVar[str] = "ramp"

    def target_w(self, elapsed_s: float, max_w: float) -> float:
        frac = self.start_fraction + (1.0 - self.start_fraction) * elapsed_s / self.ramp_to_max_s
        return frac * max_w

    def scale_max_w(self, max_w: float) -> float:
        return max(10.0, 1.15 * max_w)

    def bias_level_w(self, max_w: float) -> float:
        return 0.4 * max_w

    def cannot_follow(self, target_w: float, displayed_w: float, max_w: float) -> bool:
        """This sample counts towards the end rule (the clock of ``end_after_s`` runs while it holds)."""
        return (
            target_w >= self.min_target_fraction * max_w
            and displayed_w < (1.0 - self.shortfall_fraction) * target_w
        )

    def end_reason(self) -> str:
        return (
            f"the subject could no longer follow: estimate below {100 * (1 - self.shortfall_fraction):.0f} % of "
            f"the target for {self.end_after_s:g} s"
        )

    def results(self, max_w: float, peak_w: float | None, active_end: dict[str, Any]) -> dict[str, Any]:
        """The IET's own results: the ramp, the peak (best 30 s mean of the displayed estimate), how it ended."""
        slope = 60.0 * max_w * (1.0 - self.start_fraction) / self.ramp_to_max_s
        return {
            "ramp": {"slope_w_per_min": rounded(slope, 3), "ramp_to_max_s": self.ramp_to_max_s},
            "peak_work_rate_w": rounded(peak_w, 2),
            "active_end": active_end,
        }


TargetStrategy = StepTarget | RampTarget


class SetParams(WorkRateParams):
    active_s: float = Field(600.0, ge=30.0, le=3600.0, description="active phase, the step (s)")
    step_fraction: float = Field(
        0.4, ge=0.01, le=1.0, description="target as a fraction of the maximum (thesis: 0.4)"
    )
    final_passive_s: float = Field(240.0, ge=10.0, le=1800.0, description="secondary passive phase (s)")
    show_estimate_in_final_passive: bool = Field(
        False,
        description="show the estimate in the final passive phase (the thesis's original set-up; 4.5 "
        "recommends not to)",
    )
    tracking_settle_s: float = Field(
        30.0,
        ge=0.0,
        le=600.0,
        description="start of the active phase left out of the tracking statistics (s)",
    )

    @property
    def active_phase_s(self) -> float:
        return self.active_s

    def target(self) -> StepTarget:
        return StepTarget(self.step_fraction)


class IetParams(WorkRateParams):
    ramp_to_max_s: float = Field(
        600.0,
        ge=60.0,
        le=3600.0,
        description="time for the ramp to reach the maximal work rate (thesis: ~10 min)",
    )
    ramp_start_fraction: float = Field(
        0.0, ge=0.0, lt=1.0, description="target at the start of the ramp, fraction of the maximum"
    )
    max_active_s: float = Field(900.0, ge=30.0, le=5400.0, description="longest active phase (s)")
    end_shortfall_fraction: float = Field(
        0.2, gt=0.0, lt=1.0, description="'cannot follow': estimate below (1 - this) x target"
    )
    end_after_s: float = Field(20.0, ge=2.0, le=300.0, description="... for this long (s) ends the ramp")
    end_min_target_fraction: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="the end rule applies once the target is above this fraction of the maximum",
    )
    final_passive_s: float = Field(240.0, ge=10.0, le=1800.0, description="secondary passive phase (s)")
    show_estimate_in_final_passive: bool = Field(False, description="as for set")
    tracking_settle_s: float = Field(30.0, ge=0.0, le=600.0, description="as for set")

    @property
    def active_phase_s(self) -> float:
        return self.max_active_s

    def target(self) -> RampTarget:
        return RampTarget(
            self.ramp_start_fraction,
            self.ramp_to_max_s,
            self.end_shortfall_fraction,
            self.end_after_s,
            self.end_min_target_fraction,
        )


class MaxEffortParams(WorkRateParams):
    rest_s: float = Field(60.0, ge=5.0, le=1800.0, description="rest phase (s)")
    passive_s: float = Field(180.0, ge=30.0, le=1800.0, description="passive calibration phase (s)")
    bouts: int = Field(3, ge=1, le=10, description="bouts of maximal voluntary effort")
    bout_s: float = Field(12.0, ge=4.0, le=60.0, description="length of a bout (s)")
    bout_settle_s: float = Field(
        4.0, ge=0.0, le=30.0, description="start of a bout left out of its mean (filter rise, reaction) (s)"
    )
    recovery_s: float = Field(60.0, ge=10.0, le=600.0, description="passive walking after each bout (s)")

    @model_validator(mode="after")
    def _settle_inside_bout(self) -> "MaxEffortParams":
        if self.bout_settle_s >= self.bout_s - 1.0:
            raise ValueError("bout_settle_s must leave at least 1 s of the bout")
        return self


#: the params of the exercise tests (one run class, the target strategy chosen by the params)
ExerciseParams = SetParams | IetParams


@overload
def resolve_max_work_rate(
    protocol_id: str, params: LokomatWalkParams, patient: Mapping[str, Any], required: Literal[True] = True
) -> tuple[float, str]: ...


@overload
def resolve_max_work_rate(
    protocol_id: str, params: LokomatWalkParams, patient: Mapping[str, Any], required: bool
) -> tuple[float | None, str]: ...


def resolve_max_work_rate(
    protocol_id: str, params: LokomatWalkParams, patient: Mapping[str, Any], required: bool = True
) -> tuple[float | None, str]:
    """The maximal work rate the targets are fractions of: the parameter, else the patient record; when
    ``required`` (every protocol but ``max_effort``, which measures it), a refusal (422) when neither has one.
    A pure function of the params and the patient record, so ``compute(record)`` finds the same one."""
    if params.max_work_rate_w is not None:
        return float(params.max_work_rate_w), "parameter"
    v = patient.get("max_work_rate_w")
    if v is not None and float(v) > 0.0:
        return float(v), "patient record"
    if required:
        refuse(
            protocol_id,
            "max_work_rate_w",
            "the patient has no maximal work rate on record: run max_effort first "
            "(thesis 4.3.11) or set max_work_rate_w",
        )
    return None, "unknown"

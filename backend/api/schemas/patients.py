from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from backend.api.schemas.common import Strict, UtcDateTime

Side = Literal["left", "right"]


class PatientFields(Strict):
    paretic_side: Side | None = None
    body_mass_kg: float | None = Field(None, ge=15, le=300, description="body mass (kg)")
    body_weight_support_pct: float | None = Field(None, ge=0, le=100, description="body-weight support (% of weight)")
    max_work_rate_w: float | None = Field(None, ge=1, le=1000, description="maximal active work rate (W)")
    vo2_peak_ml_min: float | None = Field(None, ge=100, le=8000, description="peak oxygen uptake (ml/min)")
    rope_force_limit_lb: float | None = Field(None, gt=0.5, le=40,
                                              description="NDT rope force limit (lb), under the 50 lb "
                                                          "load-cell range")
    notes: str = Field("", max_length=4000)


class PatientIn(PatientFields):
    code: str = Field(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_-]+$",
                      description="pseudonymous patient code (no names)")


class PatientPatch(Strict):
    code: str | None = Field(None, min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_-]+$")
    paretic_side: Side | None = None
    body_mass_kg: float | None = Field(None, ge=15, le=300)
    body_weight_support_pct: float | None = Field(None, ge=0, le=100)
    max_work_rate_w: float | None = Field(None, ge=1, le=1000)
    vo2_peak_ml_min: float | None = Field(None, ge=100, le=8000)
    rope_force_limit_lb: float | None = Field(None, gt=0.5, le=40)
    notes: str | None = Field(None, max_length=4000)


class PatientOut(BaseModel):
    id: int
    code: str
    paretic_side: str | None
    body_mass_kg: float | None
    body_weight_support_pct: float | None
    max_work_rate_w: float | None
    vo2_peak_ml_min: float | None
    rope_force_limit_lb: float | None
    notes: str
    models: dict[str, Any]
    created_at: UtcDateTime
    updated_at: UtcDateTime

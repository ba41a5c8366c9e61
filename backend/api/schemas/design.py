"""Bodies of the /design/* endpoints (API_CONTRACT.md): bounded lists, unknown fields rejected."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from backend.api.schemas.common import Strict

Coeffs = Annotated[list[float], Field(min_length=1, max_length=64)]


class TfIn(Strict):
    """Continuous transfer function, coefficients in descending powers of s."""

    num: Coeffs
    den: Coeffs


class RiseSpec(Strict):
    rise_time_s: float = Field(gt=0, le=1e5)
    damping: float = Field(gt=0, le=5)


class RstIn(Strict):
    A: Coeffs = Field(description="plant denominator, ascending powers of q^-1, monic")
    B: Coeffs = Field(description="plant numerator B(q^-1) after the delay")
    delay: int = Field(ge=1, le=50, description="k, samples")
    Am: Coeffs | RiseSpec
    Ao: Coeffs | RiseSpec
    Af: Coeffs | RiseSpec | None = None
    sample_time_s: float = Field(gt=0, le=3600)
    integral: bool = True
    cancel_zeros: bool = True
    rise_time_definition: Literal["10-90", "eq2.44"] = "10-90"


class LoopShapingIn(Strict):
    plant: TfIn
    weight: TfIn
    gamma_factor: float = Field(1.1, ge=1.0, le=10.0)
    order: int | None = Field(None, ge=1, le=20)


class NuGapIn(Strict):
    g1: TfIn | None = None
    g2: TfIn | None = None
    family: list[TfIn] | None = Field(None, min_length=2, max_length=50)

    @model_validator(mode="after")
    def _one_form(self) -> "NuGapIn":
        if self.family is None and (self.g1 is None or self.g2 is None):
            raise ValueError("give either g1 and g2, or family")
        if self.family is not None and (self.g1 is not None or self.g2 is not None):
            raise ValueError("give either g1 and g2, or family, not both")
        return self


class FopiPlant(Strict):
    gain: float = Field(gt=0, le=1e6)
    time_constant: float = Field(gt=0, le=1e4, description="s")


class FopiIn(Strict):
    plant: FopiPlant
    crossover_rad_s: float = Field(gt=0, le=1e6)
    phase_margin_deg: float = Field(gt=0, lt=180)
    lambda_: float | None = Field(None, alias="lambda", gt=0, le=1)

    model_config = {**Strict.model_config, "populate_by_name": True}


class ArxIn(Strict):
    u: list[float] = Field(min_length=10, max_length=200_000)
    y: list[float] = Field(min_length=10, max_length=200_000)
    orders: list[Annotated[list[int], Field(min_length=3, max_length=3)]] = Field(min_length=1, max_length=100)
    split: float = Field(0.5, gt=0.1, lt=0.95)

    @model_validator(mode="after")
    def _same_length(self) -> "ArxIn":
        if len(self.u) != len(self.y):
            raise ValueError("u and y must have the same length")
        for o in self.orders:
            if not (1 <= o[0] <= 20 and 1 <= o[1] <= 20 and 0 <= o[2] <= 50):
                raise ValueError(f"order {o} outside na 1..20, nb+1 1..20, k 0..50")
        return self

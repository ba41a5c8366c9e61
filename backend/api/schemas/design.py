"""Bodies of the /design/* endpoints (API_CONTRACT.md): bounded lists, unknown fields rejected, and bounds on the
numbers themselves.

The bounds are what keeps a valid request inside the few seconds the sandbox allows it
(``backend/api/routes/design.py``), and numerically meaningful: coefficients finite and at most
:data:`COEFF_MAX` in magnitude, spanning at most :data:`COEFF_SPAN_MAX` between the largest and the smallest
non-zero one (a slycot ``td04ad`` spin was triggered by ``1e308`` over ``1e-308``), at most
:data:`MAX_COEFFS` per polynomial (degree 20; nu-gap of 50 plants with 64 coefficients took 41 s), transfer
functions with a non-zero leading denominator coefficient, and ARX records of at most :data:`ARX_MAX_SAMPLES`
samples with a least-squares work budget (200 000 samples x 100 orders took 67 s of CPU).  Every documented
design (thesis, NDT, SCKAFO examples in tests/api/test_design.py and docs/control_toolbox.md) is far inside them.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, ValidationInfo, field_validator, model_validator

from backend.api.schemas.common import Strict

#: largest coefficient magnitude accepted
COEFF_MAX = 1e12
#: largest ratio of the largest to the smallest non-zero coefficient of one polynomial (12 decades)
COEFF_SPAN_MAX = 1e12
#: coefficients per polynomial (degree 20)
MAX_COEFFS = 21
#: plants in a nu-gap family (190 pairs at most)
MAX_FAMILY = 20
#: ARX record length, order rows, and the budget on samples x sum over orders of (na + nb1)^2 (the least-squares
#: cost; about 2.5 s of CPU on the 2-core development machine at the budget)
ARX_MAX_SAMPLES = 50_000
ARX_MAX_ORDERS = 50
ARX_WORK_MAX = 1_000_000_000
#: largest magnitude of an ARX input or output sample
SAMPLE_MAX = 1e12


def _bounded_coefficients(values: list[float]) -> list[float]:
    """Finite (the base model refuses NaN/inf), |c| <= COEFF_MAX, and a span of at most COEFF_SPAN_MAX."""
    mags = [abs(c) for c in values if c != 0.0]
    if not mags:
        return values
    big, small = max(mags), min(mags)
    if big > COEFF_MAX:
        raise ValueError(f"a coefficient of magnitude {big:.3g} is over the limit {COEFF_MAX:.0e}; rescale the "
                         "units")
    if big / small > COEFF_SPAN_MAX:
        raise ValueError(f"the coefficients span {math.log10(big / small):.0f} decades (largest {big:.3g}, smallest "
                         f"non-zero {small:.3g}); at most {math.log10(COEFF_SPAN_MAX):.0f} are accepted: rescale "
                         "time or units, or set a negligible coefficient to 0")
    return values


Coeffs = Annotated[list[float], Field(min_length=1, max_length=MAX_COEFFS), AfterValidator(_bounded_coefficients)]


def _bounded_samples(values: list[float]) -> list[float]:
    if values and max(abs(v) for v in values) > SAMPLE_MAX:
        raise ValueError(f"a sample of magnitude over {SAMPLE_MAX:.0e}; rescale the units")
    return values


Samples = Annotated[list[float], Field(min_length=10, max_length=ARX_MAX_SAMPLES), AfterValidator(_bounded_samples)]


class TfIn(Strict):
    """Continuous transfer function, coefficients in descending powers of s."""

    num: Coeffs
    den: Coeffs

    @field_validator("den")
    @classmethod
    def _leading_den(cls, den: list[float]) -> list[float]:
        if den[0] == 0.0:
            raise ValueError("the leading denominator coefficient (highest power of s) must be non-zero; drop "
                         "leading zeros")
        return den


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
    family: list[TfIn] | None = Field(None, min_length=2, max_length=MAX_FAMILY)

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
    u: Samples
    y: Samples
    orders: list[Annotated[list[int], Field(min_length=3, max_length=3)]] = Field(min_length=1,
                                                                                  max_length=ARX_MAX_ORDERS)
    split: float = Field(0.5, gt=0.1, lt=0.95)

    @field_validator("y")
    @classmethod
    def _same_length(cls, y: list[float], info: ValidationInfo) -> list[float]:
        u = info.data.get("u")
        if u is not None and len(u) != len(y):
            raise ValueError(f"u and y must have the same length (u has {len(u)}, y has {len(y)})")
        return y

    @field_validator("orders")
    @classmethod
    def _orders_in_range(cls, orders: list[list[int]], info: ValidationInfo) -> list[list[int]]:
        for o in orders:
            if not (1 <= o[0] <= 20 and 1 <= o[1] <= 20 and 0 <= o[2] <= 50):
                raise ValueError(f"order {o} outside na 1..20, nb+1 1..20, k 0..50")
        n = len(info.data.get("u") or ())
        work = n * sum((o[0] + o[1]) ** 2 for o in orders)
        if work > ARX_WORK_MAX:
            raise ValueError(f"too much work for one request: {n} samples x {len(orders)} orders (samples x sum of "
                             f"(na + nb1)^2 = {work:.2e}, at most {ARX_WORK_MAX:.0e}); use fewer samples or orders")
        return orders

"""Control design endpoints: JSON in, JSON out (API_CONTRACT.md).  CPU-bound work runs off the event loop;
a request the method cannot serve (improper or unstable plant, singular Diophantine equation) is a 422 saying why."""

from __future__ import annotations

import asyncio
import math
from typing import Any, Callable

from fastapi import APIRouter, HTTPException

from backend.api.deps import Operator
from backend.api.schemas.design import ArxIn, FopiIn, LoopShapingIn, NuGapIn, RstIn
from backend.domain.design.arx import identify_arx
from backend.domain.design.fractional import design_fopi
from backend.domain.design.loopshaping import design_loopshaping
from backend.domain.design.nugap import nominal_of_family, nu_gap
from backend.domain.design.rst_design import design_rst

router = APIRouter(prefix="/design", tags=["design"])


def _clean(x: Any) -> Any:
    """JSON-safe: NaN/inf become null, numpy scalars floats."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        try:
            return _clean(x.item())
        except (TypeError, ValueError):
            return x
    return x


async def _run(fn: Callable[[], Any]) -> Any:
    try:
        return _clean(await asyncio.to_thread(fn))
    except ValueError as exc:
        raise HTTPException(422, [{"loc": ["body"], "msg": str(exc), "type": "value_error"}]) from None
    except (ArithmeticError, __import__("numpy").linalg.LinAlgError) as exc:
        raise HTTPException(422, [{"loc": ["body"], "msg": f"the design failed numerically: {exc}",
                                   "type": "value_error"}]) from None


def _spec(v: Any) -> Any:
    return v.model_dump() if hasattr(v, "model_dump") else v


@router.post("/rst")
async def rst(body: RstIn, principal: Operator) -> dict[str, Any]:
    """RST pole placement with integral action (thesis 2.3): R, S, T, Am, Ao, vector margin, Nyquist data."""
    return await _run(lambda: design_rst(
        body.A, body.B, body.delay, _spec(body.Am), _spec(body.Ao), body.sample_time_s, body.integral,
        cancel_zeros=body.cancel_zeros, Af=_spec(body.Af) if body.Af is not None else None,
        rise_time_definition=body.rise_time_definition).to_dict())


@router.post("/loopshaping")
async def loopshaping(body: LoopShapingIn, principal: Operator) -> dict[str, Any]:
    """McFarlane-Glover H-infinity loop shaping (NDT IV-B): b_opt, b_achieved, K, W K (negative feedback)."""
    return await _run(lambda: design_loopshaping(body.plant.model_dump(), body.weight.model_dump(),
                                                 body.gamma_factor, body.order).to_dict())


@router.post("/nu-gap")
async def nugap(body: NuGapIn, principal: Operator) -> dict[str, Any]:
    """Vinnicombe nu-gap of two plants, or the nominal of a family (argmin max gap, NDT IV-A)."""
    if body.family is not None:
        fam = [t.model_dump() for t in body.family]
        return await _run(lambda: nominal_of_family(fam).to_dict())
    g1, g2 = body.g1.model_dump(), body.g2.model_dump()  # type: ignore[union-attr]
    return await _run(lambda: {"nu_gap": nu_gap(g1, g2)})


@router.post("/fopi")
async def fopi(body: FopiIn, principal: Operator) -> dict[str, Any]:
    """PI^lambda tuning (SCKAFO eqs. 14-18) for a plant gain/(s (T s + 1))."""
    return await _run(lambda: design_fopi(body.plant.gain, body.plant.time_constant, body.crossover_rad_s,
                                          body.phase_margin_deg, lam=body.lambda_).to_dict())


@router.post("/arx")
async def arx(body: ArxIn, principal: Operator) -> dict[str, Any]:
    """ARX order table and model choice (thesis 2.2, Tables 3.1/5.2)."""
    return await _run(lambda: identify_arx(body.u, body.y, [tuple(o) for o in body.orders], body.split).to_dict())

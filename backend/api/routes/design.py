"""Control design endpoints: JSON in, JSON out (API_CONTRACT.md).

The computations run in a sandboxed worker process (``backend.services.sandbox``) with a wall-clock timeout:
slycot and the other native code they call can spin with the GIL held or crash on a hostile request, and that
must cost one request (503 with Retry-After, or 422), never the service.  The request schemas bound the inputs
(``backend/api/schemas/design.py``) so that a valid request finishes well inside the timeout.  A request the method
cannot serve (improper or unstable plant, singular Diophantine equation) is a 422 saying why."""

from __future__ import annotations

import math
from typing import Any, Callable

from fastapi import APIRouter, Request

from backend.api.deps import Operator
from backend.api.routes.gait import raise_for, sandbox_of
from backend.api.schemas.design import ArxIn, FopiIn, LoopShapingIn, NuGapIn, RstIn
from backend.domain.design.arx import identify_arx
from backend.domain.design.fractional import design_fopi
from backend.domain.design.loopshaping import design_loopshaping
from backend.domain.design.nugap import nominal_of_family, nu_gap
from backend.domain.design.rst_design import design_rst
from backend.services.sandbox import SandboxError, call_to_dict

router = APIRouter(prefix="/design", tags=["design"])

#: wall-clock time of one design computation in its worker; the bounded inputs take at most a few seconds
DESIGN_TIMEOUT_S = 15.0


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


async def _run(request: Request, fn: Callable[..., Any], *args: Any, to_dict: bool = True, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` (its ``to_dict()`` with ``to_dict``) in the sandbox; JSON-safe result."""
    sandbox = sandbox_of(request)
    try:
        if to_dict:
            out = await sandbox.run_async(call_to_dict, fn, *args, timeout_s=DESIGN_TIMEOUT_S, **kwargs)
        else:
            out = await sandbox.run_async(fn, *args, timeout_s=DESIGN_TIMEOUT_S, **kwargs)
    except SandboxError as exc:
        raise_for(exc, ["body"])
    return _clean(out)


def _spec(v: Any) -> Any:
    return v.model_dump() if hasattr(v, "model_dump") else v


@router.post("/rst")
async def rst(body: RstIn, principal: Operator, request: Request) -> dict[str, Any]:
    """RST pole placement with integral action (thesis 2.3): R, S, T, Am, Ao, vector margin, Nyquist data."""
    return await _run(request, design_rst, body.A, body.B, body.delay, _spec(body.Am), _spec(body.Ao),
                      body.sample_time_s, body.integral, cancel_zeros=body.cancel_zeros,
                      Af=_spec(body.Af) if body.Af is not None else None,
                      rise_time_definition=body.rise_time_definition)


@router.post("/loopshaping")
async def loopshaping(body: LoopShapingIn, principal: Operator, request: Request) -> dict[str, Any]:
    """McFarlane-Glover H-infinity loop shaping (NDT IV-B): b_opt, b_achieved, K, W K (negative feedback)."""
    return await _run(request, design_loopshaping, body.plant.model_dump(), body.weight.model_dump(),
                      body.gamma_factor, body.order)


@router.post("/nu-gap")
async def nugap(body: NuGapIn, principal: Operator, request: Request) -> dict[str, Any]:
    """Vinnicombe nu-gap of two plants, or the nominal of a family (argmin max gap, NDT IV-A)."""
    if body.family is not None:
        return await _run(request, nominal_of_family, [t.model_dump() for t in body.family])
    g1, g2 = body.g1.model_dump(), body.g2.model_dump()  # type: ignore[union-attr]
    return {"nu_gap": await _run(request, nu_gap, g1, g2, to_dict=False)}


@router.post("/fopi")
async def fopi(body: FopiIn, principal: Operator, request: Request) -> dict[str, Any]:
    """PI^lambda tuning (SCKAFO eqs. 14-18) for a plant gain/(s (T s + 1))."""
    return await _run(request, design_fopi, body.plant.gain, body.plant.time_constant, body.crossover_rad_s,
                      body.phase_margin_deg, lam=body.lambda_)


@router.post("/arx")
async def arx(body: ArxIn, principal: Operator, request: Request) -> dict[str, Any]:
    """ARX order table and model choice (thesis 2.2, Tables 3.1/5.2)."""
    return await _run(request, identify_arx, body.u, body.y, [tuple(o) for o in body.orders], body.split)

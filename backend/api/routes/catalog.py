"""What can be run: protocols (with the JSON Schema of their parameters) and simulated patients."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from backend.api.deps import Operator
from sim_devices import presets as sim_presets

router = APIRouter(tags=["catalog"])


@router.get("/protocols")
def list_protocols(principal: Operator, request: Request) -> list[dict[str, Any]]:
    """The catalog is built once per registry and kept on the app: building it (pydantic's JSON Schema of every
    protocol's parameters, the default phases) took 16 ms of CPU per request, eight times any other read, and
    under a 200-request burst that was a third of the service's CPU (``bench/bench_load.py``).  The registry
    does not change while the app runs."""
    reg = request.app.state.manager.protocols
    cached = getattr(request.app.state, "protocol_catalog", None)
    if cached is None or cached[0] is not reg:
        cached = (reg, [{"id": d.id, "title": d.title, "description": d.description,
                         "params_schema": d.params_schema(), "phases": _default_phases(d)} for d in reg.all()])
        request.app.state.protocol_catalog = cached
    return cached[1]


def _default_phases(d: Any) -> list[dict[str, Any]]:
    try:
        return [{"name": p.name, "title": p.title, "duration_s": p.duration_s} for p in d.phases(d.parse_params({}))]
    except Exception:  # noqa: BLE001 - a protocol whose parameters have no defaults
        return []


@router.get("/presets")
def list_presets(principal: Operator) -> list[dict[str, Any]]:
    return [{"id": p.id, "title": p.title, "protocols": list(p.protocols), "station": p.station,
             "description": p.description} for p in sim_presets.all_presets()]

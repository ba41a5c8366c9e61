"""What can be run: protocols (with the JSON Schema of their parameters) and simulated patients."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from backend.api.deps import Operator
from sim_devices import presets as sim_presets

router = APIRouter(tags=["catalog"])


@router.get("/protocols")
def list_protocols(principal: Operator, request: Request) -> list[dict[str, Any]]:
    reg = request.app.state.manager.protocols
    return [{"id": d.id, "title": d.title, "description": d.description, "params_schema": d.params_schema(),
             "phases": _default_phases(d)} for d in reg.all()]


def _default_phases(d: Any) -> list[dict[str, Any]]:
    try:
        return [{"name": p.name, "title": p.title, "duration_s": p.duration_s} for p in d.phases(d.parse_params({}))]
    except Exception:  # noqa: BLE001 - a protocol whose parameters have no defaults
        return []


@router.get("/presets")
def list_presets(principal: Operator) -> list[dict[str, Any]]:
    return [{"id": p.id, "title": p.title, "protocols": list(p.protocols), "station": p.station,
             "description": p.description} for p in sim_presets.all_presets()]

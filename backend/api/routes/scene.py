"""Where the 3D view (viser) listens, for the dashboard's embedded view."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from backend.api.deps import AnyUser

router = APIRouter(tags=["live"])


@router.get("/scene")
def scene_info(principal: AnyUser, request: Request) -> dict[str, Any]:
    scene = getattr(request.app.state, "scene", None)
    settings = request.app.state.settings
    if scene is None:
        return {"enabled": False, "url": None, "host": settings.viser_host, "port": settings.viser_port}
    return {"enabled": True, "url": scene.url, "host": scene.host, "port": scene.port}

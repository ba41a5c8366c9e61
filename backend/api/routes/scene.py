"""Where the 3D view (viser) listens, for the dashboard's embedded view.

The answer carries the per-start secret path the scene is served under (``backend/api/scene.py``): only a logged-in
user learns it, and asking is audited as viewing the live scene (once per user per 5 min)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from backend.api.deps import AnyUser, SessionDep
from backend.api.routes.audit import audit_read

router = APIRouter(tags=["live"])


@router.get("/scene")
def scene_info(principal: AnyUser, request: Request, db: SessionDep) -> dict[str, Any]:
    scene = getattr(request.app.state, "scene", None)
    settings = request.app.state.settings
    if scene is None:
        return {"enabled": False, "url": None, "host": settings.viser_host, "port": settings.viser_port,
                "path": None}
    if audit_read(db, request, principal.id, "scene_view", "scene", None, session_id=scene.session_id):
        db.commit()
    return {"enabled": True, "url": scene.url, "host": scene.host, "port": scene.port, "path": scene.path}

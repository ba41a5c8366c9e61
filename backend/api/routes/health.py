from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from sqlalchemy import text

from backend import __version__
from backend.api.deps import SessionDep

router = APIRouter(tags=["health"])


@router.get("/health")
def health(db: SessionDep) -> JSONResponse:
    try:
        db.execute(text("SELECT 1"))
        db_state = "ok"
    except Exception:  # noqa: BLE001
        db_state = "unavailable"
    code = 200 if db_state == "ok" else 503
    return JSONResponse({"status": "ok" if code == 200 else "degraded", "db": db_state, "version": __version__},
                        status_code=code)

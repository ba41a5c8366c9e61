"""``rehabloop simulate``: one whole session in fast simulated time, stored like any other session."""

from __future__ import annotations

import time
from typing import Any

from sqlalchemy import select

from backend.core.database import make_engine, make_session_factory
from backend.core.settings import Settings
from backend.domain.devices.registry import StationRegistry
from backend.domain.protocols.registry import default_registry
from backend.services.session_manager import Invalid, SessionManager
from backend.storage.migrate import upgrade_to_head
from backend.storage.models import Patient, SessionResult
from sim_devices import presets as sim_presets


def simulate_session(settings: Settings, protocol: str, *, preset: str | None = None,
                     params: dict[str, Any] | None = None, seed: int | None = None,
                     patient_code: str | None = None) -> dict[str, Any]:
    url = settings.resolved_database_url()
    upgrade_to_head(url)
    engine = make_engine(url)
    factory = make_session_factory(engine)
    # a simulation always uses simulated stations, whatever the service is configured to drive
    manager = SessionManager(factory, default_registry(), StationRegistry({}), batch_s=settings.record_batch_s)
    try:
        registry = manager.protocols
        registry.get(protocol)
        preset_id = preset or manager.default_preset(protocol)
        p = sim_presets.get(preset_id)
        code = patient_code or f"SIM-{preset_id}"
        with factory() as db:
            patient = db.scalar(select(Patient).where(Patient.code == code))
            if patient is None:
                patient = Patient(code=code, notes=f"virtual patient {p.title}", **p.patient)
                db.add(patient)
                db.commit()
            try:
                s = manager.create(db, patient_id=patient.id, protocol=protocol, params=params or {}, clock="fast",
                                   preset=preset_id, seed=seed, user_id=None)
            except Invalid as exc:
                raise ValueError(f"{exc.field}: {exc.message}") from None
            db.commit()
            sid, used_seed = s.id, s.seed
        t0 = time.perf_counter()
        manager.start(sid, None)
        manager.wait(sid)
        wall = time.perf_counter() - t0
        runner = manager.runners[sid]
        with factory() as db:
            res = db.get(SessionResult, sid)
            results = dict(res.data) if res else {}
        return {"session_id": sid, "protocol": protocol, "preset": preset_id, "seed": used_seed,
                "patient_code": code, "state": runner.state.value, "reason": runner.reason,
                "simulated_s": runner.t_s, "wall_s": wall, "results": results}
    finally:
        manager.close()
        engine.dispose()

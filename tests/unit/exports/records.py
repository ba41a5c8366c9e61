"""Small hand-made run records for the export unit tests (every value chosen by hand, so the expected output can
be written down by hand)."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from backend.domain.runner.documents import ChannelInfo
from backend.domain.runner.record import EventRecord, RunRecord, StreamRecord


def stream(name: str, rate_hz: float, t: Sequence[float], columns: dict[str, Sequence[float]],
           unit: str = "", role: str = "measured", **desc: Any) -> StreamRecord:
    axes = desc.get("axes") or [desc.get("axis")] * len(columns)
    chans = tuple(ChannelInfo(name, c, unit, rate_hz, i, desc.get("side"), role, desc.get("part"), axes[i])
                  for i, c in enumerate(columns))
    values = np.column_stack([np.asarray(v, dtype=float) for v in columns.values()]) if columns else \
        np.zeros((len(t), 0))
    return StreamRecord(name, chans, np.asarray(t, dtype=float), values)


def record(protocol: str, streams: Sequence[StreamRecord], *, patient: dict[str, Any] | None = None,
           events: Sequence[EventRecord] = (), end_t_s: float = 60.0, session_id: int = 7,
           params: dict[str, Any] | None = None) -> RunRecord:
    return RunRecord(
        session_id=session_id, protocol=protocol, params=params or {},
        patient=patient or {"id": 3, "code": "P-07", "body_mass_kg": 80.0}, station="sim", seed=1,
        control_rate_hz=10.0, plan=({"name": "rest", "kind": "rest"}, {"name": "active", "kind": "target"}),
        state="completed", reason=None, end_t_s=end_t_s, streams={s.name: s for s in streams}, events=tuple(events),
    )


PHASE_EVENTS = (
    EventRecord(0.0, "phase", "phase rest started", {"phase": "rest", "index": 0}),
    EventRecord(20.0, "phase", "phase rest ended: duration reached", {"phase": "rest", "reason": "duration reached"}),
    EventRecord(20.0, "phase", "phase active started", {"phase": "active", "index": 1}),
    EventRecord(60.0, "phase", "phase active ended: duration reached",
                {"phase": "active", "reason": "duration reached"}),
)


def vo2_record() -> RunRecord:
    """VO2 20 s averages 1000, 1500, 1200 mL/min; heart rate 100, 110, 120, 130 /min; body mass 80 kg."""
    return record("vo2_control", [
        stream("vo2_avg", 0.05, [20.0, 40.0, 60.0], {"vo2_ml_min": [1000.0, 1500.0, 1200.0]}, "ml/min"),
        stream("heart_rate", 1.0, [0.0, 1.0, 2.0, 3.0], {"hr_bpm": [100.0, 110.0, 120.0, 130.0]}, "1/min"),
    ], events=PHASE_EVENTS)

"""Running a protocol through the real runner on a simulated station, and reading what it emitted."""

from __future__ import annotations

import threading
from array import array
from typing import Any, Callable, Mapping

from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import Chunk, EventDoc, LiveDoc, RunStart
from backend.domain.runner.runner import SessionRunner

REGISTRY = default_registry()


class Capture:
    """A subscriber keeping every document."""

    def __init__(self) -> None:
        self.docs: list[Any] = []

    def __call__(self, doc: Any) -> None:
        self.docs.append(doc)

    def events(self, kind: str | None = None) -> list[EventDoc]:
        return [d for d in self.docs if isinstance(d, EventDoc) and (kind is None or d.kind == kind)]

    def frames(self) -> list[dict[str, Any]]:
        return [d.frame for d in self.docs if isinstance(d, LiveDoc)]

    def stream(self, name: str) -> list[dict[str, float]]:
        """Rows of one recorded stream, ``{"t_s": ..., channel: value}``."""
        start = next(d for d in self.docs if isinstance(d, RunStart))
        cols = sorted((c for c in start.channels if c.stream == name), key=lambda c: c.column)
        rows: list[dict[str, float]] = []
        for d in self.docs:
            if isinstance(d, Chunk) and d.stream == name:
                v: array = d.values
                n = d.n_channels
                for i, t in enumerate(d.t_s):
                    row = {"t_s": t}
                    for c in cols:
                        row[c.name] = v[i * n + c.column]
                    rows.append(row)
        return rows


class HoldingCapture(Capture):
    """A :class:`Capture` that holds the loop thread at given documents until the test releases it.

    With the fast clock a paused session runs on, in simulated time, to its maximal duration in a second or two
    of wall time: a test thread that polls for the pause can find the session already aborted.  ``holds`` are
    predicates taken in order; at the first document the next one is true of, the loop thread waits (at most
    ``timeout_s``) for :meth:`release`, and :meth:`wait_held` tells the test it is there.  Subscribers are called
    on the loop thread (``SessionRunner._emit``), so nothing moves on meanwhile."""

    def __init__(self, *holds: Callable[[Any], bool], timeout_s: float = 30.0) -> None:
        super().__init__()
        self._holds = list(holds)
        self._timeout_s = timeout_s
        self._held = threading.Event()
        self._go = threading.Event()

    def __call__(self, doc: Any) -> None:
        super().__call__(doc)
        if self._holds and self._holds[0](doc):
            self._holds.pop(0)
            self._go.clear()
            self._held.set()
            self._go.wait(self._timeout_s)

    def wait_held(self, timeout_s: float = 10.0) -> bool:
        ok = self._held.wait(timeout_s)
        self._held.clear()
        return ok

    def release(self) -> None:
        self._go.set()


def make_runner(
    protocol: str,
    station: Any,
    params: Mapping[str, Any],
    patient: Mapping[str, Any],
    seed: int = 1,
    live_fps: float = 30.0,
    capture: Capture | None = None,
) -> tuple[SessionRunner, Capture]:
    d = REGISTRY.get(protocol)
    cap = capture if capture is not None else Capture()
    r = SessionRunner(
        session_id=7,
        definition=d,
        params=d.parse_params(dict(params)),
        station=station,
        clock=SimClock(),
        patient=dict(patient),
        seed=seed,
        subscribers=[cap],
        live_fps=live_fps,
    )
    return r, cap


def run(
    protocol: str,
    station: Any,
    params: Mapping[str, Any],
    patient: Mapping[str, Any],
    seed: int = 1,
    live_fps: float = 30.0,
) -> tuple[SessionRunner, Capture]:
    r, cap = make_runner(protocol, station, params, patient, seed, live_fps)
    r.run_blocking()
    return r, cap


def stored_like_recorder(
    patient: dict[str, Any], results: Mapping[str, Any], session_id: int
) -> dict[str, Any]:
    """What the recorder does with ``results["patient_updates"]`` (backend/storage/recorder.py)."""
    up = results.get("patient_updates") or {}
    out = dict(patient)
    for k in ("max_work_rate_w", "vo2_peak_ml_min"):
        if up.get(k) is not None:
            out[k] = up[k]
    models = dict(out.get("models") or {})
    for k, v in (up.get("models") or {}).items():
        models[k] = {**v, "session_id": session_id, "at": "2024-01-01T00:00:00"}
    out["models"] = models
    return out

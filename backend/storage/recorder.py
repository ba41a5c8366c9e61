"""The recorder: a subscriber to the sessions' document streams that writes them to the database off the loop.

The control thread only appends documents to a queue (``__call__`` never blocks).  One writer thread drains the
queue and writes everything that arrived together in one transaction: sample chunks as packed float64 blobs through
a Core ``executemany`` insert (never an ORM object per sample), events, state changes, channel lists and results.
The runner emits a chunk at least every batch window (0.5 s by default), so a ``kill -9`` loses at most that much.

The start document is kept with the session (``sessions.start_doc``) and the stop document's simulator truth too
(``sessions.sim_truth``): with the chunks and events they are the session's record, which
``backend.storage.record_store.load_record`` reads back for re-analysis.  The run's results are its results
version 1 (``session_result_versions``) and the current results (``session_results``).
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
from array import array
from datetime import datetime, timezone
from typing import Any, Callable

from sqlalchemy import insert, select, update
from sqlalchemy.orm import Session, sessionmaker

from backend.domain.protocols.base import ProtocolDefinition, ProtocolRegistry
from backend.domain.runner.documents import Chunk, Document, EventDoc, LiveDoc, RunStart, RunStop, StateDoc
from backend.storage.models import (
    Patient,
    SampleChunk,
    SessionChannel,
    SessionEvent,
    SessionResult,
    SessionResultVersion,
    TrainingSession,
)
from backend.storage.record_store import analysis_of

#: patient fields a completed protocol may set through ``results['patient_updates']``
PATIENT_UPDATABLE = ("max_work_rate_w", "vo2_peak_ml_min")

log = logging.getLogger(__name__)
_LITTLE = sys.byteorder == "little"


def pack(a: array[float]) -> bytes:
    """Little-endian float64 bytes of an ``array('d')`` (portable between machines)."""
    if not _LITTLE:
        a = a.__copy__()
        a.byteswap()
    return a.tobytes()


class Recorder:
    #: the reason stored with the results version a run gave at its end
    RUN_RESULTS_REASON = "the run's results"

    def __init__(self, factory: sessionmaker[Session], on_error: Callable[[Exception], None] | None = None,
                 protocols: ProtocolRegistry | None = None) -> None:
        self.factory = factory
        #: the protocols whose ``analysis_version`` is stored with the run's results (default: the built-ins)
        self._protocols = protocols
        self._q: "queue.Queue[Document | None]" = queue.Queue()
        self._thread = threading.Thread(target=self._work, name="recorder", daemon=True)
        self._idle = threading.Condition()
        self._pending = 0
        self.on_error = on_error
        self.rows_written = 0
        self._thread.start()

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, LiveDoc):
            return
        with self._idle:
            self._pending += 1
        self._q.put(doc)

    def flush(self, timeout: float = 30.0) -> bool:
        """Wait until everything queued so far is written (tests, shutdown)."""
        with self._idle:
            return self._idle.wait_for(lambda: self._pending == 0, timeout)

    def close(self) -> None:
        self.flush()
        self._q.put(None)
        self._thread.join(timeout=10)

    # -- writer thread -----------------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            doc = self._q.get()
            if doc is None:
                return
            batch = [doc]
            while True:
                try:
                    nxt = self._q.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._write(batch)
                    return
                batch.append(nxt)
            self._write(batch)

    def _write(self, batch: list[Document]) -> None:
        try:
            with self.factory() as db, db.begin():
                chunks = []
                for doc in batch:
                    if isinstance(doc, Chunk):
                        n = len(doc.t_s)
                        chunks.append({
                            "session_id": doc.session_id, "stream": doc.stream, "t0_s": doc.t_s[0], "n": n,
                            "n_channels": doc.n_channels, "t_blob": pack(doc.t_s), "v_blob": pack(doc.values),
                        })
                        continue
                    if chunks:
                        db.execute(insert(SampleChunk), chunks)
                        self.rows_written += len(chunks)
                        chunks = []
                    self._write_doc(db, doc)
                if chunks:
                    db.execute(insert(SampleChunk), chunks)
                    self.rows_written += len(chunks)
        except Exception as exc:  # never kill the writer; report and go on
            log.exception("recorder failed to write %d documents", len(batch))
            if self.on_error:
                self.on_error(exc)
        finally:
            with self._idle:
                self._pending -= len(batch)
                self._idle.notify_all()

    def _write_doc(self, db: Session, doc: Document) -> None:
        now = datetime.now(timezone.utc)
        if isinstance(doc, RunStart):
            if doc.channels:  # (an empty executemany would insert one row of defaults)
                db.execute(insert(SessionChannel), [
                    {"session_id": doc.session_id, "stream": c.stream, "name": c.name, "unit": c.unit,
                     "rate_hz": c.rate_hz, "column": c.column, "side": c.side, "role": c.role, "part": c.part,
                     "axis": c.axis}
                    for c in doc.channels
                ])
            db.execute(update(TrainingSession).where(TrainingSession.id == doc.session_id).values(
                started_at=now, start_doc=doc.stored()))
        elif isinstance(doc, EventDoc):
            db.execute(insert(SessionEvent).values(
                session_id=doc.session_id, at=now, t_s=doc.t_s, kind=doc.kind, message=doc.message,
                user_id=doc.user_id, data=doc.data,
            ))
        elif isinstance(doc, StateDoc):
            db.execute(update(TrainingSession).where(TrainingSession.id == doc.session_id).values(
                state=doc.state, phase=doc.phase, elapsed_s=doc.t_s,
                **({"reason": doc.reason} if doc.reason is not None else {}),
            ))
        elif isinstance(doc, RunStop):
            protocol = db.scalar(select(TrainingSession.protocol).where(TrainingSession.id == doc.session_id))
            analysis_version, record_format = analysis_of(self._definition(protocol))
            db.merge(SessionResult(session_id=doc.session_id, created_at=now, data=doc.results, version=1))
            db.merge(SessionResultVersion(session_id=doc.session_id, version=1, created_at=now, created_by=None,
                                          analysis_version=analysis_version, record_format=record_format,
                                          reason=self.RUN_RESULTS_REASON, data=doc.results))
            db.execute(update(TrainingSession).where(TrainingSession.id == doc.session_id).values(
                state=doc.state, reason=doc.reason, ended_at=now, elapsed_s=doc.t_s, sim_truth=doc.sim_truth,
            ))
            updates = doc.results.get("patient_updates") if isinstance(doc.results, dict) else None
            if doc.state == "completed" and updates:
                self._update_patient(db, doc.session_id, updates, now)

    def _definition(self, protocol: str | None) -> ProtocolDefinition[Any] | None:
        """The protocol of a session (None when unknown: its results version then has no analysis version).

        A registry that does not build is logged, not raised: the stop document (the results) must be written
        whatever the version columns get."""
        if self._protocols is None:
            from backend.domain.protocols.registry import default_registry

            try:
                self._protocols = default_registry()
            except Exception:
                log.exception("the protocol registry did not build: results stored without an analysis version")
                return None
        return self._protocols.protocols.get(protocol) if protocol else None

    def _update_patient(self, db: Session, session_id: int, updates: dict, now: datetime) -> None:
        """Apply what a completed protocol learnt about its patient (maximal work rate, force profile, VO2 model):
        whitelisted scalar fields, and ``models`` merged by key.  Recorded as a session event."""
        session = db.get(TrainingSession, session_id)
        if session is None:
            return
        patient = db.get(Patient, session.patient_id)
        if patient is None:
            return
        changed: dict = {}
        for key in PATIENT_UPDATABLE:
            if key in updates and updates[key] is not None:
                changed[key] = {"from": getattr(patient, key), "to": updates[key]}
                setattr(patient, key, updates[key])
        models = updates.get("models")
        if isinstance(models, dict) and models:
            merged = dict(patient.models or {})
            for k, v in models.items():
                merged[k] = {**v, "session_id": session_id, "at": now.isoformat()} if isinstance(v, dict) else v
            patient.models = merged
            changed["models"] = sorted(models)
        if changed:
            patient.updated_at = now
            db.add(SessionEvent(session_id=session_id, at=now, kind="setting", message="patient record updated",
                                data={"patient_id": patient.id, "changes": changed}))

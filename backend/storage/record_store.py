"""A stored session's :class:`~backend.domain.runner.record.RunRecord`, read back from the database.

``load_record(db, session_id)`` gives exactly what :class:`~backend.domain.runner.record.RecordBuilder` built in
memory while the session ran (the input of ``ProtocolDefinition.compute`` at live completion), so that
re-analysis (``backend.services.reanalysis``) computes from the same input, bit for bit:

- streams: the channels of each stream (``session_channels``, in the order the start document declared them,
  columns in order) and the samples of its chunks in the order they were written (``sample_chunks.id``), unpacked
  from little-endian float64 (NaN = missing kept where it was);
- events: those with a session time (``t_s IS NOT NULL``) in the order they were written; the service's own
  events written after the run (``t_s`` NULL: "patient record updated", "reanalysed", display links, alarm
  acknowledgements) are not part of the record, as in the builder;
- the start document (``sessions.start_doc``, revision 0003): planned phases, parameters, patient record at the
  start, station, seed, control rate; the session's final state, reason and session time; the simulator's truth.

A session recorded before revision 0003 has no start document: :class:`RecordUnavailable`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.domain.protocols.base import ProtocolDefinition
from backend.domain.runner.documents import ChannelInfo
from backend.domain.runner.record import RECORD_FORMAT, EventRecord, RunRecord, StreamRecord, stream_record
from backend.storage.models import SampleChunk, SessionChannel, SessionEvent, TrainingSession

_F8 = np.dtype("<f8")


class RecordUnavailable(LookupError):
    """The session has no record to rebuild (unknown, or recorded before revision 0003)."""


def computes_results(definition: ProtocolDefinition[Any]) -> bool:
    """True when the protocol's results are ``compute(record)`` (it overrides ``ProtocolDefinition.compute``),
    False while it still gives them from its run (they cannot then be re-analysed)."""
    return type(definition).compute is not ProtocolDefinition.compute


def analysis_of(definition: ProtocolDefinition[Any] | None) -> tuple[int | None, int | None]:
    """``(analysis_version, record_format)`` stored with a results version: both None for results that are not
    a function of the record (a protocol that still uses its run's ``results``, or an unknown protocol)."""
    if definition is None or not computes_results(definition):
        return None, None
    return int(definition.analysis_version), RECORD_FORMAT


def _unpack(blobs: list[bytes]) -> np.ndarray:
    """Native float64 (a writable copy, as the builder gives) of concatenated little-endian float64 blobs."""
    return np.frombuffer(b"".join(blobs), dtype=_F8).astype(np.float64, copy=True)


def load_record(db: Session, session_id: int) -> RunRecord:
    """The record of session ``session_id`` as the database holds it (see the module docstring)."""
    s = db.get(TrainingSession, session_id)
    if s is None:
        raise RecordUnavailable(f"no session {session_id}")
    start = s.start_doc
    if start is None:
        raise RecordUnavailable(f"session {session_id} was recorded before revision 0003 (no start document): "
                                f"it cannot be re-analysed")
    by_stream: dict[str, list[ChannelInfo]] = {}
    for c in db.scalars(select(SessionChannel).where(SessionChannel.session_id == session_id)
                        .order_by(SessionChannel.id)):
        by_stream.setdefault(c.stream, []).append(ChannelInfo(
            c.stream, c.name, c.unit, c.rate_hz, c.column, c.side, c.role or "measured", c.part, c.axis))
    t_blobs: dict[str, list[bytes]] = {name: [] for name in by_stream}
    v_blobs: dict[str, list[bytes]] = {name: [] for name in by_stream}
    rows = db.execute(select(SampleChunk.stream, SampleChunk.t_blob, SampleChunk.v_blob)
                      .where(SampleChunk.session_id == session_id).order_by(SampleChunk.id))
    for stream, t_blob, v_blob in rows:
        if stream in t_blobs:  # a stream the start document did not declare is not in the record (as live)
            t_blobs[stream].append(t_blob)
            v_blobs[stream].append(v_blob)
    streams: dict[str, StreamRecord] = {
        name: stream_record(chans, _unpack(t_blobs[name]), _unpack(v_blobs[name]), name)
        for name, chans in by_stream.items()
    }
    events = tuple(
        EventRecord(float(e.t_s), e.kind, e.message, dict(e.data or {}), e.user_id)
        for e in db.scalars(select(SessionEvent).where(SessionEvent.session_id == session_id,
                                                       SessionEvent.t_s.is_not(None)).order_by(SessionEvent.id))
        if e.t_s is not None
    )
    return RunRecord(
        session_id=session_id, protocol=str(start.get("protocol", s.protocol)), params=dict(start["params"]),
        patient=dict(start["patient"]), station=str(start["station"]), seed=int(start["seed"]),
        control_rate_hz=float(start["control_rate_hz"]), plan=tuple(start["phases"]),
        state=s.state, reason=s.reason, end_t_s=float(s.elapsed_s), streams=streams, events=events,
        sim_truth=s.sim_truth,
    )

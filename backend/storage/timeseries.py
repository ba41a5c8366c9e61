"""Reading recorded time series back: one channel as numpy arrays, several as CSV rows."""

from __future__ import annotations

import io
import math
from typing import Iterable, Iterator

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.storage.models import SampleChunk, SessionChannel

_F8 = np.dtype("<f8")


class UnknownChannel(KeyError):
    pass


def list_channels(db: Session, session_id: int) -> list[SessionChannel]:
    return list(db.scalars(
        select(SessionChannel).where(SessionChannel.session_id == session_id)
        .order_by(SessionChannel.stream, SessionChannel.column)
    ))


def resolve(channels: list[SessionChannel], wanted: Iterable[str]) -> list[SessionChannel]:
    """Match ``stream.name`` or a bare ``name`` (when unique) to the session's channels."""
    by_full = {f"{c.stream}.{c.name}": c for c in channels}
    by_name: dict[str, list[SessionChannel]] = {}
    for c in channels:
        by_name.setdefault(c.name, []).append(c)
    out = []
    for w in wanted:
        if w in by_full:
            out.append(by_full[w])
        elif len(by_name.get(w, [])) == 1:
            out.append(by_name[w][0])
        elif w in by_name:
            raise UnknownChannel(f"channel {w!r} is ambiguous: use one of "
                                 f"{sorted(f'{c.stream}.{c.name}' for c in by_name[w])}")
        else:
            raise UnknownChannel(f"no channel {w!r} in this session")
    return out


def read_stream(db: Session, session_id: int, stream: str) -> tuple[np.ndarray, np.ndarray]:
    """All samples of one stream: times (n,) and values (n, channels), in time order."""
    rows = db.execute(
        select(SampleChunk.n, SampleChunk.n_channels, SampleChunk.t_blob, SampleChunk.v_blob)
        .where(SampleChunk.session_id == session_id, SampleChunk.stream == stream)
        .order_by(SampleChunk.t0_s, SampleChunk.id)
    ).all()
    if not rows:
        return np.empty(0), np.empty((0, 0))
    m = rows[0].n_channels
    t = np.frombuffer(b"".join(r.t_blob for r in rows), dtype=_F8)
    v = np.frombuffer(b"".join(r.v_blob for r in rows), dtype=_F8).reshape(-1, m)
    return t, v


def read_channel(db: Session, session_id: int, stream: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    ch = db.scalar(select(SessionChannel).where(
        SessionChannel.session_id == session_id, SessionChannel.stream == stream, SessionChannel.name == name))
    if ch is None:
        raise UnknownChannel(f"no channel {stream}.{name}")
    t, v = read_stream(db, session_id, stream)
    return t, (v[:, ch.column] if len(t) else np.empty(0))


def csv_rows(db: Session, session_id: int, channels: list[SessionChannel]) -> Iterator[str]:
    """CSV text: first column ``t_s``, one column per channel; streams at different rates are merged on time
    (empty cell where a stream has no sample at that instant)."""
    header = ["t_s"] + [f"{c.stream}.{c.name}" for c in channels]
    yield ",".join(header) + "\n"
    per_stream: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for c in channels:
        if c.stream not in per_stream:
            per_stream[c.stream] = read_stream(db, session_id, c.stream)
    if not per_stream:
        return
    all_t = np.unique(np.concatenate([t for t, _ in per_stream.values()]))
    cols = []
    for c in channels:
        t, v = per_stream[c.stream]
        col = np.full(all_t.shape, np.nan)
        if len(t):
            idx = np.searchsorted(all_t, t)
            col[idx] = v[:, c.column]
        cols.append(col)
    block = 5000
    for start in range(0, len(all_t), block):
        buf = io.StringIO()
        for i in range(start, min(start + block, len(all_t))):
            cells = [f"{all_t[i]:.6f}"]
            for col in cols:
                x = col[i]
                cells.append("" if math.isnan(x) else format(float(x), ".10g"))
            buf.write(",".join(cells) + "\n")
        yield buf.getvalue()

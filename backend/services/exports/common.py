"""What every export of a session shares: the session's metadata, channel selection by descriptor, uniform grids.

Every export is built from the session's :class:`~backend.domain.runner.record.RunRecord` as
``backend.storage.record_store.load_record`` reads it back (the same input as ``compute(record)``), plus a small
:class:`SessionMeta` that the API fills from the database (who ran it, when, the current results).  Nothing in
here reads the database, so the exports run in a sandbox worker on picklable arguments.

Pseudonymity: the only patient identifier any export writes is the patient's ``code`` (the pseudonym the clinic
chose, ``patients.code``).  The patient snapshot's other fields are health data, used only where a value needs
them (VO2 per kg needs the body mass) and never written as such; the patient's notes are not in the record.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from backend.domain.runner.documents import ChannelInfo
from backend.domain.runner.record import RunRecord, StreamRecord

#: channel roles that are measured or commanded signals worth exporting (not flags, statuses or bookkeeping)
SIGNAL_ROLES = frozenset({"force", "tared_force", "reference", "command", "measured", "estimate", "joint_angle"})


@dataclass(frozen=True)
class SessionMeta:
    """What the database knows about a session beyond its record (filled by the API, plain data)."""

    session_id: int
    protocol: str
    state: str
    software_version: str
    #: who created (ran) the session, by username; None for a command-line simulation
    operator: str | None = None
    created_at: str | None = None
    started_at: str | None = None
    ended_at: str | None = None
    preset: str | None = None
    clock: str | None = None
    #: the current results (``GET /sessions/{id}/results`` without the envelope), {} when none
    results: Mapping[str, Any] = field(default_factory=dict)
    results_version: int | None = None
    #: user id -> username, for the events' "who"
    usernames: Mapping[int, str] = field(default_factory=dict)
    #: the session's events without session time as well (``SessionEvent`` rows: t_s may be None)
    log: Sequence[Mapping[str, Any]] = ()


def patient_code(record: RunRecord) -> str:
    """The patient's pseudonymous code as the record's start snapshot holds it."""
    return str(record.patient.get("code") or f"patient-{record.patient.get('id', 'unknown')}")


def bids_label(text: str) -> str:
    """A BIDS label (letters and digits only) from a code: ``SIM-ndt_patient_1`` -> ``SIMndtpatient1``."""
    label = re.sub(r"[^A-Za-z0-9]", "", text)
    return label or "unknown"


def signal_channels(stream: StreamRecord, roles: Iterable[str] = SIGNAL_ROLES) -> list[tuple[int, ChannelInfo]]:
    """``(column index, descriptor)`` of the stream's channels whose role is in ``roles``."""
    wanted = set(roles)
    return [(i, c) for i, c in enumerate(stream.channels) if (c.role or "measured") in wanted]


def is_uniform_rate(rate_hz: float | None) -> bool:
    """True for a declared rate a fixed grid can carry (an integer number of Hz, at least 1 Hz)."""
    return rate_hz is not None and rate_hz >= 1.0 and abs(rate_hz - round(rate_hz)) < 1e-9


def frame_indices(t_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """The frame of each sample on the grid ``k / rate_hz`` of session time: the nearest frame, pushed on to the
    next free one when the previous sample took it, so that every sample keeps a frame of its own and the order.

    A device's time stamps jitter (the simulated load cells at 60 Hz are read on 4 ms ticks: 14-34 ms apart),
    and nearest-frame rounding alone put two samples on one frame 688 times in a 63 s session (one of them lost).
    With ``k_i = max(k_{i-1} + 1, round(t_i r))`` (``m_i = k_i - i`` made non-decreasing) a sample is at most as
    many frames late as samples came early in a burst; :func:`grid_shift_frames` reports the largest shift."""
    k = np.rint(np.asarray(t_s, dtype=float) * rate_hz).astype(np.int64)
    if k.size == 0:
        return k
    i = np.arange(k.size, dtype=np.int64)
    return np.maximum.accumulate(k - i) + i


def grid_shift_frames(t_s: np.ndarray, rate_hz: float) -> float:
    """Largest distance (in frames) between a sample's time and the frame :func:`frame_indices` gave it."""
    t = np.asarray(t_s, dtype=float)
    if t.size == 0:
        return 0.0
    return float(np.max(np.abs(frame_indices(t, rate_hz) - t * rate_hz)))


def on_grid(stream: StreamRecord, columns: Sequence[int], rate_hz: float, n_frames: int,
            dtype: type = np.float64) -> tuple[np.ndarray, int]:
    """The columns on the session's grid of ``n_frames`` frames at ``rate_hz`` (frame k at ``k / rate_hz`` s):
    ``(grid (n_frames, len(columns)), dropped)``; a frame no sample fell on is NaN (:func:`frame_indices` gives
    each sample its frame); ``dropped`` counts samples whose frame is past the grid's end."""
    grid: np.ndarray = np.full((n_frames, len(columns)), np.nan, dtype=dtype)
    if len(stream) == 0 or not columns:
        return grid, 0
    k = frame_indices(stream.t_s, rate_hz)
    ok = (k >= 0) & (k < n_frames)
    grid[k[ok], :] = stream.values[ok][:, list(columns)]
    return grid, int(k.size - int(ok.sum()))


def session_frames(record: RunRecord, rate_hz: float) -> int:
    """Frames of a grid at ``rate_hz`` that covers the whole session (0 .. its last sample or its end)."""
    last_s = record.end_t_s
    for st in record.streams.values():
        if not len(st):
            continue
        own = st.channels[0].rate_hz if st.channels else None
        if own is not None and is_uniform_rate(own):  # the stream's last frame on its own grid
            last_s = max(last_s, float(frame_indices(st.t_s, own)[-1]) / own)
        else:
            last_s = max(last_s, float(st.t_s[-1]))
    return int(math.ceil(last_s * rate_hz - 1e-9)) + 1


def phase_rows(record: RunRecord) -> list[dict[str, Any]]:
    """The phases that ran: ``{"name", "index", "onset_s", "duration_s", "end_reason", "kind", "role",
    "guide"}`` (kind, role and guide from the planned phase)."""
    plan = {int(i): p for i, p in enumerate(record.plan)}
    rows = []
    for ph in record.phases:
        planned = plan.get(ph.index, {})
        end = ph.t_end_s if ph.t_end_s is not None else record.end_t_s
        rows.append({"name": ph.name, "index": ph.index, "onset_s": ph.t_start_s,
                     "duration_s": max(0.0, end - ph.t_start_s), "end_reason": ph.end_reason,
                     "kind": planned.get("kind"), "role": planned.get("role"), "guide": planned.get("guide")})
    return rows


def marker_names(stream: StreamRecord) -> list[str]:
    """Markers of a mocap stream (channels of role ``marker`` named by their ``part``), in channel order."""
    out: list[str] = []
    for c in stream.channels:
        if c.role == "marker" and c.part and c.part not in out:
            out.append(c.part)
    return out


def marker_columns(stream: StreamRecord, marker: str) -> list[int]:
    """The x, y, z column indices of ``marker`` in a mocap stream."""
    cols = {c.axis: i for i, c in enumerate(stream.channels) if c.role == "marker" and c.part == marker}
    return [cols[a] for a in ("x", "y", "z")]


def mocap_stream(record: RunRecord) -> StreamRecord | None:
    """The record's marker stream (the first stream with ``marker`` channels), None without one."""
    for st in record.streams.values():
        if len(st) and any(c.role == "marker" for c in st.channels):
            return st
    return None


def gait_events(record: RunRecord) -> dict[str, list[float]]:
    """Heel strikes and toe-offs over the whole session from its markers (Zeni et al. 2008, the detector the
    protocol's results use: ``backend.domain.analysis.gait_events``), in session time; {} without markers or
    when the detector finds no gait (a session that did not walk)."""
    from backend.domain.analysis.gait_events import detect_gait_events

    st = mocap_stream(record)
    if st is None:
        return {}
    markers = {m: st.values[:, marker_columns(st, m)] for m in marker_names(st)
               if len(marker_columns_safe(st, m)) == 3}
    try:
        ev = detect_gait_events(st.t_s, markers)
    except ValueError:
        return {}
    return {"left_hs": list(ev.left_hs), "right_hs": list(ev.right_hs), "left_to": list(ev.left_to),
            "right_to": list(ev.right_to)}


def marker_columns_safe(stream: StreamRecord, marker: str) -> list[int]:
    """As :func:`marker_columns`, but [] when an axis is missing."""
    try:
        return marker_columns(stream, marker)
    except KeyError:
        return []


def finite_or_none(x: Any) -> float | None:
    """A finite float, or None (NaN, infinity, missing, not a number)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def flatten(data: Mapping[str, Any], prefix: str = "", max_items: int = 400) -> list[tuple[str, str]]:
    """``("a.b.c", "value")`` rows of a nested results dict (lists of numbers shortened), for reports."""
    out: list[tuple[str, str]] = []

    def walk(v: Any, key: str) -> None:
        if len(out) >= max_items:
            return
        if isinstance(v, Mapping):
            for k, x in v.items():
                walk(x, f"{key}.{k}" if key else str(k))
        elif isinstance(v, (list, tuple)) and v and all(isinstance(x, (int, float)) or x is None for x in v):
            shown = ", ".join(_fmt(x) for x in v[:8])
            out.append((key, f"[{shown}{', ...' if len(v) > 8 else ''}] ({len(v)})"))
        elif isinstance(v, (list, tuple)):
            if len(v) > 12:
                out.append((key, f"{len(v)} rows"))
            else:
                for i, x in enumerate(v):
                    walk(x, f"{key}[{i}]")
        else:
            out.append((key, _fmt(v)))

    walk(data, prefix)
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.4g}"
    if v is None:
        return "n/a"
    return str(v)

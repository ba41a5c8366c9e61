"""Reading recorded marker trials (C3D or marker CSV) and analysing them for the ``/gait/analyze`` contract.

Formats:

- **C3D** (read with ezc3d): every POINT whose label (after any ``Subject:`` prefix) is a marker name; units from
  ``POINT:UNITS`` (m, cm or mm, converted to mm); invalid points (negative residual, or all-zero coordinates as
  some writers store occlusions) become NaN; events of the ``EVENT`` group (Vicon/Visual3D ``Foot Strike`` /
  ``Foot Off`` with context ``Left``/``Right``, or labels ``LHS``/``RHS``/``LTO``/``RTO``) are kept as
  ``annotated_events`` for validation.
- **Marker CSV**: a header with ``t_s`` and ``<MARKER>_x``, ``<MARKER>_y``, ``<MARKER>_z`` columns in mm (the
  station's ``<MARKER>_x_mm`` names are accepted too); an empty cell or ``nan`` is a gap.

Errors are ``ValueError`` with a sentence a clinician can act on (unreadable content, missing heel markers, fewer
than two gait cycles); the API turns them into a 4xx answer.  Messages are bounded whatever the file holds: at most
20 marker names are listed ("... and N more"), and names and cells are cut to 40 characters.  A CSV is parsed
row by row into packed columns (a 20 MB file costs tens of MB, not hundreds), and the API parses uploads in a
sandboxed worker process (``backend.services.sandbox``), because ezc3d can crash on a corrupt C3D.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import tempfile
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union

import numpy as np
from numpy.typing import NDArray

from backend.domain.analysis.asymmetry import cycles_from_events, summarize
from backend.domain.analysis.gait_events import detect_gait_events

FloatArray = NDArray[np.float64]
Source = Union[str, os.PathLike[str], bytes, bytearray]

_UNIT_TO_MM = {"mm": 1.0, "m": 1000.0, "cm": 10.0}
_COLUMN = re.compile(r"^(?P<marker>.+?)_(?P<axis>[xyz])(?:_mm)?$", re.IGNORECASE)
_TIME_COLUMNS = ("t_s", "time_s", "time", "t")


@dataclass
class MarkerTrial:
    """A recorded trial: sample times (s) and marker positions ``(n, 3)`` in mm (NaN = gap)."""

    t_s: FloatArray
    markers: dict[str, FloatArray]
    rate_hz: float
    source: str = ""
    #: events annotated in the file (C3D EVENT group): keys ``left_hs``, ``right_hs``, ``left_to``, ``right_to``
    annotated_events: dict[str, list[float]] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------------------
# C3D
# ---------------------------------------------------------------------------------------------------------
def _param(params: Any, group: str, name: str) -> Any:
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return None


def _c3d_events(params: Any, first_frame_t_s: float) -> dict[str, list[float]]:
    labels = _param(params, "EVENT", "LABELS")
    times = _param(params, "EVENT", "TIMES")
    if labels is None or times is None:
        return {}
    contexts = _param(params, "EVENT", "CONTEXTS") or [""] * len(labels)
    times = np.asarray(times, dtype=float)
    if times.ndim == 2:  # row 0 minutes, row 1 seconds
        secs = times[0] * 60.0 + times[1]
    else:
        secs = times
    out: dict[str, list[float]] = {"left_hs": [], "right_hs": [], "left_to": [], "right_to": []}
    for label, ctx, tt in zip(labels, contexts, secs):
        lab, c = str(label).strip().lower(), str(ctx).strip().lower()
        side = "left" if c.startswith("l") else "right" if c.startswith("r") else None
        kind = None
        if lab in ("foot strike", "heel strike", "hs", "ic", "foot contact"):
            kind = "hs"
        elif lab in ("foot off", "toe off", "to", "fo"):
            kind = "to"
        elif lab in ("lhs", "rhs", "lto", "rto", "lfs", "rfs", "lfo", "rfo"):
            side = "left" if lab[0] == "l" else "right"
            kind = "hs" if lab[1:] in ("hs", "fs") else "to"
        if side and kind:
            out[f"{side}_{kind}"].append(float(tt) - first_frame_t_s)
    return {k: sorted(v) for k, v in out.items()}


def read_c3d(source: Source) -> MarkerTrial:
    """Read a C3D file (path or bytes) with ezc3d.  Raises ``ValueError`` if it is not a readable C3D."""
    import ezc3d  # imported here so the rest of the analysis does not need the C extension

    tmp: str | None = None
    if isinstance(source, (bytes, bytearray)):
        if len(source) < 512 or source[1] != 0x50:
            raise ValueError("not a C3D file (the header's second byte is not 0x50)")
        fd, tmp = tempfile.mkstemp(suffix=".c3d")
        with os.fdopen(fd, "wb") as fh:
            fh.write(source)
        path = tmp
        name = "upload.c3d"
    else:
        path = os.fspath(source)
        name = Path(path).name
        with open(path, "rb") as fh:
            head = fh.read(512)
        if len(head) < 512 or head[1] != 0x50:
            raise ValueError("not a C3D file (the header's second byte is not 0x50)")
    try:
        try:
            c3d = ezc3d.c3d(path, extract_forceplat_data=False)
        except Exception as exc:  # ezc3d raises RuntimeError/IOError with C++ messages
            raise ValueError(f"unreadable C3D content: {exc}") from exc
    finally:
        if tmp is not None:
            os.unlink(tmp)
    params = c3d["parameters"]
    rate = _param(params, "POINT", "RATE")
    labels = _param(params, "POINT", "LABELS") or []
    units = (_param(params, "POINT", "UNITS") or ["mm"])[0].strip().lower()
    if units not in _UNIT_TO_MM:
        raise ValueError(f"unknown C3D point units {units!r}")
    if rate is None or len(labels) == 0:
        raise ValueError("the C3D file has no marker (POINT) data")
    rate_hz = float(np.asarray(rate).ravel()[0])
    points = np.asarray(c3d["data"]["points"], dtype=float)  # (4, n_points, n_frames)
    residuals = np.asarray(c3d["data"].get("meta_points", {}).get("residuals", np.zeros((1, 0, 0))))
    n_frames = points.shape[2]
    first_frame = int(np.asarray(c3d["header"]["points"]["first_frame"]))
    t0 = first_frame / rate_hz
    t_s = np.arange(n_frames) / rate_hz
    scale = _UNIT_TO_MM[units]
    markers: dict[str, FloatArray] = {}
    for i, label in enumerate(labels):
        mname = str(label).split(":")[-1].strip().upper()
        if not mname:
            continue
        xyz = points[:3, i, :].T * scale
        invalid = np.all(xyz == 0.0, axis=1)
        if residuals.ndim == 3 and residuals.shape[1] > i:
            invalid |= residuals[0, i, :] < 0
        xyz = np.where(invalid[:, None], np.nan, xyz)
        markers.setdefault(mname, xyz)
    return MarkerTrial(t_s, markers, rate_hz, name, _c3d_events(params, t0))


# ---------------------------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------------------------
#: the csv module's limit on one field (128 KiB): a longer field is refused with a reason, not a crash
CSV_FIELD_LIMIT = csv.field_size_limit()
#: how many names an error message lists at most ("... and N more"), and how long each may be
_LIST_AT_MOST = 20
_NAME_AT_MOST = 40


def _short(text: str, at_most: int = _NAME_AT_MOST) -> str:
    """``text`` cut to ``at_most`` characters (an ellipsis marks the cut): error messages stay readable."""
    return text if len(text) <= at_most else text[: at_most - 1] + "\u2026"


def _name_list(names: list[str]) -> str:
    """At most ``_LIST_AT_MOST`` names, each shortened, then "and N more": a bounded message for any header."""
    shown = ", ".join(_short(n) for n in names[:_LIST_AT_MOST])
    rest = len(names) - _LIST_AT_MOST
    return f"{shown} and {rest} more" if rest > 0 else shown


def _parse_float(cell: str, row: int, col: str) -> float:
    c = cell.strip()
    if c == "" or c.lower() in ("nan", "na", "null", "none"):
        return math.nan
    try:
        return float(c)
    except ValueError:
        raise ValueError(f"row {row}, column {_short(col)!r}: {_short(cell)!r} is not a number") from None


def _csv_text(source: Source) -> tuple[io.TextIOBase, str]:
    """A text stream over the CSV (never the whole file as one string) and its display name."""
    if isinstance(source, (bytes, bytearray)):
        return io.TextIOWrapper(io.BytesIO(bytes(source)), encoding="utf-8-sig", newline=""), "upload.csv"
    if isinstance(source, str) and ("\n" in source or "," in source) and not os.path.exists(source):
        return io.StringIO(source, newline=""), "text"
    p = Path(os.fspath(source))
    return open(p, encoding="utf-8-sig", newline=""), p.name


def read_marker_csv(source: Source) -> MarkerTrial:
    """Read a marker CSV (path, bytes or text): ``t_s`` then ``<MARKER>_x/_y/_z`` columns in mm.

    Streamed: rows are parsed one at a time into packed float columns (8 bytes a value), so a 20 MB upload
    costs tens of MB, not the lists of strings of the whole file.  Row numbers in messages are the file's
    lines.  A field over :data:`CSV_FIELD_LIMIT` characters (the csv module's limit) is refused with a reason."""
    stream, name = _csv_text(source)
    with stream:
        try:
            return _read_csv_stream(stream, name)
        except UnicodeDecodeError:
            raise ValueError("unreadable CSV: not UTF-8 text") from None


def _read_csv_stream(stream: io.TextIOBase, name: str) -> MarkerTrial:
    sample = stream.read(4096)
    stream.seek(0)
    try:
        dialect: Any = csv.Sniffer().sniff(sample, delimiters=",;\t")
    except csv.Error:
        dialect = csv.excel
    reader = csv.reader(stream, dialect)
    try:
        header: list[str] | None = None
        t_col = -1
        markers_cols: dict[str, dict[str, int]] = {}
        t_vals = array("d")
        columns: dict[tuple[str, str], array] = {}
        n_rows = 0
        for r in reader:
            if not any(c.strip() for c in r):
                continue
            if header is None:
                header = [h.strip() for h in r]
                t_col, markers_cols = _csv_columns(header)
                columns = {(m, a): array("d") for m in markers_cols for a in "xyz"}
                continue
            row = reader.line_num
            if len(r) < len(header):
                raise ValueError(f"row {row} has {len(r)} cells, the header has {len(header)}")
            t_vals.append(_parse_float(r[t_col], row, header[t_col]))
            for (m, a), col in columns.items():
                j = markers_cols[m][a]
                col.append(_parse_float(r[j], row, header[j]))
            n_rows += 1
    except csv.Error as exc:
        if "field limit" in str(exc):
            raise ValueError(f"unreadable CSV: a field on line {reader.line_num} is longer than "
                             f"{CSV_FIELD_LIMIT // 1024} KiB; a marker CSV has short numeric cells") from None
        raise ValueError(f"unreadable CSV (line {reader.line_num}): {_short(str(exc), 200)}") from None
    if header is None or n_rows == 0:
        raise ValueError("unreadable CSV: it needs a header row and data rows")
    t_s = np.frombuffer(t_vals, dtype=float).copy()
    if not np.all(np.isfinite(t_s)):
        raise ValueError("the time column has empty or non-numeric cells")
    if len(t_s) > 1 and not np.all(np.diff(t_s) > 0):
        raise ValueError("time stamps in 't_s' must increase strictly")
    markers = {
        m: np.column_stack([np.frombuffer(columns[(m, a)], dtype=float) for a in "xyz"]) for m in markers_cols
    }
    rate = 1.0 / float(np.median(np.diff(t_s))) if len(t_s) > 1 else math.nan
    return MarkerTrial(t_s - t_s[0], markers, rate, name)


def _csv_columns(header: list[str]) -> tuple[int, dict[str, dict[str, int]]]:
    """The time column's index and, per marker with all three axes, the index of each axis's column."""
    lower = [h.lower() for h in header]
    t_col = next((lower.index(c) for c in _TIME_COLUMNS if c in lower), None)
    if t_col is None:
        raise ValueError("the CSV has no time column 't_s'")
    cols: dict[str, dict[str, int]] = {}
    for j, h in enumerate(header):
        m = _COLUMN.match(h)
        if m and j != t_col:
            cols.setdefault(m.group("marker").upper(), {})[m.group("axis").lower()] = j
    markers_cols = {k: v for k, v in cols.items() if set(v) == {"x", "y", "z"}}
    if not markers_cols:
        raise ValueError("the CSV has no marker columns named <MARKER>_x, <MARKER>_y, <MARKER>_z")
    return t_col, markers_cols


def read_trial(source: Source, filename: str | None = None) -> MarkerTrial:
    """C3D or CSV, chosen by the file name's extension or, failing that, by the content's C3D signature."""
    fname = (filename or (os.fspath(source) if isinstance(source, (str, os.PathLike)) else "")).lower()
    if fname.endswith(".c3d"):
        return read_c3d(source)
    if fname.endswith((".csv", ".txt", ".tsv")):
        return read_marker_csv(source)
    if isinstance(source, (bytes, bytearray)):
        if len(source) > 1 and source[1] == 0x50:
            return read_c3d(source)
        return read_marker_csv(source)
    with open(os.fspath(source), "rb") as fh:
        head = fh.read(2)
    return read_c3d(source) if len(head) > 1 and head[1] == 0x50 else read_marker_csv(source)


# ---------------------------------------------------------------------------------------------------------
# analysis
# ---------------------------------------------------------------------------------------------------------
def analyze_trial(
    trial: MarkerTrial | Source,
    paretic_side: Literal["left", "right"],
    *,
    filename: str | None = None,
    max_gap_s: float = 0.1,
    cutoff_hz: float = 10.0,
) -> dict[str, Any]:
    """Gait events, per-cycle swing times, step lengths and asymmetry indices (NDT eqs. 12-13), and the summary.

    Returns the ``/gait/analyze`` answer: ``{"events": {...}, "cycles": [...], "summary": {"asym_sp_pct":
    {"mean", "sd", "n"}, "asym_sl_pct": {...}}}`` plus ``paretic_side``, ``axes``, ``rate_hz``, ``n_frames``,
    ``stride_period_s`` and ``rejected_cycles``.
    """
    if paretic_side not in ("left", "right"):
        raise ValueError("paretic_side must be 'left' or 'right'")
    tr = trial if isinstance(trial, MarkerTrial) else read_trial(trial, filename)
    missing = [m for m in ("LHEE", "RHEE") if m not in tr.markers]
    if missing:
        found = _name_list(sorted(tr.markers)) or "none"
        raise ValueError(f"missing heel marker(s): {', '.join(missing)} (found: {found})")
    events = detect_gait_events(tr.t_s, tr.markers, max_gap_s=max_gap_s, cutoff_hz=cutoff_hz)
    cycles, rejected = cycles_from_events(events, paretic_side)
    if len(cycles) < 2:
        raise ValueError(
            f"fewer than two complete gait cycles (found {len(cycles)}; "
            f"{len(events.hs(paretic_side))} {paretic_side} heel strikes): record a longer walk"
        )
    return {
        "paretic_side": paretic_side,
        "events": events.as_dict(),
        "cycles": [c.as_dict() for c in cycles],
        "summary": {
            "asym_sp_pct": summarize([c.asym_sp_pct for c in cycles]),
            "asym_sl_pct": summarize([c.asym_sl_pct for c in cycles]),
        },
        "axes": {
            "vertical": list(events.axes.vertical),
            "walking": list(events.axes.walking),
            "mode": events.axes.mode,
            "pelvis_reference": events.axes.pelvis_reference,
        },
        "rate_hz": tr.rate_hz,
        "n_frames": int(len(tr.t_s)),
        "stride_period_s": events.stride_period_s,
        "rejected_cycles": rejected,
    }

"""Reading recorded marker trials (C3D, marker CSV, OpenSim TRC) and analysing them for the ``/gait/analyze`` contract.

Formats (times are always the file's own: the CSV's ``t_s``, the TRC's ``Time``, C3D frame times counted from the
file's first frame, ``(first_frame + k) / rate``; cropping a file never moves its events):

- **C3D** (read with ezc3d): every POINT, its label freed of a ``Subject:`` prefix; units from
  ``POINT:UNITS`` (m, cm or mm, converted to mm); invalid points (negative residual, or all-zero coordinates as
  some writers store occlusions) become NaN; annotated events in every common form
  (:mod:`backend.domain.analysis.c3d_events`) are kept as ``annotated_events`` and compared with the detected ones.
- **Marker CSV**: a header with ``t_s`` and ``<MARKER>_x``, ``<MARKER>_y``, ``<MARKER>_z`` columns in mm (also
  ``<MARKER>_x_mm``, and RehabLoop's own export ``mocap.<MARKER>_x_mm``, whose rows of other streams, with every
  marker cell empty, are dropped); an empty cell or ``nan`` is a gap.
- **TRC** (:mod:`backend.domain.analysis.trc`).

Marker names of any lab are mapped to the standard names by :mod:`backend.domain.analysis.marker_mapping`
(automatic, plus a user ``marker_map``).

Errors are ``ValueError`` with a sentence a clinician can act on (unreadable content, missing heel markers, no
step found); a trial with one step is not an error: it gives its events and the indices it supports, with
``n``.  The API turns errors into a 4xx answer.  Messages are bounded whatever the file holds: at most 20 marker
names are listed ("... and N more"), and names and cells are cut to 40 characters.  A CSV is parsed row by row
into packed columns (a 30 MB file costs tens of MB, not hundreds), and the API parses uploads in a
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
from typing import Any, Literal, Mapping, Sequence, Union

import numpy as np
from numpy.typing import NDArray

from backend.domain.analysis import c3d_events
from backend.domain.analysis.asymmetry import asymmetry_pct, cycles_from_events, other_side, summarize
from backend.domain.analysis.gait_events import GaitEvents, detect_gait_events
from backend.domain.analysis.gait_foot_speed import EventDetail, detect_foot_speed_events
from backend.domain.analysis.marker_mapping import MarkerMapping, resolve
from backend.domain.analysis.trc import is_trc, read_trc

FloatArray = NDArray[np.float64]
Source = Union[str, os.PathLike[str], bytes, bytearray]

_UNIT_TO_MM = {"mm": 1.0, "m": 1000.0, "cm": 10.0}
_COLUMN = re.compile(r"^(?P<marker>.+?)[_. ](?P<axis>[xyz])(?:_(?P<unit>mm|m|cm))?$", re.IGNORECASE)
_TIME_COLUMNS = ("t_s", "time_s", "time", "t")
#: gaps up to this long are filled (cubic spline); longer ones stay gaps and are reported
MAX_GAP_S = 0.1
#: how many points of each trajectory the answer carries for the page's plot
PLOT_POINTS = 1500
Method = Literal["foot_speed", "zeni"]
METHODS = {
    "foot_speed": "foot-marker speed thresholds (Bonci et al. 2022) with a force-plate bias model",
    "zeni": "Zeni et al. (2008) coordinate method",
}


@dataclass
class MarkerTrial:
    """A recorded trial: sample times (s, the file's own time base) and marker positions ``(n, 3)`` in mm (NaN =
    gap), under the file's own labels."""

    t_s: FloatArray
    markers: dict[str, FloatArray]
    rate_hz: float
    source: str = ""
    #: events annotated in the file (C3D EVENT group): keys ``left_hs``, ``right_hs``, ``left_to``, ``right_to``
    annotated_events: dict[str, list[float]] = field(default_factory=dict)
    #: where the time base comes from (shown with the result)
    time_base: str = ""
    #: frames the reader dropped or inserted (rows of other streams in a RehabLoop export; missing grid frames)
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------------------
# C3D
# ---------------------------------------------------------------------------------------------------------
def _param(params: Any, group: str, name: str) -> Any:
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return None


def _c3d_path(source: Source) -> tuple[str, str | None, str]:
    """A path to read (a temporary file for bytes), the temporary path to delete, and the display name."""
    if isinstance(source, (bytes, bytearray)):
        if len(source) < 512 or source[1] != 0x50:
            raise ValueError("not a C3D file (the header's second byte is not 0x50)")
        fd, tmp = tempfile.mkstemp(suffix=".c3d")
        with os.fdopen(fd, "wb") as fh:
            fh.write(source)
        return tmp, tmp, "upload.c3d"
    path = os.fspath(source)
    with open(path, "rb") as fh:
        head = fh.read(512)
    if len(head) < 512 or head[1] != 0x50:
        raise ValueError("not a C3D file (the header's second byte is not 0x50)")
    return path, None, Path(path).name


def open_c3d(source: Source) -> tuple[Any, str]:
    """The ezc3d object of a C3D (path or bytes) and its display name; ValueError when unreadable."""
    import ezc3d  # imported here so the rest of the analysis does not need the C extension

    path, tmp, name = _c3d_path(source)
    try:
        try:
            return ezc3d.c3d(path, extract_forceplat_data=False), name
        except Exception as exc:  # ezc3d raises RuntimeError/IOError with C++ messages
            raise ValueError(f"unreadable C3D content: {exc}") from exc
    finally:
        if tmp is not None:
            os.unlink(tmp)


def read_c3d(source: Source) -> MarkerTrial:
    """Read a C3D file (path or bytes) with ezc3d.  Raises ``ValueError`` if it is not a readable C3D."""
    c3d, name = open_c3d(source)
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
    first_frame = int(np.asarray(c3d["header"]["points"]["first_frame"]))  # 0-based in ezc3d
    t_s = (first_frame + np.arange(n_frames)) / rate_hz
    scale = _UNIT_TO_MM[units]
    markers: dict[str, FloatArray] = {}
    for i, label in enumerate(labels):
        mname = str(label).split(":")[-1].strip()
        if not mname:
            continue
        xyz = points[:3, i, :].T * scale
        invalid = np.all(xyz == 0.0, axis=1)
        if residuals.ndim == 3 and residuals.shape[1] > i:
            invalid |= residuals[0, i, :] < 0
        xyz = np.where(invalid[:, None], np.nan, xyz)
        markers.setdefault(mname, xyz)
    base = f"C3D frames from first frame {first_frame + 1} at {rate_hz:g} Hz (t = (frame - 1) / rate)"
    return MarkerTrial(t_s, markers, rate_hz, name, c3d_events.read_events(c3d), base)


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

    Streamed: rows are parsed one at a time into packed float columns (8 bytes a value), so a 30 MB upload
    costs tens of MB, not the lists of strings of the whole file; columns that are not marker coordinates are
    skipped.  Row numbers in messages are the file's lines.  A field over :data:`CSV_FIELD_LIMIT` characters
    (the csv module's limit) is refused with a reason."""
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
        markers_cols: dict[str, dict[str, tuple[int, float]]] = {}
        t_vals = array("d")
        columns: dict[tuple[str, str], array] = {}
        plan: list[tuple[array, int, float, str]] = []
        n_rows = dropped = 0
        for r in reader:
            if not any(c.strip() for c in r):
                continue
            if header is None:
                header = [h.strip() for h in r]
                t_col, markers_cols = _csv_columns(header)
                columns = {(m, a): array("d") for m in markers_cols for a in "xyz"}
                plan = [(columns[(m, a)], j, scale, header[j]) for m in markers_cols
                        for a, (j, scale) in sorted(markers_cols[m].items())]
                continue
            row = reader.line_num
            if len(r) < len(header):
                raise ValueError(f"row {row} has {len(r)} cells, the header has {len(header)}")
            vals = [_parse_float(r[j], row, h) * scale for _, j, scale, h in plan]
            if all(math.isnan(v) for v in vals):
                dropped += 1  # a row of another stream (RehabLoop export) or a frame with no marker at all
                continue
            t_vals.append(_parse_float(r[t_col], row, header[t_col]))
            for (col, _, _, _), v in zip(plan, vals):
                col.append(v)
            n_rows += 1
    except csv.Error as exc:
        if "field limit" in str(exc):
            raise ValueError(f"unreadable CSV: a field on line {reader.line_num} is longer than "
                             f"{CSV_FIELD_LIMIT // 1024} KiB; a marker CSV has short numeric cells") from None
        raise ValueError(f"unreadable CSV (line {reader.line_num}): {_short(str(exc), 200)}") from None
    if header is None or n_rows == 0:
        raise ValueError("unreadable CSV: it needs a header row and data rows with marker values")
    t_s = np.frombuffer(t_vals, dtype=float).copy()
    if not np.all(np.isfinite(t_s)):
        raise ValueError("the time column has empty or non-numeric cells")
    if len(t_s) > 1 and not np.all(np.diff(t_s) > 0):
        raise ValueError(f"time stamps in {header[t_col]!r} must increase strictly")
    markers = {
        m: np.column_stack([np.frombuffer(columns[(m, a)], dtype=float) for a in "xyz"]) for m in markers_cols
    }
    notes = []
    t_s, markers, inserted = _regrid(t_s, markers)
    if dropped:
        notes.append(f"{dropped} rows without any marker value were skipped (other streams, or no marker seen)")
    if inserted:
        notes.append(f"{inserted} missing frames of the regular time grid were inserted as gaps")
    rate = 1.0 / float(np.median(np.diff(t_s))) if len(t_s) > 1 else math.nan
    return MarkerTrial(t_s, markers, rate, name, time_base=f"the file's {header[t_col]!r} column", notes=notes)


def _regrid(t: FloatArray, markers: dict[str, FloatArray]) -> tuple[FloatArray, dict[str, FloatArray], int]:
    """Put frames back on their regular grid when some are missing (rows skipped, frames not exported), so that
    a gap is a run of NaN frames and gap lengths count in frames.  Irregular time stamps are left as they are."""
    if len(t) < 3:
        return t, markers, 0
    dt = float(np.median(np.diff(t)))
    k = np.rint((t - t[0]) / dt).astype(np.int64)
    if np.any(np.abs(t - (t[0] + k * dt)) > 0.1 * dt) or len(np.unique(k)) != len(k) or k[-1] + 1 == len(t):
        return t, markers, 0
    n = int(k[-1]) + 1
    if n > 4 * len(t):
        return t, markers, 0
    grid = t[0] + np.arange(n) * dt
    grid[k] = t  # the file's own stamps where it has them
    out = {}
    for m, xyz in markers.items():
        full = np.full((n, 3), np.nan)
        full[k] = xyz
        out[m] = full
    return grid, out, n - len(t)


def _csv_columns(header: list[str]) -> tuple[int, dict[str, dict[str, tuple[int, float]]]]:
    """The time column's index and, per marker with all three axes, each axis's (column index, scale to mm)."""
    lower = [h.lower() for h in header]
    t_col = next((lower.index(c) for c in _TIME_COLUMNS if c in lower), None)
    if t_col is None:
        raise ValueError("the CSV has no time column 't_s'")
    cols: dict[str, dict[str, tuple[int, float]]] = {}
    for j, h in enumerate(header):
        m = _COLUMN.match(h)
        if m and j != t_col:
            scale = _UNIT_TO_MM[(m.group("unit") or "mm").lower()]
            cols.setdefault(m.group("marker"), {})[m.group("axis").lower()] = (j, scale)
    markers_cols = {k: v for k, v in cols.items() if set(v) == {"x", "y", "z"}}
    if not markers_cols:
        raise ValueError("the CSV has no marker columns named <MARKER>_x, <MARKER>_y, <MARKER>_z")
    return t_col, markers_cols


def read_trc_file(source: Source) -> MarkerTrial:
    """An OpenSim TRC (path or bytes), in its own ``Time``."""
    stream, name = _csv_text(source)
    if name == "upload.csv":
        name = "upload.trc"
    with stream:
        try:
            t, markers, rate = read_trc(stream)
        except UnicodeDecodeError:
            raise ValueError("unreadable TRC: not UTF-8 text") from None
    return MarkerTrial(t, markers, rate, name, time_base="the TRC's Time column")


def read_trial(source: Source, filename: str | None = None) -> MarkerTrial:
    """C3D, TRC or CSV, chosen by the file name's extension or, failing that, by the content's signature."""
    fname = (filename or (os.fspath(source) if isinstance(source, (str, os.PathLike)) else "")).lower()
    if fname.endswith(".c3d"):
        return read_c3d(source)
    if fname.endswith(".trc"):
        return read_trc_file(source)
    if fname.endswith((".csv", ".txt", ".tsv")):
        return read_marker_csv(source)
    if isinstance(source, (bytes, bytearray)):
        head = bytes(source[:64])
    elif isinstance(source, str) and not os.path.exists(source):
        return read_marker_csv(source)
    else:
        with open(os.fspath(source), "rb") as fh:
            head = fh.read(64)
    if len(head) > 1 and head[1] == 0x50:
        return read_c3d(source)
    if is_trc(head):
        return read_trc_file(source)
    return read_marker_csv(source)


# ---------------------------------------------------------------------------------------------------------
# analysis
# ---------------------------------------------------------------------------------------------------------
def _gaps(t: FloatArray, xyz: FloatArray, max_gap_s: float) -> dict[str, Any]:
    """Missing frames of one marker: how many, how many the gap filling covers, and the runs left as gaps."""
    bad = ~np.isfinite(xyz).all(axis=1)
    if not bad.any():
        return {"missing": 0, "filled": 0, "unfilled_gaps_s": []}
    d = np.diff(np.concatenate(([0], bad.astype(np.int8), [0])))
    runs = list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))
    rate = 1.0 / float(np.median(np.diff(t)))
    limit = int(round(max_gap_s * rate))
    filled = sum(b - a for a, b in runs if a > 0 and b < len(t) and b - a <= limit)
    left = [(a, b) for a, b in runs if not (a > 0 and b < len(t) and b - a <= limit)]
    return {"missing": int(bad.sum()), "filled": int(filled),
            "unfilled_gaps_s": [[float(t[a]), float(t[b - 1])] for a, b in left[:20]],
            **({"more_gaps": len(left) - 20} if len(left) > 20 else {})}


def _none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _swings(events: GaitEvents, side: str) -> list[dict[str, float]]:
    """Every swing of a side (its TO to the next HS of the same side, before the next TO)."""
    hs, to = list(events.hs(side)), list(events.to(side))
    out = []
    for i, a in enumerate(to):
        nxt = [h for h in hs if h > a]
        if not nxt:
            continue
        b = nxt[0]
        if i + 1 < len(to) and to[i + 1] < b:
            continue
        out.append({"to_s": a, "hs_s": b, "swing_s": b - a})
    return out


def trial_indices(events: GaitEvents, paretic: Literal["left", "right"]) -> dict[str, Any]:
    """NDT eqs. 12-13 from every swing and step of the trial (not only complete cycles): a one-step trial gives
    what it supports, with ``n`` per side stated."""
    non = other_side(paretic)
    sw_p = [s["swing_s"] for s in _swings(events, paretic)]
    sw_n = [s["swing_s"] for s in _swings(events, non)]
    sl_p = [x for x in events.step_length_m(paretic) if math.isfinite(x)]
    sl_n = [x for x in events.step_length_m(non) if math.isfinite(x)]
    mean = lambda v: sum(v) / len(v) if v else math.nan  # noqa: E731
    return {
        "asym_sp_pct": _none(asymmetry_pct(mean(sw_p), mean(sw_n))),
        "asym_sl_pct": _none(asymmetry_pct(mean(sl_p), mean(sl_n))),
        "swing_paretic_s": _none(mean(sw_p)), "swing_non_paretic_s": _none(mean(sw_n)),
        "step_length_paretic_m": _none(mean(sl_p)), "step_length_non_paretic_m": _none(mean(sl_n)),
        "n": {"swings_paretic": len(sw_p), "swings_non_paretic": len(sw_n),
              "steps_paretic": len(sl_p), "steps_non_paretic": len(sl_n)},
    }


def _plot_series(t: FloatArray, markers: Mapping[str, FloatArray], vertical: tuple[float, float, float],
                 names: Sequence[str]) -> dict[str, Any]:
    """Heights (mm above each marker's lowest 5 %) of the heel and toe markers, decimated to PLOT_POINTS."""
    step = max(1, int(math.ceil(len(t) / PLOT_POINTS)))
    up = np.asarray(vertical, dtype=float)
    out: dict[str, Any] = {"t_s": [round(float(x), 5) for x in t[::step]]}
    for n in names:
        h = markers[n] @ up
        ok = np.isfinite(h)
        if not ok.any():
            continue
        h = h - np.percentile(h[ok], 5)
        out[n] = [None if not math.isfinite(x) else round(float(x), 1) for x in h[::step]]
    return out


def analyze_trial(
    trial: MarkerTrial | Source,
    paretic_side: Literal["left", "right"],
    *,
    filename: str | None = None,
    marker_map: Mapping[str, str] | None = None,
    method: Method = "foot_speed",
    max_gap_s: float = MAX_GAP_S,
    cutoff_hz: float = 10.0,
) -> dict[str, Any]:
    """Gait events, per-cycle swing times, step lengths and asymmetry indices (NDT eqs. 12-13), and the summary.

    Returns the ``/gait/analyze`` answer: ``{"events": {...}, "cycles": [...], "summary": {"asym_sp_pct":
    {"mean", "sd", "n"}, "asym_sl_pct": {...}}}`` plus ``paretic_side``, ``axes``, ``rate_hz``, ``n_frames``,
    ``stride_period_s``, ``rejected_cycles`` and (issue 14) ``method``, ``event_details`` (confidence per event),
    ``markers_found``, ``marker_mapping``, ``missing_frames``, ``gap_fill_limit_s``, ``time_base``,
    ``trial_indices`` (every swing and step, with n), ``annotated_events`` and ``annotation_comparison`` (C3D),
    ``trajectories`` (heel/toe heights for the plot) and ``warnings``.
    """
    if paretic_side not in ("left", "right"):
        raise ValueError("paretic_side must be 'left' or 'right'")
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}")
    tr = trial if isinstance(trial, MarkerTrial) else read_trial(trial, filename)
    labels = list(tr.markers)
    mm: MarkerMapping = resolve(labels, marker_map)
    markers = {std: tr.markers[label] for label, std in mm.mapping.items()}
    missing = [m for m in ("LHEE", "RHEE") if m not in markers]
    if missing:
        found = _name_list(labels) or "none"
        raise ValueError(f"missing heel marker(s): {', '.join(missing)} (found: {found}); give a marker_map "
                         f"such as {{\"<lab name>\": \"{missing[0]}\"}}")
    warnings: list[str] = list(tr.notes)
    details: list[EventDetail] = []
    walking_speed: float | None = None
    if method == "foot_speed":
        fs = detect_foot_speed_events(tr.t_s, markers, max_gap_s=max_gap_s, cutoff_hz=cutoff_hz)
        events, details, walking_speed = fs.events, list(fs.details), fs.walking_speed_mm_s
        warnings += fs.warnings
    else:
        events = detect_gait_events(tr.t_s, markers, max_gap_s=max_gap_s, cutoff_hz=cutoff_hz)
    n_events = sum(len(v) for v in events.as_dict().values())
    if n_events == 0:
        raise ValueError("no heel strike or toe-off found: the trial shows no step (is the subject walking?)")
    if len(events.left_hs) + len(events.right_hs) == 0:
        warnings.append("no heel strike found: only toe-offs, so no swing time or step length")
    cycles, rejected = cycles_from_events(events, paretic_side)
    if len(cycles) < 2:
        warnings.append(f"{len(cycles)} complete {paretic_side} gait cycle{'s' if len(cycles) != 1 else ''}: "
                        "per-cycle indices have n < 2 (no SD); trial_indices uses every swing and step")
    gaps = {m: _gaps(tr.t_s, markers[m], max_gap_s) for m in markers}
    for m, g in gaps.items():
        if g["unfilled_gaps_s"] and m[1:] in ("HEE", "TOE", "MT1", "MT2", "MT5"):
            warnings.append(f"{m}: {g['missing'] - g['filled']} frames missing beyond the {max_gap_s:g} s gap-fill "
                            "limit; no event is reported inside those gaps")
    low = [d for d in details if d.confidence < 0.5]
    if low:
        warnings.append(f"{len(low)} of {n_events} events have a low confidence (< 0.5): check them on the plot")
    comparison = (c3d_events.compare(tr.annotated_events, events.as_dict())
                  if any(tr.annotated_events.values()) else None)
    foot = [m for m in ("LHEE", "LTOE", "RHEE", "RTOE", "LMT2", "RMT2", "LMT5", "RMT5") if m in markers]
    return {
        "paretic_side": paretic_side,
        "events": events.as_dict(),
        "cycles": [c.as_dict() for c in cycles],
        "summary": {
            "asym_sp_pct": summarize([c.asym_sp_pct for c in cycles]),
            "asym_sl_pct": summarize([c.asym_sl_pct for c in cycles]),
        },
        "trial_indices": trial_indices(events, paretic_side),
        "method": method,
        "method_description": METHODS[method],
        "event_details": [d.as_dict() for d in details],
        "walking_speed_m_s": None if walking_speed is None else walking_speed / 1000.0,
        "axes": {
            "vertical": list(events.axes.vertical),
            "walking": list(events.axes.walking),
            "mode": events.axes.mode,
            "pelvis_reference": events.axes.pelvis_reference,
        },
        "markers_found": labels[:200],
        "marker_mapping": mm.as_dict(),
        "missing_frames": gaps,
        "gap_fill_limit_s": max_gap_s,
        "time_base": {"t_first_s": float(tr.t_s[0]), "t_last_s": float(tr.t_s[-1]), "source": tr.time_base},
        "annotated_events": tr.annotated_events or None,
        "annotation_comparison": comparison,
        "trajectories": _plot_series(tr.t_s, markers, events.axes.vertical, foot),
        "rate_hz": tr.rate_hz,
        "n_frames": int(len(tr.t_s)),
        "stride_period_s": _none(events.stride_period_s),
        "rejected_cycles": rejected,
        "warnings": warnings,
    }


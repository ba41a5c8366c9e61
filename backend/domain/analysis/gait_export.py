"""The detected events and per-cycle indices written back for other tools: into the C3D (ezc3d) and as CSV.

- **C3D**: an uploaded C3D is copied with the detected events added (``Foot Strike`` / ``Foot Off``, context
  ``Left`` / ``Right``, description ``RehabLoop detected``: the vocabulary of Vicon Nexus, which Visual3D and Mokka
  read too) and the per-cycle indices in a ``REHABLOOP`` parameter group; events already annotated in the file
  stay.  A CSV or TRC upload becomes a new C3D with its markers (mm) under their lab names, its first frame set so
  that C3D time equals the file's own time (when that time is on the frame grid).
- **CSV**: one row per event (``record=event``) and per cycle (``record=cycle``), in the file's own time base.
"""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from typing import Any, Literal, Mapping

import numpy as np

from backend.domain.analysis import c3d_events
from backend.domain.analysis.marker_io import (MAX_GAP_S, MarkerTrial, Method, Source, analyze_trial, open_c3d,
                                               read_trial)

Format = Literal["c3d", "csv"]
CSV_COLUMNS = ("record", "side", "kind", "t_s", "confidence", "marker", "t_end_s", "swing_paretic_s",
               "swing_non_paretic_s", "step_length_paretic_m", "step_length_non_paretic_m", "asym_sp_pct",
               "asym_sl_pct")


def events_csv(result: Mapping[str, Any]) -> str:
    """The CSV export of an :func:`analyze_trial` answer."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    details = {(d["side"], d["kind"], round(d["t_s"], 9)): d for d in result.get("event_details", [])}
    for key, times in result["events"].items():
        side, kind = key.split("_")
        for t in times:
            d = details.get((side, kind, round(t, 9)), {})
            w.writerow(["event", side, kind, f"{t:.6f}", d.get("confidence", ""), d.get("marker", "")]
                       + [""] * 7)
    fmt = lambda x: "" if x is None else f"{x:.6g}"  # noqa: E731
    for c in result["cycles"]:
        w.writerow(["cycle", result["paretic_side"], "paretic_cycle", f"{c['t_start_s']:.6f}", "", "",
                    f"{c['t_end_s']:.6f}"] + [fmt(c[k]) for k in CSV_COLUMNS[7:]])
    return buf.getvalue()


def _new_c3d(trial: MarkerTrial) -> Any:
    import ezc3d

    c3d = ezc3d.c3d()
    names = list(trial.markers)
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(trial.rate_hz)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(names)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, len(names), len(trial.t_s)))
    for i, n in enumerate(names):
        xyz = trial.markers[n]
        bad = np.asarray(~np.isfinite(xyz).all(axis=1))
        pts[:3, i, :] = np.where(bad[:, None], 0.0, xyz).T  # C3D writers store an occlusion as zeros
    c3d["data"]["points"] = pts
    first = trial.t_s[0] * trial.rate_hz
    if first >= 0 and abs(first - round(first)) < 0.01:
        c3d["header"]["points"]["first_frame"] = int(round(first))
    return c3d


def export_trial(source: Source, paretic_side: Literal["left", "right"], fmt: Format, *,
                 filename: str | None = None, marker_map: Mapping[str, str] | None = None,
                 method: Method = "foot_speed", max_gap_s: float = MAX_GAP_S) -> tuple[bytes, str, str]:
    """``(content, media type, file name)`` of the export of one trial (runs in the sandbox worker)."""
    trial = read_trial(source, filename)
    result = analyze_trial(trial, paretic_side, marker_map=marker_map, method=method, max_gap_s=max_gap_s)
    stem = os.path.splitext(os.path.basename(filename or trial.source or "trial"))[0] or "trial"
    if fmt == "csv":
        return events_csv(result).encode(), "text/csv", f"{stem}_events.csv"
    if fmt != "c3d":
        raise ValueError("format must be 'c3d' or 'csv'")
    is_c3d = (filename or "").lower().endswith(".c3d") or trial.time_base.startswith("C3D")
    c3d = open_c3d(source)[0] if is_c3d else _new_c3d(trial)
    c3d_events.add_events(c3d, result["events"])
    c3d_events.add_cycle_parameters(c3d, result["cycles"], paretic_side)
    fd, path = tempfile.mkstemp(suffix=".c3d")
    os.close(fd)
    try:
        c3d.write(path)
        with open(path, "rb") as fh:
            data = fh.read()
    finally:
        os.unlink(path)
    if not math.isfinite(len(data)):
        raise ValueError("the C3D could not be written")
    return data, "application/octet-stream", f"{stem}_rehabloop.c3d"

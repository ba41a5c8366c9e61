"""OpenSim ``.trc`` marker files (Track Row Column, the format of OpenSim's examples and of Motion Analysis Cortex).

Layout (tab separated)::

    PathFileType  4  (X/Y/Z)  walk.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    60.00     60.00       151        41          mm     60.00         1                   151
    Frame#  Time  R.ASIS        L.ASIS  ...
                  X1  Y1  Z1    X2  Y2  Z2 ...
    1       0.500 ...

Times are the file's own ``Time`` column (never re-based to zero); ``Units`` ``m``/``cm``/``mm`` are converted to
mm; an empty cell (or ``nan``) is a gap.  Rows are parsed one at a time into packed columns, as the marker CSV is.
"""

from __future__ import annotations

import io
import math
from array import array
from typing import Iterable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
UNIT_TO_MM = {"mm": 1.0, "m": 1000.0, "cm": 10.0}


def is_trc(head: bytes) -> bool:
    """True when the first bytes look like a TRC header."""
    return head.lstrip(b"\xef\xbb\xbf").lower().startswith(b"pathfiletype")


def _cell(c: str, line: int) -> float:
    c = c.strip()
    if c == "" or c.lower() in ("nan", "na"):
        return math.nan
    try:
        return float(c)
    except ValueError:
        raise ValueError(f"TRC line {line}: {c[:40]!r} is not a number") from None


def read_trc_lines(lines: Iterable[str]) -> tuple[FloatArray, dict[str, FloatArray], float]:
    """``(t_s, markers_mm, rate_hz)`` from the lines of a TRC file.  ValueError with the line for bad content."""
    it = iter(lines)
    try:
        first = next(it)
        keys = next(it).rstrip("\r\n").split("\t")
        vals = next(it).rstrip("\r\n").split("\t")
        names_line = next(it).rstrip("\r\n").split("\t")
        next(it)  # X1 Y1 Z1 ...
    except StopIteration:
        raise ValueError("unreadable TRC: the header needs five lines") from None
    if not first.lower().startswith("pathfiletype"):
        raise ValueError("unreadable TRC: the first line must start with PathFileType")
    header = {k.strip().lower(): v.strip() for k, v in zip(keys, vals)}
    units = header.get("units", "mm").lower()
    if units not in UNIT_TO_MM:
        raise ValueError(f"unknown TRC units {units!r}")
    scale = UNIT_TO_MM[units]
    rate = float(header.get("datarate", "nan") or "nan")
    names: list[str] = []
    for j in range(2, len(names_line), 3):
        n = names_line[j].strip()
        if n:
            names.append(n)
    if not names:
        raise ValueError("unreadable TRC: no marker names on line 4")
    t_vals = array("d")
    cols = [array("d") for _ in range(3 * len(names))]
    for k, line in enumerate(it, start=6):
        cells = line.rstrip("\r\n").split("\t")
        if not any(c.strip() for c in cells):
            continue
        if len(cells) < 2:
            raise ValueError(f"TRC line {k}: no time")
        t_vals.append(_cell(cells[1], k))
        for j, col in enumerate(cols):
            idx = 2 + j
            col.append(_cell(cells[idx], k) * scale if idx < len(cells) else math.nan)
    if len(t_vals) == 0:
        raise ValueError("unreadable TRC: no data rows")
    t = np.frombuffer(t_vals, dtype=float).copy()
    if not np.all(np.isfinite(t)) or (len(t) > 1 and not np.all(np.diff(t) > 0)):
        raise ValueError("TRC times must be numbers that increase strictly")
    markers = {n: np.column_stack([np.frombuffer(cols[3 * i + a], dtype=float) for a in range(3)])
               for i, n in enumerate(names)}
    if not math.isfinite(rate) or rate <= 0:
        rate = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else math.nan
    return t, markers, rate


def read_trc(stream: io.TextIOBase) -> tuple[FloatArray, dict[str, FloatArray], float]:
    """:func:`read_trc_lines` over a text stream."""
    return read_trc_lines(stream)

"""Metabolic-cart import (issue 20, item 5): breath-by-breath exports of COSMED, Cortex and Vyntus carts, aligned
with a session's work rate, and the session's VO2 identification run offline on the upload.

**Reader.** No maintained Python reader of these exports exists on PyPI (``spiro`` draws spirographs; nothing
reads COSMED, MetaSoft or SentrySuite files), so the three table layouts are parsed here, CSV with the standard
``csv`` module (delimiter sniffed among ``,``, ``;`` and tab; a decimal comma accepted) and XLSX with openpyxl:

- **COSMED** Omnia / Quark CPET "Excel" export: the subject block in the first columns, the breath table to the
  right (column J in the vendor's layout); row 1 the parameter names (``t``, ``Rf``, ``VT``, ``VE``, ``VO2``,
  ``VCO2``, ``HR``, ``Load``...), row 2 their units (``hh:mm:ss``, ``mL/min``, ``bpm``, ``W``), data from row 4.
- **Cortex** MetaSoft Studio export: a header block of ``key;value`` lines, then the table: names (``t``,
  ``V'O2``, ``V'CO2``, ``V'E``, ``HF`` or ``HR``, ``WR``), a units row (``hh:mm:ss``, ``l/min``...), ``;``
  separated with decimal commas in German locales.
- **Vyntus** (Vyaire SentrySuite) CPX export: one header row with the units in brackets (``t [s]``,
  ``V'O2 [mL/min]``, ``HR [1/min]``, ``WR [W]``).

These layouts are written from the vendors' manuals as we know them; **the fixture files in the tests are
synthetic** (made from a simulated session in those layouts) and no real cart file has been checked.  The
header row is found by its names (a time and a VO2 column), wherever it is, so a different column order or a
longer subject block does not matter.  VO2 in L/min is converted to mL/min (by its unit, or by its size when the
file gives none).  A bad file is a :class:`CartFileError` naming the file, the row (1-based, as a spreadsheet
shows it) and the field.

**Alignment** (cross-correlation, 1 Hz grids, Pearson correlation at each lag over the overlap, the peak refined
by a parabola through its neighbours).  The lag between the session's work rate and the cart's VO2 is always
reported (``work_rate_vo2_lag_s``: the cart's clock offset plus the VO2 response delay).  The cart clock's
offset against the session, used to put the breaths in session time, comes from the purest pair available:

1. the cart's own work-rate column against the session's work rate (the ergometer load it logged);
2. else the cart's VO2 against the session's own breath-by-breath VO2 (the same breaths, live over the bridge);
3. else the work-rate/VO2 lag minus ``response_lag_s`` (given by the caller; default 0, which folds the response
   delay into the alignment and leaves the identified delay ``k`` too small: said in the answer).

**Identification.** For a ``vo2_identification`` session the aligned breaths are averaged as the run averaged
them (``average_breaths``: 20 s periods from the PRBS phase's start, thesis Fig. 5.2) and fitted as the protocol
fits them: the same samples (``identification_data``), gap filling, and ``identify_arx``, the identification's
public entry point (``backend.domain.design.arx``), with the session's orders and split.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field
from datetime import datetime, time, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from backend.domain.runner.record import RunRecord

MAX_ROWS = 200_000
VENDORS = ("cosmed", "cortex", "vyntus")
_ALIASES: dict[str, tuple[str, ...]] = {
    "t": ("t", "time", "zeit", "tiempo", "temps", "tempo"),
    "vo2": ("vo2", "v'o2", "vo2stpd"),
    "vco2": ("vco2", "v'co2"),
    "ve": ("ve", "v'e", "vebtps"),
    "hr": ("hr", "hf", "fc", "heartrate"),
    "wr": ("load", "wr", "power", "last", "watt", "workload", "workrate", "carico"),
}
_UNIT_IN_NAME = re.compile(r"^(?P<name>.*?)\s*[\[(](?P<unit>[^\])]*)[\])]\s*$")


class CartFileError(ValueError):
    """A cart file that cannot be read: ``file``, ``row`` (1-based, None for the whole file) and ``field``."""

    def __init__(self, file: str, message: str, row: int | None = None, field: str | None = None) -> None:
        where = f"{file}" + (f", row {row}" if row is not None else "") + (f", field {field!r}" if field else "")
        super().__init__(f"{where}: {message}")
        self.file = file
        self.row = row
        self.field = field
        self.reason = message

    def detail(self) -> dict[str, Any]:
        """The 422 answer's item."""
        return {"loc": ["body", "file"], "msg": str(self), "type": "value_error",
                "ctx": {"file": self.file, "row": self.row, "field": self.field}}


@dataclass
class CartData:
    """Breaths of a cart file: times in the cart's clock (s from its first breath's day start), VO2 in mL/min."""

    vendor: str
    filename: str
    t_s: np.ndarray
    vo2_ml_min: np.ndarray
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    header_row: int = 1


def _norm(name: str) -> str:
    return re.sub(r"[\s._\-/]", "", name.strip().lower()).replace("\u2019", "'").replace("`", "'")


def _split_unit(cell: str) -> tuple[str, str]:
    m = _UNIT_IN_NAME.match(cell.strip())
    if m:
        return m.group("name").strip(), m.group("unit").strip()
    return cell.strip(), ""


def _kind(name: str) -> str | None:
    n = _norm(name)
    for kind, aliases in _ALIASES.items():
        if n in aliases or n.replace("'", "") in aliases:
            return kind
    return None


def _cell_text(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, datetime):
        return f"{v.hour:02d}:{v.minute:02d}:{v.second + v.microsecond / 1e6:06.3f}"
    if isinstance(v, time):
        return f"{v.hour:02d}:{v.minute:02d}:{v.second + v.microsecond / 1e6:06.3f}"
    if isinstance(v, timedelta):
        return repr(v.total_seconds())
    return str(v)


def _rows_xlsx(path: str, filename: str) -> list[list[str]]:
    import openpyxl

    try:
        wb = openpyxl.load_workbook(path, read_only=True, data_only=True)
    except Exception as exc:  # noqa: BLE001 - zipfile, XML and openpyxl errors: not a workbook
        raise CartFileError(filename, f"not a readable XLSX workbook ({type(exc).__name__})") from None
    try:
        ws = wb.worksheets[0]
        rows = []
        for i, r in enumerate(ws.iter_rows(values_only=True)):
            if i >= MAX_ROWS:
                raise CartFileError(filename, f"more than {MAX_ROWS} rows")
            rows.append([_cell_text(v) for v in r])
        return rows
    finally:
        wb.close()


def _csv_text(path: str, filename: str) -> str:
    raw = Path(path).read_bytes()
    for enc in ("utf-8-sig", "cp1252"):
        try:
            text = raw.decode(enc)
            break
        except UnicodeDecodeError:
            continue
    else:  # pragma: no cover - cp1252 decodes nearly everything
        raise CartFileError(filename, "not a text file")
    if "\x00" in text[:4096]:
        raise CartFileError(filename, "binary content: not a CSV export (an XLSX must be named .xlsx)")
    return text


def _csv_candidates(text: str) -> list[str]:
    """Delimiters to try, the sniffed one first: with decimal commas (Cortex's German exports) the sniffer alone
    can take the comma for the delimiter."""
    order: list[str] = []
    try:
        order.append(csv.Sniffer().sniff(text[:16384], delimiters=",;\t").delimiter)
    except csv.Error:
        pass
    return order + [d for d in (";", "\t", ",") if d not in order]


def _rows_csv(text: str, delimiter: str, filename: str) -> list[list[str]]:
    rows = []
    for i, r in enumerate(csv.reader(io.StringIO(text), delimiter=delimiter)):
        if i >= MAX_ROWS:
            raise CartFileError(filename, f"more than {MAX_ROWS} rows")
        rows.append(r)
    return rows


def _number(text: str) -> float | None:
    s = text.strip().replace("\u2212", "-")
    if not s or s in ("-", "--", "n/a", "NaN", "nan"):
        return None
    if "," in s and "." not in s:
        s = s.replace(",", ".")
    try:
        v = float(s)
    except ValueError:
        raise ValueError(f"{text[:40]!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{text[:40]!r} is not a finite number")
    return v


def _seconds(text: str, unit: str) -> float | None:
    """A time cell in seconds: ``hh:mm:ss(.s)``, ``mm:ss``, seconds, or an Excel day fraction."""
    s = text.strip()
    if not s:
        return None
    if ":" in s:
        parts = s.replace(",", ".").split(":")
        try:
            nums = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"{text[:40]!r} is not a time") from None
        if len(nums) > 3 or any(x < 0 for x in nums):
            raise ValueError(f"{text[:40]!r} is not a time")
        secs = 0.0
        for x in nums:
            secs = secs * 60.0 + x
        return secs
    v = _number(s)
    if v is None:
        return None
    if unit.lower() in ("hh:mm:ss", "h:mm:ss", "mm:ss", "d") and v < 1.0:  # an Excel time: a fraction of a day
        return v * 86400.0
    if unit.lower() in ("min",):
        return v * 60.0
    return v


def _find_header(rows: list[list[str]], filename: str) -> tuple[int, dict[str, int], dict[str, str]]:
    for i, r in enumerate(rows[:300]):
        kinds: dict[str, int] = {}
        units: dict[str, str] = {}
        for j, cell in enumerate(r):
            name, unit = _split_unit(cell)
            k = _kind(name)
            if k is not None and k not in kinds:
                kinds[k] = j
                units[k] = unit
        if "t" in kinds and "vo2" in kinds:
            return i, kinds, units
    raise CartFileError(filename, "no breath table found: no row names both a time column (t, Time) and a VO2 "
                                  "column (VO2, V'O2)", field="VO2")


def _looks_like_units(row: list[str], cols: dict[str, int]) -> bool:
    cells = [row[j].strip() for j in cols.values() if j < len(row)]
    if not any(cells):
        return False
    t = row[cols["t"]].strip() if cols["t"] < len(row) else ""
    try:
        if t and _seconds(t, "") is not None:
            return False
    except ValueError:
        return True
    return not t


def _vendor(header: list[str], units_row: bool, bracketed: bool) -> str:
    names = {_norm(_split_unit(c)[0]) for c in header}
    if bracketed:
        return "vyntus"
    if "v'o2" in names or "hf" in names:
        return "cortex"
    if {"rf", "vt"} & names or "vo2" in names:
        return "cosmed"
    return "cosmed" if units_row else "vyntus"


def read_cart_file(path: str, filename: str, vendor: str | None = None) -> CartData:
    """The breaths of a cart export (see the module docstring); :class:`CartFileError` when it cannot be read."""
    if vendor is not None and vendor not in VENDORS:
        raise CartFileError(filename, f"unknown vendor {vendor!r} (one of {', '.join(VENDORS)})", field="vendor")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head.startswith(b"PK"):
        rows = _rows_xlsx(path, filename)
        hi, cols, units = _find_header(rows, filename)
    else:
        text = _csv_text(path, filename)
        found_table: tuple[list[list[str]], int, dict[str, int], dict[str, str]] | None = None
        first_error: CartFileError | None = None
        for delimiter in _csv_candidates(text):
            rows = _rows_csv(text, delimiter, filename)
            try:
                found_table = (rows, *_find_header(rows, filename))
                break
            except CartFileError as exc:
                first_error = first_error or exc
        if found_table is None:
            assert first_error is not None
            raise first_error
        rows, hi, cols, units = found_table
    start = hi + 1
    units_row = start < len(rows) and _looks_like_units(rows[start], cols)
    if units_row:
        for k, j in cols.items():
            if not units[k] and j < len(rows[start]):
                units[k] = rows[start][j].strip()
        start += 1
    bracketed = any(_UNIT_IN_NAME.match(c.strip()) for c in rows[hi] if c.strip())
    found = vendor or _vendor(rows[hi], units_row, bracketed)
    names = {k: _split_unit(rows[hi][j])[0] for k, j in cols.items()}
    data: dict[str, list[float]] = {k: [] for k in cols}
    t_list: list[float] = []
    for i in range(start, len(rows)):
        r = rows[i]
        if not any(c.strip() for c in r):
            if t_list:
                break  # the table ended (a summary block may follow)
            continue
        tj = cols["t"]
        cell = r[tj] if tj < len(r) else ""
        try:
            t = _seconds(cell, units.get("t", ""))
        except ValueError as exc:
            if t_list:  # text after the table (COSMED's summary lines): the table ended
                break
            raise CartFileError(filename, str(exc), row=i + 1, field=names["t"]) from None
        if t is None:
            if t_list:
                break
            continue
        if t_list and t < t_list[-1]:
            raise CartFileError(filename, f"time goes back ({cell.strip()} after {t_list[-1]:g} s)", row=i + 1,
                                field=names["t"])
        vals: dict[str, float] = {}
        for k, j in cols.items():
            if k == "t":
                continue
            try:
                v = _number(r[j]) if j < len(r) else None
            except ValueError as exc:
                raise CartFileError(filename, str(exc), row=i + 1, field=names[k]) from None
            vals[k] = v if v is not None else math.nan
        if not math.isfinite(vals["vo2"]):
            raise CartFileError(filename, "no VO2 value", row=i + 1, field=names["vo2"])
        t_list.append(t)
        for k, v in vals.items():
            data[k].append(v)
    if len(t_list) < 10:
        raise CartFileError(filename, f"only {len(t_list)} breaths in the table (at least 10 needed)",
                            row=start + 1)
    out = {k: np.asarray(v, dtype=float) for k, v in data.items()}
    vo2 = out["vo2"]
    vo2_unit = units.get("vo2", "").lower().replace(" ", "")
    if vo2_unit in ("l/min", "lmin", "l/min.stpd") or (not vo2_unit and float(np.nanmedian(vo2)) < 10.0):
        vo2 = vo2 * 1000.0
        units["vo2"] = "mL/min"
    if np.any(vo2 < 0) or np.any(vo2 > 10_000):
        bad = int(np.argmax((vo2 < 0) | (vo2 > 10_000)))
        raise CartFileError(filename, f"VO2 {vo2[bad]:g} mL/min is outside 0-10000", row=start + bad + 1,
                            field=names["vo2"])
    out["vo2"] = vo2
    return CartData(found, filename, np.asarray(t_list), vo2, out, units, hi + 1)


# ---------------------------------------------------------------------------------------------------------
# alignment
# ---------------------------------------------------------------------------------------------------------
def _grid(t: np.ndarray, v: np.ndarray, t0: float, t1: float) -> tuple[float, np.ndarray]:
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    start = math.ceil(t0)
    grid = np.arange(start, math.floor(t1) + 1, 1.0)
    return float(start), np.interp(grid, t, v) if t.size >= 2 else np.full(grid.shape, np.nan)


def xcorr_lag(t_a: np.ndarray, a: np.ndarray, t_b: np.ndarray, b: np.ndarray,
              max_lag_s: int | None = None) -> tuple[float, float]:
    """``(lag_s, r)``: the lag at which ``b(t + lag)`` correlates best with ``a(t)``.  Both on 1 Hz grids; at
    each whole-second lag the Pearson r over the overlap, which must cover half of the shorter signal and 60 s
    (so that a corner of overlap cannot win); every such lag is searched (a cart's clock may be off by hours),
    or those within ``max_lag_s``; the peak refined by a parabola through it and its neighbours.  ValueError
    when no lag overlaps enough."""
    sa, ga = _grid(np.asarray(t_a, float), np.asarray(a, float), float(np.min(t_a)), float(np.max(t_a)))
    sb, gb = _grid(np.asarray(t_b, float), np.asarray(b, float), float(np.min(t_b)), float(np.max(t_b)))
    min_overlap = max(60, min(ga.size, gb.size) // 2)
    off = int(round(sb - sa))  # gb[j] is at time sb + j; ga[i] at sa + i
    lo, hi = off - ga.size + min_overlap, off + gb.size - min_overlap  # lags with that much overlap
    if max_lag_s is not None:
        lo, hi = max(lo, -max_lag_s), min(hi, max_lag_s)
    if hi < lo:
        raise ValueError("the cart file and the session do not overlap in time enough to be aligned (at least "
                         f"{min_overlap} s of both are needed)")
    lags = np.arange(lo, hi + 1)
    r = np.full(lags.shape, np.nan)
    for n, lag in enumerate(lags.tolist()):
        # a at t = sa + i pairs with b at t + lag = sb + j -> j = i + lag - off
        i0 = max(0, off - lag)
        i1 = min(ga.size, gb.size + off - lag)
        x = ga[i0:i1]
        y = gb[i0 + lag - off: i1 + lag - off]
        sx, sy = x.std(), y.std()
        if sx > 0 and sy > 0:
            r[n] = float(np.mean((x - x.mean()) * (y - y.mean())) / (sx * sy))
    if not np.any(np.isfinite(r)):
        raise ValueError("the cart file or the session's signal is constant over the overlap: it cannot be aligned")
    best = int(np.nanargmax(r))
    peak = float(lags[best])
    if 0 < best < len(r) - 1 and np.isfinite(r[best - 1]) and np.isfinite(r[best + 1]):
        den = r[best - 1] - 2 * r[best] + r[best + 1]
        if den < 0:
            peak += float(0.5 * (r[best - 1] - r[best + 1]) / den)
    return peak, float(r[best])


def session_work_rate(record: RunRecord) -> tuple[np.ndarray, np.ndarray, str] | None:
    """``(t, W, name)`` of the session's work rate: the estimate of the walking work rate, else its target."""
    for stream, ch in (("work_rate_estimate", "estimate_w"), ("work_rate_estimate", "corrected_w"),
                       ("commands", "target_work_rate_w"), ("work_rate_estimate", "target_w")):
        st = record.streams.get(stream)
        if st is not None and len(st) and ch in st.names:
            v = st.column(ch)
            if np.isfinite(v).sum() >= 10 and np.nanstd(v) > 0:
                return st.t_s, v, f"{stream}.{ch}"
    return None


def align(record: RunRecord, cart: CartData, response_lag_s: float = 0.0) -> dict[str, Any]:
    """The alignment of the cart's breaths with the session (see the module docstring)."""
    wr = session_work_rate(record)
    if wr is None:
        raise ValueError(f"session {record.session_id} recorded no work rate to align the cart file with")
    t_w, w, wname = wr
    lag_wv, r_wv = xcorr_lag(t_w, w, cart.t_s, cart.vo2_ml_min)
    out: dict[str, Any] = {"work_rate_channel": wname, "work_rate_vo2_lag_s": round(lag_wv, 2),
                           "work_rate_vo2_r": round(r_wv, 4)}
    cart_wr = cart.columns.get("wr")
    breath = record.streams.get("breath")
    if cart_wr is not None and np.isfinite(cart_wr).sum() >= 10 and np.nanstd(cart_wr) > 0:
        offset, r = xcorr_lag(t_w, w, cart.t_s, cart_wr)
        out.update(method="cart work rate against the session's work rate", clock_offset_s=round(offset, 2),
                   r=round(r, 4))
    elif breath is not None and len(breath) >= 10 and "vo2_ml_min" in breath.names:
        offset, r = xcorr_lag(breath.t_s, breath.column("vo2_ml_min"), cart.t_s, cart.vo2_ml_min)
        out.update(method="cart VO2 against the session's own breath-by-breath VO2", clock_offset_s=round(offset, 2),
                   r=round(r, 4))
    else:
        offset = lag_wv - response_lag_s
        out.update(method="work rate against VO2, minus the given response lag", clock_offset_s=round(offset, 2),
                   r=round(r_wv, 4), response_lag_s=response_lag_s)
        if response_lag_s == 0:
            out["note"] = ("the alignment includes the VO2 response delay (no cart work rate, no session VO2): "
                           "give response_lag_s, or the identified delay k comes out too small")
    out["offset_applied_s"] = offset
    return out


# ---------------------------------------------------------------------------------------------------------
# identification on the upload
# ---------------------------------------------------------------------------------------------------------
def identify_offline(record: RunRecord, t_session_s: np.ndarray, vo2_ml_min: np.ndarray) -> dict[str, Any]:
    """The session's VO2 identification on breaths given in session time (see the module docstring): the
    contract's ``{"models", "selected"}`` plus the averages used; ValueError when it cannot be done."""
    from backend.domain.analysis.vo2_averaging import average_breaths
    from backend.domain.design.arx import identify_arx
    from backend.domain.protocols.vo2_identification import PRBS_EVENT, identification_data
    from backend.domain.protocols.vo2_params import TABLE_5_2_ORDERS, Vo2IdentificationParams
    from backend.domain.protocols.vo2_results import fill_gaps, model_row, selected_row

    if record.protocol != "vo2_identification":
        raise ValueError(f"offline identification needs a vo2_identification session (this one is "
                         f"{record.protocol}): the work-rate input is its PRBS")
    p = Vo2IdentificationParams.model_validate(record.params)
    ev = record.events_of(PRBS_EVENT)
    prbs = record.phase("prbs")
    if not ev or prbs is None:
        raise ValueError("the session has no PRBS phase to identify from")
    u = [float(x) for x in ev[0].data["u_w"]]
    T = p.averaging_period_s
    t_end = prbs.t_end_s if prbs.t_end_s is not None else record.end_t_s
    order = np.argsort(t_session_s, kind="stable")
    t, v = np.asarray(t_session_s, float)[order], np.asarray(vo2_ml_min, float)[order]
    te, avg, _ = average_breaths(t, v, period_s=T, t0_s=prbs.t_start_s, t_end_s=t_end,
                                  max_hold_s=p.breath_max_hold_s)
    # a window that closes at the phase's end closed with the session (or in the next phase) in the run: not one
    # of the run's PRBS windows, so not one here either
    rows = [{"k": i + 1, "vo2_ml_min": (float(y) if math.isfinite(y) else None)}
            for i, (y, tk) in enumerate(zip(avg.tolist(), te.tolist())) if i + 1 < len(u) and tk < t_end - 1e-9]
    ks, us, ys, _ = identification_data(rows, u, p.discard_s, T)
    y_filled, missing = fill_gaps(ys)
    if y_filled is None or len(ks) < 20:
        raise ValueError(f"the upload covers too little of the PRBS phase: {len(ks)} periods, {missing} missing "
                         f"(at least 20 needed)")
    ident = identify_arx(us, y_filled, p.orders or list(TABLE_5_2_ORDERS), split=p.split)
    return {"models": [model_row(x) for x in ident.models], "selected": selected_row(ident.best, T),
            "sample_time_s": T, "periods": len(ks), "missing_periods": missing,
            "data": {"k": ks, "u_w": [round(x, 3) for x in us], "y_ml_min": [round(y, 2) for y in y_filled]}}


def import_cart(path: str, filename: str, record: RunRecord, vendor: str | None = None,
                response_lag_s: float = 0.0) -> dict[str, Any]:
    """The sandbox job of ``POST /sessions/{id}/import/cart``: read, align, identify (when the session is a VO2
    identification).  :class:`CartFileError` (a ValueError) for a bad file."""
    cart = read_cart_file(path, filename, vendor)
    alignment = align(record, cart, response_lag_s)
    t_session = cart.t_s - alignment["offset_applied_s"]
    out: dict[str, Any] = {
        "file": filename, "vendor": cart.vendor, "breaths": int(cart.t_s.size),
        "columns": {k: cart.units.get(k, "") for k in cart.columns},
        "cart_time_s": [round(float(cart.t_s[0]), 3), round(float(cart.t_s[-1]), 3)],
        "alignment": {k: v for k, v in alignment.items() if k != "offset_applied_s"},
        "session_time_s": [round(float(t_session[0]), 3), round(float(t_session[-1]), 3)],
    }
    if record.protocol == "vo2_identification":
        try:
            out["identification"] = identify_offline(record, t_session, cart.vo2_ml_min)
        except ValueError as exc:
            out["identification_error"] = str(exc)
    return out


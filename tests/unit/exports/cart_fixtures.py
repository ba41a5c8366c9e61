"""Synthetic metabolic-cart exports in the vendors' documented layouts (issue 20, item 5).

**These files are synthetic**: made here from breath times and values (a simulated session's breaths, or the
small synthetic response of :func:`synthetic_breaths`), laid out as the COSMED Omnia/Quark, Cortex MetaSoft and
Vyntus SentrySuite exports are described in ``backend/services/exports/cart_import.py``.  No real cart file was
available to check them against.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np


def _hms(t: float, decimals: int = 0) -> str:
    t = round(t, decimals)
    h, rem = divmod(t, 3600.0)
    m, s = divmod(rem, 60.0)
    sec = f"{s:0{3 + decimals if decimals else 2}.{decimals}f}" if decimals else f"{int(round(s)):02d}"
    return f"{int(h):02d}:{int(m):02d}:{sec}"


def synthetic_breaths(n: int = 120, seed: int = 0) -> dict[str, np.ndarray]:
    """Breaths every 3-4.5 s with VO2 a first-order response (tau 60 s) to work-rate steps of 30/60 W."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(3.0, 4.5, n))
    wr = np.where((t // 120) % 2 == 0, 30.0, 60.0)
    vo2 = np.empty(n)
    y = 300.0 + 10.0 * wr[0]
    for i in range(n):
        dt = t[i] - (t[i - 1] if i else 0.0)
        y += (300.0 + 10.0 * wr[i] - y) * (1 - math.exp(-dt / 60.0))
        vo2[i] = y + rng.normal(0, 15)
    hr = 80 + 0.5 * wr + rng.normal(0, 2, n)
    return {"t_s": t, "vo2_ml_min": vo2, "hr_bpm": hr, "wr_w": wr}


def write_cosmed_xlsx(path: Path, t_s: Sequence[float], vo2_ml_min: Sequence[float],
                      hr_bpm: Sequence[float] | None = None, wr_w: Sequence[float] | None = None) -> Path:
    """COSMED Omnia/Quark "Excel" export: subject block in A-B, breath table from column J (names row 1, units
    row 2, a blank row 3, data from row 4), time as hh:mm:ss text."""
    import openpyxl

    wb = openpyxl.Workbook()
    ws = wb.active
    info = [("ID", "P001"), ("Last Name", ""), ("First Name", ""), ("Gender", ""), ("Age", ""),
            ("Test Date", ""), ("Test Type", "CPET")]
    for i, (k, v) in enumerate(info, start=1):
        ws.cell(row=i, column=1, value=k)
        ws.cell(row=i, column=2, value=v)
    names = ["t", "Rf", "VT", "VE", "VO2", "VCO2", "HR", "Load", "Phase", "Marker"]
    units = ["hh:mm:ss", "b/min", "L", "L/min", "mL/min", "mL/min", "bpm", "W", "", ""]
    for j, (n, u) in enumerate(zip(names, units)):
        ws.cell(row=1, column=10 + j, value=n)
        ws.cell(row=2, column=10 + j, value=u)
    for i, t in enumerate(t_s):
        vo2 = float(vo2_ml_min[i])
        row = [_hms(float(t)), 18.0, 1.2, 21.0, round(vo2, 1), round(0.9 * vo2, 1),
               round(float(hr_bpm[i])) if hr_bpm is not None else None,
               round(float(wr_w[i])) if wr_w is not None else None, "EXERCISE", None]
        for j, v in enumerate(row):
            ws.cell(row=4 + i, column=10 + j, value=v)
    wb.save(path)
    return path


def write_cortex_csv(path: Path, t_s: Sequence[float], vo2_ml_min: Sequence[float],
                     hr_bpm: Sequence[float] | None = None) -> Path:
    """Cortex MetaSoft Studio export: a ``key;value`` header block, names, a units row, ``;`` separated with
    decimal commas; VO2 in l/min."""
    lines = ["Patient;P001", "Test;Spiroergometrie", "Gerät;METALYZER 3B", ""]
    lines.append(";".join(["t", "Phase", "V'O2", "V'CO2", "V'E", "RER", "HF"]))
    lines.append(";".join(["hh:mm:ss", "", "l/min", "l/min", "l/min", "", "1/min"]))
    for i, t in enumerate(t_s):
        vo2 = float(vo2_ml_min[i]) / 1000.0
        hr = f"{float(hr_bpm[i]):.0f}" if hr_bpm is not None else ""
        cells = [_hms(float(t), 1).replace(".", ","), "Belastung", f"{vo2:.4f}".replace(".", ","),
                 f"{0.9 * vo2:.4f}".replace(".", ","), "21,0", "0,90", hr]
        lines.append(";".join(cells))
    path.write_text("\n".join(lines) + "\n", encoding="cp1252")
    return path


def write_vyntus_csv(path: Path, t_s: Sequence[float], vo2_ml_min: Sequence[float],
                     wr_w: Sequence[float] | None = None) -> Path:
    """Vyntus SentrySuite CPX export: one header row with bracketed units, tab separated, time in s."""
    head = ["t [s]", "V'O2 [mL/min]", "V'CO2 [mL/min]", "V'E [L/min]", "HR [1/min]", "WR [W]"]
    lines = ["\t".join(head)]
    for i, t in enumerate(t_s):
        vo2 = float(vo2_ml_min[i])
        wr = f"{float(wr_w[i]):.0f}" if wr_w is not None else ""
        lines.append("\t".join([f"{float(t):.2f}", f"{vo2:.1f}", f"{0.9 * vo2:.1f}", "21.0", "", wr]))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path

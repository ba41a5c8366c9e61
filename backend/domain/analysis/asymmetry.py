"""Swing times, step lengths and the NDT paper's asymmetry indices (eqs. 12-13), per cycle and per phase; Table II.

NDT paper section V (Wang, Lin, Yu), after Chen et al. (2005):

- swing phase of a leg: from its toe off to its heel strike;
- step length: the distance between the heels when the fore heel strikes (along the direction of progression,
  see :mod:`backend.domain.analysis.gait_events`);
- eq. 12: ``Asym_SP = (SP_paretic - SP_non_paretic) / SP_paretic * 100 %``;
- eq. 13: ``Asym_SL = (SL_paretic - SL_non_paretic) / SL_paretic * 100 %``.

A *cycle* here is the paretic gait cycle: from a paretic heel strike to the next one.  Inside it the normal
sequence is ``HS_p -> TO_np -> HS_np -> TO_p -> HS_p'``; the non-paretic swing is ``TO_np -> HS_np``, the paretic
swing ``TO_p -> HS_p'``, the non-paretic step is measured at ``HS_np`` and the paretic step at ``HS_p'``.  A
cycle whose events are missing or out of order (a gap, a stumble) is rejected, never guessed.

Table II ("average and standard deviation", "values in bold indicate improvement"): a phase is marked improved
when the absolute value of its mean is smaller than that of the first A phase of the same guide; the
``Mean(.)`` row is the average of the subjects' *absolute* means ("we calculate the average absolute values")
with, as SD, the average of the subjects' SDs.  That rule reproduces 11 of the 12 printed means of the Mean row
and 7 of its 12 SDs; the printed exceptions (Asym_SL B_th mean 20, Asym_SP A_th/A_mot SDs 8 and 9, Asym_SL
B_mot/A'_mot SDs 11 and 10) cannot be reproduced from the per-subject rows by any one rule and are taken to be
misprints (tests/unit/analysis/test_asymmetry.py checks the rule against every reproducible entry).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import asdict, dataclass
from typing import Iterable, Literal, Mapping, Sequence

from backend.domain.analysis.gait_events import GaitEvents

Side = Literal["left", "right"]
PHASES = ("A1", "B", "A2")
INDICES = ("asym_sp_pct", "asym_sl_pct")


def other_side(side: Side) -> Side:
    return "right" if side == "left" else "left"


def asymmetry_pct(paretic: float, non_paretic: float) -> float:
    """NDT eqs. 12-13: ``(paretic - non_paretic) / paretic * 100``.  NaN when ``paretic`` is 0 or not finite."""
    if not (math.isfinite(paretic) and math.isfinite(non_paretic)) or paretic == 0.0:
        return math.nan
    return (paretic - non_paretic) / paretic * 100.0


@dataclass(frozen=True)
class GaitCycle:
    """One paretic gait cycle with its swing times (s), step lengths (m) and indices (%)."""

    index: int
    t_start_s: float
    t_end_s: float
    swing_paretic_s: float
    swing_non_paretic_s: float
    step_length_paretic_m: float
    step_length_non_paretic_m: float
    asym_sp_pct: float
    asym_sl_pct: float

    def as_dict(self) -> dict[str, float | int | None]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def _between(times: Sequence[float], lo: float, hi: float) -> list[float]:
    i = bisect_right(times, lo)
    out = []
    while i < len(times) and times[i] < hi:
        out.append(times[i])
        i += 1
    return out


def cycles_from_events(
    events: GaitEvents, paretic_side: Side, *, max_stride_ratio: float = 1.6
) -> tuple[list[GaitCycle], int]:
    """Paretic gait cycles from detected events; returns ``(cycles, n_rejected)``.

    A pair of consecutive paretic heel strikes more than ``max_stride_ratio`` times the median stride apart
    (a missed heel strike, a gap) is not a cycle.
    """
    p, n = paretic_side, other_side(paretic_side)
    hs_p, hs_n = list(events.hs(p)), list(events.hs(n))
    to_p, to_n = list(events.to(p)), list(events.to(n))
    sl_p = dict(zip(events.hs(p), events.step_length_m(p)))
    sl_n = dict(zip(events.hs(n), events.step_length_m(n)))
    if len(hs_p) < 2:
        return [], 0
    strides = [b - a for a, b in zip(hs_p, hs_p[1:])]
    median = sorted(strides)[len(strides) // 2]
    cycles: list[GaitCycle] = []
    rejected = 0
    for a, b in zip(hs_p, hs_p[1:]):
        if b - a > max_stride_ratio * median or b - a < median / max_stride_ratio:
            rejected += 1
            continue
        ton = _between(to_n, a, b)
        hsn = _between(hs_n, a, b)
        top = _between(to_p, a, b)
        if len(ton) != 1 or len(hsn) != 1 or len(top) != 1 or not (ton[0] < hsn[0] < top[0]):
            rejected += 1
            continue
        sp_n, sp_p = hsn[0] - ton[0], b - top[0]
        l_p, l_n = sl_p.get(b, math.nan), sl_n.get(hsn[0], math.nan)
        cycles.append(
            GaitCycle(
                index=len(cycles),
                t_start_s=a,
                t_end_s=b,
                swing_paretic_s=sp_p,
                swing_non_paretic_s=sp_n,
                step_length_paretic_m=l_p,
                step_length_non_paretic_m=l_n,
                asym_sp_pct=asymmetry_pct(sp_p, sp_n),
                asym_sl_pct=asymmetry_pct(l_p, l_n),
            )
        )
    return cycles, rejected


def summarize(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """``{"mean", "sd", "n"}`` of the finite values (sample SD, ``ddof=1``); ``None`` where undefined."""
    v = [float(x) for x in values if x is not None and math.isfinite(x)]
    n = len(v)
    if n == 0:
        return {"mean": None, "sd": None, "n": 0}
    mean = sum(v) / n
    sd = math.sqrt(sum((x - mean) ** 2 for x in v) / (n - 1)) if n > 1 else None
    return {"mean": mean, "sd": sd, "n": n}


def phase_summaries(
    cycles_by_phase: Mapping[str, Sequence[GaitCycle]],
) -> dict[str, dict[str, dict[str, float | int | None]]]:
    """Per phase, both indices summarised: ``{"A1": {"asym_sp_pct": {...}, "asym_sl_pct": {...}}, ...}``
    (the ``phases`` object of the ``aba_gait`` results contract)."""
    return {
        phase: {
            "asym_sp_pct": summarize(c.asym_sp_pct for c in cycles),
            "asym_sl_pct": summarize(c.asym_sl_pct for c in cycles),
        }
        for phase, cycles in cycles_by_phase.items()
    }


def phase_of(t_s: float, boundaries: Mapping[str, tuple[float, float]]) -> str | None:
    """The phase whose ``[start, end)`` holds ``t_s`` (a cycle belongs to the phase of its end heel strike)."""
    for name, (a, b) in boundaries.items():
        if a <= t_s < b:
            return name
    return None


def split_by_phase(
    cycles: Sequence[GaitCycle], boundaries: Mapping[str, tuple[float, float]]
) -> dict[str, list[GaitCycle]]:
    """Cycles grouped by phase: a cycle belongs to a phase ``[start, end]`` when it starts and ends inside it; a
    cycle that straddles a phase change is dropped (it belongs to neither)."""
    out: dict[str, list[GaitCycle]] = {k: [] for k in boundaries}
    for c in cycles:
        for name, (a, b) in boundaries.items():
            if a <= c.t_start_s and c.t_end_s <= b:
                out[name].append(c)
                break
    return out


# ---------------------------------------------------------------------------------------------------------
# Table II
# ---------------------------------------------------------------------------------------------------------
Summary = Mapping[str, float | int | None]
#: subject -> guide ("therapist"/"trainer") -> phase ("A1"/"B"/"A2") -> index -> {"mean","sd","n"}
TableInput = Mapping[str, Mapping[str, Mapping[str, Mapping[str, Summary]]]]


def _improved(value: float | None, baseline: float | None) -> bool:
    return value is not None and baseline is not None and abs(value) < abs(baseline)


def table_ii(results: TableInput) -> dict[str, object]:
    """NDT Table II from per-subject phase summaries, with the improvement marks and the ``Mean(.)`` row.

    Output: ``{index: {"rows": [{"subject", guide: {phase: {"mean", "sd", "n", "improved"}}}], "mean_row": {...}}}``
    for both indices; ``improved`` is the bold mark (never set on the A1 baseline itself).
    """
    out: dict[str, object] = {}
    guides = sorted({g for s in results.values() for g in s}, key=lambda g: (g != "therapist", g))
    for index in INDICES:
        rows = []
        for subject, by_guide in results.items():
            row: dict[str, object] = {"subject": subject}
            for guide in guides:
                phases = by_guide.get(guide, {})
                base = phases.get("A1", {}).get(index, {}).get("mean")
                cells = {}
                for ph in PHASES:
                    s = phases.get(ph, {}).get(index, {"mean": None, "sd": None, "n": 0})
                    cells[ph] = {
                        "mean": s.get("mean"),
                        "sd": s.get("sd"),
                        "n": s.get("n", 0),
                        "improved": ph != "A1" and _improved(s.get("mean"), base),
                    }
                row[guide] = cells
            rows.append(row)
        mean_row: dict[str, object] = {"subject": "Mean"}
        for guide in guides:
            cells = {}
            for ph in PHASES:
                means = [r[guide][ph]["mean"] for r in rows if r[guide][ph]["mean"] is not None]  # type: ignore[index]
                sds = [r[guide][ph]["sd"] for r in rows if r[guide][ph]["sd"] is not None]  # type: ignore[index]
                cells[ph] = {
                    "mean": sum(abs(m) for m in means) / len(means) if means else None,
                    "sd": sum(sds) / len(sds) if sds else None,
                    "n": len(means),
                }
            base = cells["A1"]["mean"]
            for ph in PHASES:
                cells[ph]["improved"] = ph != "A1" and _improved(cells[ph]["mean"], base)
            mean_row[guide] = cells
        out[index] = {"rows": rows, "mean_row": mean_row}
    return out


def format_table_ii(table: Mapping[str, object]) -> str:
    """Plain-text (Markdown) rendering of :func:`table_ii`, improved cells in ``**bold**`` as in the paper."""
    titles = {"asym_sp_pct": "Asymmetry of the swing phases Asym_SP (%)",
              "asym_sl_pct": "Asymmetry of the step lengths Asym_SL (%)"}
    lines: list[str] = []
    for index, block in table.items():
        rows = list(block["rows"]) + [block["mean_row"]]  # type: ignore[index]
        guides = [k for k in rows[0] if k != "subject"]
        lines.append(f"{titles.get(index, index)}")
        head = ["Subject"] + [f"{ph}_{g[:3]}" for g in guides for ph in PHASES]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for r in rows:
            cells = [str(r["subject"])]
            for g in guides:
                for ph in PHASES:
                    c = r[g][ph]
                    if c["mean"] is None:
                        cells.append("-")
                        continue
                    txt = f"{c['mean']:.0f}" + (f" ({c['sd']:.0f})" if c["sd"] is not None else "")
                    cells.append(f"**{txt}**" if c["improved"] else txt)
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)

"""NDT eqs. 12-13, paretic cycles from events, phase summaries, and Table II (published values)."""

from __future__ import annotations

import math

import pytest

from backend.domain.analysis.asymmetry import (
    asymmetry_pct,
    cycles_from_events,
    format_table_ii,
    split_by_phase,
    summarize,
    table_ii,
)
from backend.domain.analysis.gait_events import GaitAxes, GaitEvents

AXES = GaitAxes((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), "treadmill", "SACR")


def test_eq12_eq13_hand_computed() -> None:
    assert asymmetry_pct(0.60, 0.40) == pytest.approx(100 * 0.2 / 0.6)  # 33.33 %
    assert asymmetry_pct(0.40, 0.50) == pytest.approx(-25.0)
    assert math.isnan(asymmetry_pct(0.0, 0.4))


def _events() -> GaitEvents:
    # left paretic; two and a half cycles by hand: HS_p 0, 1.5, 3.0; TO_np 0.2, 1.7; HS_np 0.6, 2.1;
    # TO_p 0.8, 2.3; left step lengths at 1.5 and 3.0; right at 0.6 and 2.1
    return GaitEvents(
        left_hs=(0.0, 1.5, 3.0), right_hs=(0.6, 2.1), left_to=(0.8, 2.3), right_to=(0.2, 1.7, 3.2),
        left_step_length_m=(0.30, 0.25, 0.28), right_step_length_m=(0.35, 0.30),
        axes=AXES, stride_period_s=1.5,
    )


def test_cycles_from_hand_built_events() -> None:
    cycles, rejected = cycles_from_events(_events(), "left")
    assert rejected == 0 and len(cycles) == 2
    c = cycles[0]
    assert c.swing_non_paretic_s == pytest.approx(0.4)  # 0.6 - 0.2
    assert c.swing_paretic_s == pytest.approx(0.7)  # 1.5 - 0.8
    assert c.asym_sp_pct == pytest.approx(100 * (0.7 - 0.4) / 0.7)
    assert c.step_length_paretic_m == 0.25 and c.step_length_non_paretic_m == 0.35
    assert c.asym_sl_pct == pytest.approx(100 * (0.25 - 0.35) / 0.25)  # -40 %
    assert cycles[1].asym_sl_pct == pytest.approx(100 * (0.28 - 0.30) / 0.28)
    # the same events read with the right side paretic: cycles from right HS 0.6 -> 2.1
    rc, _ = cycles_from_events(_events(), "right")
    assert len(rc) == 1
    assert rc[0].swing_paretic_s == pytest.approx(2.1 - 1.7) and rc[0].swing_non_paretic_s == pytest.approx(1.5 - 0.8)


def test_out_of_order_cycle_is_rejected() -> None:
    ev = _events()
    bad = GaitEvents(ev.left_hs, ev.right_hs, ev.left_to, (0.2, 3.2), ev.left_step_length_m,
                     ev.right_step_length_m, AXES, 1.5)  # TO_np of the second cycle missing
    cycles, rejected = cycles_from_events(bad, "left")
    assert len(cycles) == 1 and rejected == 1


def test_summarize_sample_sd() -> None:
    s = summarize([1.0, 2.0, 3.0, 4.0, float("nan")])
    assert s["n"] == 4 and s["mean"] == 2.5
    assert s["sd"] == pytest.approx(math.sqrt(5.0 / 3.0))  # ddof=1: sum of squares 5 over 3
    assert summarize([]) == {"mean": None, "sd": None, "n": 0}


def test_split_by_phase_drops_straddling_cycles() -> None:
    cycles, _ = cycles_from_events(_events(), "left")
    by = split_by_phase(cycles, {"A1": (0.0, 1.5), "B": (1.5, 10.0)})
    assert [len(by["A1"]), len(by["B"])] == [1, 1]
    by = split_by_phase(cycles, {"A1": (0.0, 1.0), "B": (1.0, 10.0)})  # the first cycle straddles 1.0
    assert [len(by["A1"]), len(by["B"])] == [0, 1]


# NDT Table II, per subject: (mean, sd) for A, B, A' of the therapist and of the trainer
TABLE_II = {
    "asym_sp_pct": {
        "Patient I": [(41, 6), (26, 14), (30, 8), (40, 6), (22, 12), (21, 11)],
        "Patient II": [(6, 29), (0, 25), (13, 30), (11, 28), (-2, 27), (3, 18)],
    },
    "asym_sl_pct": {
        "Patient I": [(-25, 15), (-13, 15), (-8, 11), (-14, 12), (-2, 11), (-4, 13)],
        "Patient II": [(-11, 10), (-16, 12), (-8, 11), (-14, 12), (-8, 14), (-1, 11)],
    },
}
#: which cells are bold in the paper (B, A' of therapist; B, A' of trainer) per row, Mean row last
BOLD = {
    "asym_sp_pct": [(True, True, True, True), (True, False, True, True), (True, True, True, True)],
    "asym_sl_pct": [(True, True, True, True), (False, True, True, True), (False, True, True, True)],
}
PRINTED_MEAN_ROW = {
    "asym_sp_pct": [(24, 8), (13, 20), (22, 19), (26, 9), (12, 20), (12, 15)],
    "asym_sl_pct": [(18, 12), (20, 14), (8, 11), (14, 12), (5, 11), (3, 10)],
}
#: Mean-row entries that no rule reproduces from the per-subject rows (see asymmetry.py): (index, column, field)
MISPRINTS = {("asym_sl_pct", 1, "mean"), ("asym_sp_pct", 0, "sd"), ("asym_sp_pct", 3, "sd"),
             ("asym_sl_pct", 4, "sd"), ("asym_sl_pct", 5, "sd")}


def _input() -> dict:
    out: dict = {}
    for index, rows in TABLE_II.items():
        for subject, cells in rows.items():
            for g, guide in enumerate(("therapist", "trainer")):
                for p, phase in enumerate(("A1", "B", "A2")):
                    m, sd = cells[3 * g + p]
                    out.setdefault(subject, {}).setdefault(guide, {}).setdefault(phase, {})[index] = {
                        "mean": float(m), "sd": float(sd), "n": 50}
    return out


def test_table_ii_improvement_marks_match_the_paper() -> None:
    """Every bold mark of Table II follows from |mean| < |mean of A| - except the Asym_SL Mean-row B_th cell,
    whose printed mean (20) is itself a misprint: from the rows it is (13 + 16) / 2 = 14.5 < 18, improved."""
    t = table_ii(_input())
    for index in ("asym_sp_pct", "asym_sl_pct"):
        rows = t[index]["rows"] + [t[index]["mean_row"]]
        for row, bold in zip(rows, BOLD[index]):
            got = (row["therapist"]["B"]["improved"], row["therapist"]["A2"]["improved"],
                   row["trainer"]["B"]["improved"], row["trainer"]["A2"]["improved"])
            expected = bold
            if index == "asym_sl_pct" and row["subject"] == "Mean":
                expected = (True,) + bold[1:]  # computed 14.5 vs the printed (misprinted) 20
            assert got == expected, (index, row["subject"])
            assert not row["therapist"]["A1"]["improved"]
    # the rule applied to the printed Mean row reproduces the printed marks there too, 20 included
    for index, printed in PRINTED_MEAN_ROW.items():
        means = [m for m, _ in printed]
        marks = (abs(means[1]) < abs(means[0]), abs(means[2]) < abs(means[0]),
                 abs(means[4]) < abs(means[3]), abs(means[5]) < abs(means[3]))
        assert marks == BOLD[index][2]


def test_table_ii_mean_row_reproduces_the_printed_values() -> None:
    t = table_ii(_input())
    reproduced = 0
    for index in ("asym_sp_pct", "asym_sl_pct"):
        mr = t[index]["mean_row"]
        cells = [mr[g][p] for g in ("therapist", "trainer") for p in ("A1", "B", "A2")]
        for col, (cell, (pm, psd)) in enumerate(zip(cells, PRINTED_MEAN_ROW[index])):
            for field, printed in (("mean", pm), ("sd", psd)):
                ok = abs(cell[field] - printed) <= 0.5 + 1e-9  # the paper rounds to integers
                if (index, col, field) in MISPRINTS:
                    assert not ok, (index, col, field)
                else:
                    assert ok, (index, col, field, cell[field], printed)
                    reproduced += 1
    assert reproduced == 24 - len(MISPRINTS)


def test_format_table_ii_bolds_improvements() -> None:
    text = format_table_ii(table_ii(_input()))
    assert "**26 (14)**" in text and "| 41 (6) |" in text.replace("| Patient I | 41 (6)", "| 41 (6)")

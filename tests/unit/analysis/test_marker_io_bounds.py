"""marker_io on hostile CSVs (issue 11, finding 7): a field over the csv module's 128 KiB limit is a ValueError with
a reason (it was an uncaught ``csv.Error``, a 500), and error messages stay short whatever the header holds."""

from __future__ import annotations

from pathlib import Path

import pytest

from backend.domain.analysis.marker_io import CSV_FIELD_LIMIT, analyze_trial, read_marker_csv, read_trial

DATA = Path(__file__).resolve().parent / "data"


def test_field_over_the_csv_limit_is_a_value_error(tmp_path: Path) -> None:
    assert CSV_FIELD_LIMIT == 128 * 1024
    p = tmp_path / "long.csv"
    p.write_text("t_s,LHEE_x,LHEE_y,LHEE_z\n0.0,1,2,3\n0.01,1,2," + "7" * (CSV_FIELD_LIMIT + 1) + "\n")
    with pytest.raises(ValueError, match=r"field on line 3 is longer than 128 KiB"):
        read_marker_csv(p)


def test_missing_marker_list_is_bounded() -> None:
    names = [f"MARKER{i:04d}" + "Q" * 500 for i in range(1000)]
    header = "t_s," + ",".join(f"{n}_{a}" for n in names for a in "xyz")
    text = header + "\n" + ",".join(["0"] * (1 + 3 * len(names))) + "\n"
    with pytest.raises(ValueError) as info:
        analyze_trial(text.encode(), "left", filename="x.csv")
    msg = str(info.value)
    assert msg.startswith("missing heel marker(s): LHEE, RHEE (found: MARKER0000")
    assert "and 980 more)" in msg and "marker_map" in msg and len(msg) < 1200


def test_a_path_with_an_unknown_extension_is_sniffed(tmp_path: Path) -> None:
    p = tmp_path / "upload"
    p.write_bytes((DATA / "gaitkit_parkinson_markers.csv").read_bytes())
    trial = read_trial(p, "trial.unknown")
    assert len(trial.t_s) == 671 and {"LHEE", "RHEE"} <= set(trial.markers)
    bad = tmp_path / "trial.c3d"
    bad.write_bytes(b"not a c3d" * 100)
    with pytest.raises(ValueError, match="not a C3D file"):
        read_trial(bad, "trial.c3d")  # refused before ezc3d sees it

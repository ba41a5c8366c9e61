"""Marker names of any lab -> standard names; the user's mapping; the RehabLoop export's column names."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.analysis.marker_io import analyze_trial, read_marker_csv
from backend.domain.analysis.marker_mapping import resolve, standard_name
from tests.unit.analysis.ndt_synthetic_gait import walker_trial


@pytest.mark.parametrize("label, std", [
    ("LHEE", "LHEE"), ("Patient:RTOE", "RTOE"), ("mocap.LHEE", "LHEE"),  # Plug-in Gait / CGM, RehabLoop
    ("LSMH", "LMT2"), ("RVMH", "RMT5"), ("LFMH", "LMT1"),  # CGM2 foot
    ("L_FCC", "LHEE"), ("R_FM2", "RMT2"), ("L_FM5", "LMT5"), ("L_IAS", "LASI"), ("R_IPS", "RPSI"),  # IOR / CAST
    ("LCA", "LHEE"), ("RSM", "RMT2"), ("LVM", "LMT5"), ("L_Heel", "LHEE"), ("R_Toe", "RTOE"),  # Qualisys
    ("L.Heel", "LHEE"), ("L.Toe", "LTOE"), ("L.5thMet", "LMT5"), ("R.ASIS", "RASI"), ("L.PSIS", "LPSI"),  # Coda
    ("R.Toe.Tip", "RTOE"), ("V.Sacral", "SACR"), ("RCAL", "RHEE"), ("LMT5", "LMT5"),  # OpenSim
    ("Left Heel", "LHEE"), ("heel_right", "RHEE"), ("LeftHeel", "LHEE"),
    ("LKNE", None), ("LANK", None), ("R.Midfoot.Lat", None), ("CLAV", None),
])
def test_conventions(label: str, std: str | None) -> None:
    assert standard_name(label) == std


def test_a_standard_spelling_wins_and_the_other_is_reported() -> None:
    mm = resolve(["L.Heel", "LHEE", "RHEE", "CLAV"])
    assert mm.mapping == {"LHEE": "LHEE", "RHEE": "RHEE"}
    assert mm.unmapped == ["CLAV"] and "L.Heel" in mm.conflicts[0]


def test_user_mapping_wins_and_is_checked() -> None:
    mm = resolve(["HeelMarkerA", "HeelMarkerB", "LTOE"], {"heelmarkera": "LHEE", "HeelMarkerB": "rhee"})
    assert mm.mapping == {"HeelMarkerA": "LHEE", "HeelMarkerB": "RHEE", "LTOE": "LTOE"}
    assert mm.user_mapped == ["HeelMarkerA", "HeelMarkerB"]
    with pytest.raises(ValueError, match="no marker 'X1'.*found: HeelMarkerA"):
        resolve(["HeelMarkerA"], {"X1": "LHEE"})
    with pytest.raises(ValueError, match="not a standard name"):
        resolve(["HeelMarkerA"], {"HeelMarkerA": "HEEL"})
    with pytest.raises(ValueError, match="given to both"):
        resolve(["A", "B"], {"A": "LHEE", "B": "LHEE"})


def _csv(t: np.ndarray, markers: dict[str, np.ndarray], col: str = "{m}_{a}") -> str:
    names = sorted(markers)
    lines = ["t_s," + ",".join(col.format(m=m, a=a) for m in names for a in "xyz")]
    for i, ti in enumerate(t):
        lines.append(",".join([f"{ti:.4f}"] + [f"{v:.3f}" for m in names for v in markers[m][i]]))
    return "\n".join(lines) + "\n"


def test_codamotion_names_are_analysed_and_the_mapping_is_reported() -> None:
    t, markers, _, _, _ = walker_trial(seed=2, duration_s=8.0)
    coda = {"LHEE": "L.Heel", "RHEE": "R.Heel", "LTOE": "L.Toe", "RTOE": "R.Toe", "LASI": "L.ASIS",
            "RASI": "R.ASIS", "LPSI": "L.PSIS", "RPSI": "R.PSIS"}
    renamed = {coda.get(k, k): v for k, v in markers.items()}
    out = analyze_trial(_csv(t, renamed).encode(), "left", filename="coda.csv")
    assert out["marker_mapping"]["mapping"]["L.Heel"] == "LHEE"
    assert "L.Heel" in out["markers_found"] and out["events"]["left_hs"]


def test_rehabloop_export_columns_and_rows_of_other_streams() -> None:
    """Issue 18 item 12: ``mocap.LHEE_x_mm`` columns; rows where only another stream has a sample are skipped."""
    t, markers, _, _, _ = walker_trial(seed=2, duration_s=6.0)
    names = sorted(markers)
    lines = ["t_s,ropes.left_lb," + ",".join(f"mocap.{m}_{a}_mm" for m in names for a in "xyz")]
    for i, ti in enumerate(t):
        lines.append(f"{ti:.6f},1.5," + ",".join(f"{v:.3f}" for m in names for v in markers[m][i]))
        lines.append(f"{ti + 0.004:.6f},1.6," + ",".join([""] * (3 * len(names))))  # a 250 Hz force row
    tr = read_marker_csv(("\n".join(lines) + "\n").encode())
    assert len(tr.t_s) == len(t) and tr.rate_hz == pytest.approx(100.0, rel=1e-3)
    assert not np.isnan(tr.markers["mocap.LHEE"]).any()
    out = analyze_trial(tr, "left")
    assert out["marker_mapping"]["mapping"]["mocap.LHEE"] == "LHEE" and len(out["cycles"]) >= 2
    assert any("rows without any marker" in w for w in out["warnings"])


def test_missing_grid_frames_become_gaps() -> None:
    t = np.arange(100) / 100.0
    text = "t_s,LHEE_x,LHEE_y,LHEE_z\n" + "".join(f"{x:.2f},1,2,3\n" for i, x in enumerate(t) if not 40 <= i < 45)
    tr = read_marker_csv(text.encode())
    assert len(tr.t_s) == 100 and np.isnan(tr.markers["LHEE"][40:45]).all()

"""OpenSim TRC input, C3D events in every common form, C3D time including the first frame, and the export of the
detected events and per-cycle indices back into the C3D (ezc3d) and as CSV."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import pytest

from backend.domain.analysis.c3d_events import classify
from backend.domain.analysis.gait_export import export_trial
from backend.domain.analysis.marker_io import analyze_trial, read_trial
from tests.unit.analysis.ndt_synthetic_gait import walker_trial


@pytest.fixture(scope="module")
def walk():  # noqa: ANN201
    return walker_trial(seed=8, duration_s=8.0)


def _c3d(path: Path, t: np.ndarray, markers: dict[str, np.ndarray], first_frame: int = 0,
         events: list[tuple[str, str, float]] = ()) -> Path:  # type: ignore[assignment]
    import ezc3d

    names = sorted(markers)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(names)
    pts = np.ones((4, len(names), len(t)))
    for i, n in enumerate(names):
        pts[:3, i, :] = markers[n].T
    c["data"]["points"] = pts
    c["header"]["points"]["first_frame"] = first_frame
    for label, ctx, tt in events:
        c.add_event(time=[0.0, tt], context=ctx, label=label)
    c.write(str(path))
    return path


@pytest.mark.parametrize("label, context, key", [
    ("Foot Strike", "Left", "left_hs"), ("Foot Off", "Right", "right_to"),  # Vicon Nexus
    ("", "LHS", "left_hs"), ("", "RTO", "right_to"), ("", "RHS", "right_hs"),  # Motion Analysis
    ("LTO", "", "left_to"), ("RIC", "", "right_hs"), ("LFO", "General", "left_to"),
    ("Left Foot Strike", "General", "left_hs"), ("Heel Strike", "Right", "right_hs"),
    ("Toe Off", "Left", "left_to"), ("Event", "General", None), ("Foot Strike", "General", None),
])
def test_event_forms(label: str, context: str, key: str | None) -> None:
    assert classify(label, context) == key


def test_c3d_time_includes_the_first_frame_and_events_stay_in_file_time(walk, tmp_path: Path) -> None:  # noqa: ANN001
    """A C3D cropped in Nexus starts at frame 151: its times are (frame - 1) / rate, as its events are."""
    t, markers, truth, _, _ = walk
    keep = t >= 1.5
    ref = [x for x in truth["left_hs"] if x > 2.0][:2]
    cropped = _c3d(tmp_path / "crop.c3d", t[keep], {k: v[keep] for k, v in markers.items()}, first_frame=150,
                   events=[("", "LHS", ref[0]), ("Foot Strike", "Left", ref[1])])
    tr = read_trial(cropped)
    assert tr.t_s[0] == pytest.approx(1.5)
    assert tr.annotated_events["left_hs"] == pytest.approx(ref, abs=1e-5)
    out = analyze_trial(cropped, "left")
    full = analyze_trial(_c3d(tmp_path / "full.c3d", t, markers), "left")
    for x in out["events"]["left_hs"]:
        if x > 1.8:
            assert min(abs(y - x) for y in full["events"]["left_hs"]) < 0.002
    cmp = out["annotation_comparison"]["left_hs"]
    assert cmp["annotated"] == 2 and cmp["matched"] == 2 and abs(cmp["mean_diff_ms"]) < 30


def test_trc_input_in_its_own_time(walk, tmp_path: Path) -> None:  # noqa: ANN001
    t, markers, _, _, _ = walk
    names = {"LHEE": "L.Heel", "RHEE": "R.Heel", "LTOE": "L.Toe.Tip", "RTOE": "R.Toe.Tip", "LASI": "L.ASIS",
             "RASI": "R.ASIS", "LPSI": "L.PSIS", "RPSI": "R.PSIS"}
    order = [m for m in names if m in markers]
    t0 = 0.5
    lines = ["PathFileType\t4\t(X/Y/Z)\twalk.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"100.00\t100.00\t{len(t)}\t{len(order)}\tm\t100.00\t51\t{len(t)}",
             "Frame#\tTime\t" + "\t\t\t".join(names[m] for m in order) + "\t\t",
             "\t\t" + "\t".join(f"{a}{i + 1}" for i in range(len(order)) for a in "XYZ"), ""]
    for i, ti in enumerate(t):
        cells = [str(i + 51), f"{ti + t0:.4f}"] + [f"{v / 1000.0:.6f}" for m in order for v in markers[m][i]]
        if i == 300:
            cells[2:5] = ["", "", ""]  # a gap in L.Heel
        lines.append("\t".join(cells))
    p = tmp_path / "walk.trc"
    p.write_text("\n".join(lines) + "\n")
    tr = read_trial(p)
    assert tr.t_s[0] == pytest.approx(t0) and "L.Heel" in tr.markers
    assert np.allclose(tr.markers["R.Heel"][10], markers["RHEE"][10], atol=1e-2)  # m -> mm
    assert np.isnan(tr.markers["L.Heel"][300]).all()
    out = analyze_trial(p.read_bytes(), "left", filename="walk.trc")
    ref = analyze_trial(_c3d(tmp_path / "w.c3d", t, markers), "left")
    assert out["missing_frames"]["LHEE"]["filled"] == 1
    for key, times in ref["events"].items():
        assert len(out["events"][key]) == len(times)
        assert np.allclose(np.array(out["events"][key]) - t0, times, atol=0.003), key


def test_c3d_round_trip_of_the_export(walk, tmp_path: Path) -> None:  # noqa: ANN001
    import ezc3d

    t, markers, _, _, _ = walk
    src = _c3d(tmp_path / "src.c3d", t, markers, first_frame=20, events=[("Foot Strike", "Left", 2.0)])
    data, media, name = export_trial(str(src), "left", "c3d", filename="src.c3d")
    assert media == "application/octet-stream" and name == "src_rehabloop.c3d"
    out = tmp_path / "out.c3d"
    out.write_bytes(data)
    c = ezc3d.c3d(str(out))
    assert int(c["header"]["points"]["first_frame"]) == 20
    res = analyze_trial(str(src), "left")
    back = read_trial(out).annotated_events
    for key, times in res["events"].items():
        mine = [x for x in back[key] if not (key == "left_hs" and abs(x - 2.0) < 1e-6)]
        assert np.allclose(mine, times, atol=1e-5), key  # float32 in the file
    assert 2.0 == pytest.approx(min(back["left_hs"], key=lambda x: abs(x - 2.0)), abs=1e-6)  # kept
    p = c["parameters"]["REHABLOOP"]
    assert int(p["N_CYCLES"]["value"][0]) == len(res["cycles"])
    assert np.allclose(p["ASYM_SP_PCT"]["value"], [x["asym_sp_pct"] for x in res["cycles"]], rtol=1e-5)


def test_csv_export_and_c3d_from_a_csv(walk, tmp_path: Path) -> None:  # noqa: ANN001
    t, markers, _, _, _ = walk
    names = sorted(markers)
    text = "t_s," + ",".join(f"{m}_{a}" for m in names for a in "xyz") + "\n" + "".join(
        ",".join([f"{ti + 3.0:.4f}"] + [f"{v:.3f}" for m in names for v in markers[m][i]]) + "\n"
        for i, ti in enumerate(t))
    p = tmp_path / "w.csv"
    p.write_text(text)
    data, media, _ = export_trial(str(p), "right", "csv", filename="w.csv")
    rows = list(csv.DictReader(io.StringIO(data.decode())))
    res = analyze_trial(str(p), "right")
    ev = [r for r in rows if r["record"] == "event"]
    assert len(ev) == sum(len(v) for v in res["events"].values())
    assert min(float(r["t_s"]) for r in ev) > 3.0  # the file's own time
    assert len([r for r in rows if r["record"] == "cycle"]) == len(res["cycles"])
    c3d_bytes, _, _ = export_trial(str(p), "right", "c3d", filename="w.csv")
    out = tmp_path / "w.c3d"
    out.write_bytes(c3d_bytes)
    tr = read_trial(out)
    assert tr.t_s[0] == pytest.approx(3.0)
    assert np.allclose(tr.annotated_events["right_hs"], res["events"]["right_hs"], atol=1e-5)

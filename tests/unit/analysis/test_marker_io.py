"""Reading marker CSV and C3D trials, and the ``/gait/analyze`` answer (shape, numbers, clear errors)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from backend.domain.analysis.marker_io import analyze_trial, read_marker_csv, read_trial
from tests.unit.analysis.ndt_synthetic_gait import walker_trial

DATA = Path(__file__).parent / "data"


def _csv(t: np.ndarray, markers: dict[str, np.ndarray], suffix: str = "") -> str:
    names = sorted(markers)
    buf = io.StringIO()
    buf.write(",".join(["t_s"] + [f"{m}_{a}{suffix}" for m in names for a in "xyz"]) + "\n")
    for i, ti in enumerate(t):
        cells = [f"{ti:.4f}"]
        for m in names:
            cells += ["" if not np.isfinite(v) else f"{v:.3f}" for v in markers[m][i]]
        buf.write(",".join(cells) + "\n")
    return buf.getvalue()


@pytest.fixture(scope="module")
def trial():  # noqa: ANN201
    return walker_trial(seed=11, duration_s=20.0)


def test_csv_round_trip_and_analysis_shape(trial, tmp_path: Path) -> None:  # noqa: ANN001
    t, markers, events, strides, _ = trial
    markers = {k: v.copy() for k, v in markers.items()}
    markers["LTOE"][300:305] = np.nan  # a short gap survives the round trip as empty cells
    path = tmp_path / "trial.csv"
    path.write_text(_csv(t, markers, suffix="_mm"))
    tr = read_marker_csv(path)
    assert tr.rate_hz == pytest.approx(100.0, rel=1e-3)
    assert set(tr.markers) == set(markers)
    assert np.isnan(tr.markers["LTOE"][300:305]).all()
    out = analyze_trial(tr, "left")
    assert set(out["events"]) == {"left_hs", "right_hs", "left_to", "right_to"}
    assert set(out["summary"]) == {"asym_sp_pct", "asym_sl_pct"}
    assert set(out["summary"]["asym_sp_pct"]) == {"mean", "sd", "n"}
    assert out["summary"]["asym_sp_pct"]["n"] == len(out["cycles"]) >= 8
    assert {"swing_paretic_s", "asym_sp_pct", "step_length_paretic_m"} <= set(out["cycles"][0])
    # measured vs the walker's true per-stride values over the same strides: within the detection bias
    true_sp = np.mean([s["asym_sp_pct"] for s in strides if 1.0 < s["t_start_s"] < t[-1] - 2.0])
    assert abs(out["summary"]["asym_sp_pct"]["mean"] - true_sp) < 6.0
    true_sl = np.mean([s["step_length_paretic_m"] for s in strides if 1.0 < s["t_start_s"] < t[-1] - 2.0])
    assert abs(np.mean([c["step_length_paretic_m"] for c in out["cycles"]]) - true_sl) < 0.03


def test_c3d_round_trip_with_events(trial, tmp_path: Path) -> None:  # noqa: ANN001
    import ezc3d  # a pinned dependency: its absence is a failure, not a skip
    t, markers, events, _, _ = trial
    names = sorted(markers)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(f"Patient:{n}" for n in names)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["m"]
    pts = np.ones((4, len(names), len(t)))
    for i, n in enumerate(names):
        pts[:3, i, :] = markers[n].T / 1000.0
    pts[:3, names.index("RHEE"), 500:503] = 0.0  # an occlusion written as zeros
    c3d["data"]["points"] = pts
    ev_t = [x for x in events["left_hs"] if 0 < x < t[-1]][:3]
    c3d.add_event(time=[0, ev_t[0]], context="Left", label="Foot Strike")
    c3d.add_event(time=[0, ev_t[1]], context="Left", label="Foot Strike")
    path = tmp_path / "trial.c3d"
    c3d.write(str(path))
    tr = read_trial(path)
    assert set(tr.markers) == set(names)  # "Patient:" prefix stripped
    assert np.allclose(tr.markers["LHEE"], markers["LHEE"], atol=1e-3)  # m -> mm
    assert np.isnan(tr.markers["RHEE"][500:503]).all()
    assert tr.annotated_events["left_hs"] == pytest.approx(ev_t[:2], abs=1e-4)
    out = analyze_trial(path.read_bytes(), "right", filename="upload.c3d")
    assert out["summary"]["asym_sp_pct"]["n"] >= 8


def test_real_trial_through_analyze_trial() -> None:
    out = analyze_trial(DATA / "gaitkit_parkinson_markers.csv", "left")
    assert out["axes"]["mode"] == "overground"
    assert out["summary"]["asym_sp_pct"]["n"] == 2


def test_missing_heel_markers(trial) -> None:  # noqa: ANN001
    t, markers, _, _, _ = trial
    text = _csv(t, {k: v for k, v in markers.items() if k != "LHEE"})
    with pytest.raises(ValueError, match="missing heel marker.*LHEE"):
        analyze_trial(text.encode(), "left", filename="x.csv")


def test_fewer_than_two_cycles_gives_events_and_n(trial) -> None:  # noqa: ANN001
    """Issue 14: a short trial is not refused; it gives its events, the indices it supports and their n."""
    t, markers, _, _, _ = trial
    n = 280  # 2.8 s: one and a bit strides
    text = _csv(t[:n], {k: v[:n] for k, v in markers.items()})
    out = analyze_trial(text.encode(), "left", filename="x.csv")
    assert out["summary"]["asym_sp_pct"]["n"] == len(out["cycles"]) < 2
    assert out["events"]["left_hs"] and out["events"]["right_hs"]
    assert any("gait cycle" in w for w in out["warnings"])
    ti = out["trial_indices"]
    assert ti["n"]["swings_paretic"] >= 1 and ti["n"]["swings_non_paretic"] >= 1
    assert ti["asym_sp_pct"] is not None


@pytest.mark.parametrize(
    "content, message",
    [
        (b"\x00\x01\x02 not a trial", "unreadable|time column"),
        (b"t_s,LHEE_x,LHEE_y,LHEE_z\n0.0,1,2,abc\n0.01,1,2,3\n", "not a number"),
        (b"time,foo\n1,2\n", "no marker columns"),
        (b"t_s,LHEE_x,LHEE_y,LHEE_z\n0.1,1,2,3\n0.0,1,2,3\n", "increase"),
        (bytes([2, 0x50]) + b"\x00" * 600, "unreadable C3D"),
    ],
)
def test_unreadable_content(content: bytes, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        analyze_trial(content, "left")


def test_paretic_side_is_required() -> None:
    with pytest.raises(ValueError, match="paretic_side"):
        analyze_trial(b"", "middle")  # type: ignore[arg-type]

"""The force-plate-validated detector (Bonci et al. 2022 speed thresholds + bias model): a real trial against its
force plates, simulated truth on a treadmill, one-step trials, gaps, the file's own time base and cropping."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from backend.domain.analysis.gait_foot_speed import PLATE_BIAS_S, detect_foot_speed_events
from backend.domain.analysis.marker_io import analyze_trial, read_marker_csv
from tests.unit.analysis.ndt_synthetic_gait import match, walker_trial

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def plate_trial():  # noqa: ANN201
    return (read_marker_csv(DATA / "ktk_walk_forceplate.csv"),
            json.loads((DATA / "ktk_walk_forceplate_events.json").read_text())["reference_events_s"])


def test_real_trial_against_its_force_plates(plate_trial) -> None:  # noqa: ANN001
    """Kinetics Toolkit walk (one stride per side, force plates at 20 N): every plate event within 40 ms; heel
    strikes within 15 ms (Zeni's coordinate method is 40-43 ms early on this trial)."""
    trial, ref = plate_trial
    ev = detect_foot_speed_events(trial.t_s, trial.markers).events.as_dict()
    for key, times in ref.items():
        for r in times:
            err = min((x - r for x in ev[key]), key=abs)
            assert abs(err) < (0.015 if key.endswith("hs") else 0.040), (key, err)


def test_bias_model_is_added_to_the_rule(plate_trial) -> None:  # noqa: ANN001
    trial, _ = plate_trial
    raw = detect_foot_speed_events(trial.t_s, trial.markers, bias_s={"hs": 0.0, "to": 0.0}).events
    cor = detect_foot_speed_events(trial.t_s, trial.markers).events
    assert np.allclose(np.array(cor.left_hs) - raw.left_hs, PLATE_BIAS_S["hs"])
    assert np.allclose(np.array(cor.right_to) - raw.right_to, PLATE_BIAS_S["to"])


def test_one_step_trial_is_not_refused_and_states_n(plate_trial) -> None:  # noqa: ANN001
    trial, _ = plate_trial
    out = analyze_trial(trial, "left")
    assert out["method"] == "foot_speed"
    assert len(out["cycles"]) == 1 and out["summary"]["asym_sp_pct"]["n"] == 1
    assert out["summary"]["asym_sp_pct"]["sd"] is None
    assert out["trial_indices"]["n"]["swings_paretic"] >= 1 and out["trial_indices"]["asym_sp_pct"] is not None
    assert all(0.0 <= d["confidence"] <= 1.0 for d in out["event_details"])


def test_cropped_copy_gives_the_same_events_in_its_own_time(plate_trial) -> None:  # noqa: ANN001
    """A copy without its first 0.3 s, with the file's t_s kept (t_s starts at 0.3): same events, same times."""
    trial, _ = plate_trial
    full = detect_foot_speed_events(trial.t_s, trial.markers).events.as_dict()
    header = "t_s," + ",".join(f"{m}_{a}" for m in trial.markers for a in "xyz")
    keep = np.flatnonzero(trial.t_s >= 0.3)
    rows = [",".join([f"{trial.t_s[i]:.6f}"] + ["" if not np.isfinite(v) else f"{v:.3f}"
                                                    for m in trial.markers for v in trial.markers[m][i]])
            for i in keep]
    cropped = read_marker_csv(("\n".join([header] + rows) + "\n").encode())
    assert cropped.t_s[0] == pytest.approx(0.3)
    out = analyze_trial(cropped, "left")
    assert out["time_base"]["t_first_s"] == pytest.approx(0.3)
    for key, times in full.items():
        for x in times:
            if x > 0.5:  # away from the new border
                assert min(abs(y - x) for y in out["events"][key]) < 0.002, key


def test_treadmill_truth_speeds_relative_to_the_belt() -> None:
    t, markers, truth, _, _ = walker_trial(seed=3, duration_s=20.0)
    res = detect_foot_speed_events(t, markers)
    assert res.events.axes.mode == "treadmill" and 300 < res.walking_speed_mm_s < 500
    for key, times in truth.items():
        e, missed = match(res.events.as_dict()[key], times, 1.0, t[-1] - 1.0)
        assert missed == 0 and len(e) >= 10, key
        assert np.max(np.abs(e)) < 0.040, key


def test_gaps_up_to_the_limit_are_filled_longer_ones_give_no_event_and_are_reported() -> None:
    t, markers, truth, _, _ = walker_trial(seed=6, duration_s=12.0)
    m = {k: v.copy() for k, v in markers.items()}
    hs = [x for x in truth["left_hs"] if 4.0 < x < 8.0]
    i0, i1 = int(hs[0] * 100), int(hs[1] * 100)
    m["LHEE"][i0 - 4: i0 + 4] = np.nan  # 80 ms: filled, event kept, lower confidence
    m["LHEE"][i1 - 20: i1 + 20] = np.nan  # 400 ms: no event inside
    res = detect_foot_speed_events(t, m)
    near0 = [d for d in res.details if d.kind == "hs" and d.side == "left" and abs(d.t_s - hs[0]) < 0.05]
    assert len(near0) == 1 and near0[0].gap_filled and near0[0].confidence <= 0.5
    assert all(abs(x - hs[1]) > 0.15 for x in res.events.left_hs)
    out = analyze_trial(_trial(t, m), "left")
    gap = out["missing_frames"]["LHEE"]
    assert gap["missing"] == 48 and gap["filled"] == 8 and len(gap["unfilled_gaps_s"]) == 1
    assert any("LHEE" in w and "gap-fill" in w for w in out["warnings"])
    none = analyze_trial(_trial(t, m), "left", max_gap_s=0.0)  # the user's limit: no filling at all
    assert none["gap_fill_limit_s"] == 0.0 and none["missing_frames"]["LHEE"]["filled"] == 0
    assert all(abs(x - hs[0]) > 0.04 for x in none["events"]["left_hs"])  # inside the now unfilled gap


def _trial(t, m):  # noqa: ANN001, ANN202
    from backend.domain.analysis.marker_io import MarkerTrial

    return MarkerTrial(np.asarray(t), m, 100.0)


def test_no_walking_is_a_clear_error() -> None:
    t = np.arange(300) / 100.0
    still = {m: np.tile([0.0, 100.0 * i, 50.0], (300, 1)) + np.random.default_rng(i).normal(0, 0.3, (300, 3))
             for i, m in enumerate(("LHEE", "RHEE", "LTOE", "RTOE"))}
    with pytest.raises(ValueError):
        detect_foot_speed_events(t, still)
    assert math.isfinite(PLATE_BIAS_S["hs"])


def test_a_short_walkway_pass_is_overground_even_if_the_pelvis_travels_little() -> None:
    """1.4 s of a slow (0.4 m/s) walker overground: the pelvis travels < 0.6 m, which find_axes takes for a
    treadmill; the stance heels stand still, so it is overground and the events are found."""
    t, markers, truth, _, _ = walker_trial(seed=9, duration_s=10.0, overground=True)
    keep = (t >= 4.0) & (t < 5.4)
    res = detect_foot_speed_events(t[keep], {k: v[keep] for k, v in markers.items()})
    assert res.events.axes.mode == "overground" and 300 < res.walking_speed_mm_s < 500
    for key in ("left_hs", "right_hs"):
        inside = [x for x in truth[key] if 4.15 < x < 5.25]
        for x in inside:
            assert min(abs(y - x) for y in res.events.as_dict()[key]) < 0.03, key


def test_forefoot_markers_without_a_toe_marker() -> None:
    """IOR/CAST-style feet (calcaneus, MT2 and MT5 heads, no toe marker): toe-off from the last of them to move."""
    t, markers, truth, _, _ = walker_trial(seed=10, duration_s=10.0)
    m = {k: v for k, v in markers.items() if not k.endswith("TOE")}
    m["LMT2"], m["RMT2"] = markers["LTOE"], markers["RTOE"]
    m["LMT5"], m["RMT5"] = markers["LTOE"] + [0.0, 0.0, 0.0], markers["RTOE"].copy()
    m["LMT5"][200:260] = np.nan  # one forefoot marker missing for 0.6 s does not hide the events
    res = detect_foot_speed_events(t, m)
    assert res.forefoot_markers["left"] == ["LMT2", "LMT5"]
    e, missed = match(res.events.left_to, truth["left_to"], 1.0, t[-1] - 1.0)
    assert missed == 0 and np.max(np.abs(e)) < 0.040


def test_heels_seen_in_fewer_than_half_the_frames_still_give_their_events() -> None:
    """Issue 14: a trial whose heels are seen in 40 % of the frames was refused; the frames that see them count."""
    t, markers, truth, _, _ = walker_trial(seed=12, duration_s=10.0)
    m = {k: v.copy() for k, v in markers.items()}
    m["LHEE"][:600] = np.nan
    m["RHEE"][:600] = np.nan
    out = analyze_trial(_trial(t, m), "left")
    assert out["missing_frames"]["LHEE"]["missing"] == 600
    for key in ("left_hs", "right_hs"):
        e, missed = match(out["events"][key], [x for x in truth[key] if x > 6.3], 6.3, t[-1] - 0.5)
        assert missed == 0 and len(e) >= 2 and np.max(np.abs(e)) < 0.03, key

"""Zeni et al. (2008) event detection: on simulated truth (treadmill, overground, gaps, rotated lab frames) and on a
real recorded trial with reference events (see data/README.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from backend.domain.analysis.gait_events import detect_gait_events, fill_gaps
from backend.domain.analysis.marker_io import read_marker_csv
from tests.unit.analysis.ndt_synthetic_gait import match, rotation, walker_trial

DATA = Path(__file__).parent / "data"
PARETIC, NON_PARETIC = "left", "right"  # WalkerParams() default


def _errors(ev, events, t_end):  # noqa: ANN001, ANN202
    out = {}
    for k in ("left_hs", "right_hs", "left_to", "right_to"):
        out[k] = match(ev.as_dict()[k], events[k], 1.0, t_end - 1.0)
    return out


@pytest.fixture(scope="module")
def treadmill_trial():  # noqa: ANN201
    return walker_trial(seed=3, duration_s=40.0)


def test_axes_are_found_in_a_rotated_lab_frame(treadmill_trial) -> None:  # noqa: ANN001
    t, markers, _, _, R = treadmill_trial
    ev = detect_gait_events(t, markers)
    up_true, fwd_true = R @ np.array([0, 0, 1.0]), R @ np.array([1.0, 0, 0])
    assert ev.axes.mode == "treadmill"
    assert math.degrees(math.acos(min(1.0, float(np.dot(ev.axes.vertical, up_true))))) < 2.0
    assert math.degrees(math.acos(min(1.0, float(np.dot(ev.axes.walking, fwd_true))))) < 2.0


def test_treadmill_event_timing_against_the_walkers_truth(treadmill_trial) -> None:  # noqa: ANN001
    t, markers, events, _, _ = treadmill_trial
    ev = detect_gait_events(t, markers)
    err = _errors(ev, events, t[-1])
    for k, (e, missed) in err.items():
        assert missed == 0, k
        assert len(e) >= 20
        assert np.std(e) < 0.010, k  # 10 ms SD at 100 Hz with 0.5 mm noise
    # non-paretic: the coordinate method is close; paretic (long flat-footed swing): early HS, late TO
    assert abs(np.mean(err[f"{NON_PARETIC}_hs"][0])) < 0.025
    assert abs(np.mean(err[f"{NON_PARETIC}_to"][0])) < 0.025
    assert -0.060 < np.mean(err[f"{PARETIC}_hs"][0]) < 0.0
    assert 0.0 < np.mean(err[f"{PARETIC}_to"][0]) < 0.060


def test_overground_walking_same_events() -> None:
    t, markers, events, _, R = walker_trial(seed=4, duration_s=20.0, overground=True)
    ev = detect_gait_events(t, markers)
    assert ev.axes.mode == "overground"
    fwd_true = R @ np.array([1.0, 0, 0])
    assert float(np.dot(ev.axes.walking, fwd_true)) > math.cos(math.radians(3.0))
    for k, (e, missed) in _errors(ev, events, t[-1]).items():
        assert missed == 0, k
        assert np.max(np.abs(e)) < 0.080, k


def test_z_up_frame_and_no_pelvis_markers() -> None:
    t, markers, events, _, _ = walker_trial(seed=5, duration_s=30.0, R=rotation(200.0, up="z"))
    feet_only = {k: v for k, v in markers.items() if k[1:] in ("HEE", "TOE")}
    ev = detect_gait_events(t, feet_only)
    assert ev.axes.pelvis_reference == "feet"
    for k, (e, missed) in _errors(ev, events, t[-1]).items():
        assert missed <= 1, k
        assert np.max(np.abs(e)) < 0.100, k


def test_short_gaps_are_filled_long_gaps_yield_no_invented_event() -> None:
    t, markers, events, _, _ = walker_trial(seed=6, duration_s=30.0)
    rng = np.random.default_rng(1)
    m = {k: v.copy() for k, v in markers.items()}
    for name in ("LHEE", "RHEE", "LTOE", "RTOE"):
        for start in rng.integers(100, len(t) - 100, size=12):
            m[name][start : start + 8] = np.nan  # 80 ms: filled
    # a 400 ms gap around one true left heel strike: that event cannot be seen
    hs = [x for x in events["left_hs"] if 10.0 < x < 20.0][0]
    i = int(hs * 100)
    m["LHEE"][i - 20 : i + 20] = np.nan
    ev = detect_gait_events(t, m)
    assert min(abs(x - hs) for x in ev.left_hs) > 0.15  # not invented
    e, missed = match(ev.left_hs, events["left_hs"], 1.0, t[-1] - 1.0)
    assert missed == 1 and np.max(np.abs(e)) < 0.080
    for k in ("right_hs", "left_to", "right_to"):
        e, missed = match(ev.as_dict()[k], events[k], 1.0, t[-1] - 1.0)
        assert missed == 0 and np.max(np.abs(e)) < 0.080, k


def test_fill_gaps_limits_the_gap_length() -> None:
    t = np.arange(100) / 100.0
    xyz = np.stack([np.sin(t), np.cos(t), t], axis=1)
    g = xyz.copy()
    g[10:15] = np.nan
    g[40:70] = np.nan
    f = fill_gaps(t, g, max_gap_samples=10)
    assert np.allclose(f[10:15], xyz[10:15], atol=1e-6)
    assert np.isnan(f[40:70]).all()


def test_missing_heel_marker_is_a_clear_error() -> None:
    t, markers, _, _, _ = walker_trial(seed=7, duration_s=8.0)
    del markers["RHEE"]
    with pytest.raises(ValueError, match="RHEE"):
        detect_gait_events(t, markers)


# ---------------------------------------------------------------------------------------------------------
# real recorded data
# ---------------------------------------------------------------------------------------------------------
def test_real_parkinson_trial_against_its_reference_events() -> None:
    """Overground trial at 150 Hz (gaitkit example, see data/README.md); reference events from Visual3D.

    Measured (this implementation, 10 Hz filter): heel strike -51 .. +41 ms (mean |error| 28 ms), toe off
    -6 .. +16 ms (mean |error| 10 ms) over 13 reference events; every reference event is found, none is added.
    """
    trial = read_marker_csv(DATA / "gaitkit_parkinson_markers.csv")
    ref = json.loads((DATA / "gaitkit_parkinson_events.json").read_text())
    ev = detect_gait_events(trial.t_s, trial.markers)
    assert ev.axes.mode == "overground"
    hs_err, to_err = [], []
    for k, frames in ref["frames"].items():
        ref_t = [f / ref["rate_hz"] for f in frames]
        det = ev.as_dict()[k]
        assert len(det) == len(ref_t), k  # nothing missed, nothing invented
        e, missed = match(det, ref_t, 0.0, trial.t_s[-1], tol=0.1)
        assert missed == 0
        (hs_err if k.endswith("hs") else to_err).extend(e.tolist())
    hs_err, to_err = np.array(hs_err), np.array(to_err)
    assert len(hs_err) == 6 and len(to_err) == 7
    assert np.mean(np.abs(hs_err)) < 0.035 and np.max(np.abs(hs_err)) < 0.060
    assert np.mean(np.abs(to_err)) < 0.015 and np.max(np.abs(to_err)) < 0.025

"""The live foot-speed detector (aba_gait's, issue 14) gives the offline foot-speed events frame by frame."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.analysis.asymmetry import cycles_from_events
from backend.domain.analysis.gait_foot_speed import detect_foot_speed_events
from backend.domain.analysis.gait_live_speed import LiveFootSpeedEvents, calibrate
from sim_devices.ndt.presets import PATIENT_1, PATIENT_2
from tests.unit.analysis.test_live_gait import walk


@pytest.mark.parametrize("params,side,seed", [(PATIENT_1, "left", 1), (PATIENT_2, "right", 4)])
def test_live_matches_offline_foot_speed(params, side, seed) -> None:  # noqa: ANN001
    frames, t, markers, names, st = walk(params, seed, 30.0)
    cal = t < 10.0
    _, c = calibrate(t[cal], {m: v[cal] for m, v in markers.items()}, names)
    live = LiveFootSpeedEvents(c, side)
    cycles = []
    for s in frames:
        if live.feed(s.t_s, s.values):
            cycle = live.latest_cycle()
            if cycle is not None:
                cycles.append(cycle)
    off = detect_foot_speed_events(t, markers).events
    for kind in ("hs", "to"):
        for sd in ("left", "right"):
            ref = np.array(getattr(off, f"{sd}_{kind}"))
            got = getattr(live, kind)[sd]
            assert len(got) >= 5
            assert max(np.min(np.abs(ref - x)) for x in got) < 0.008, (kind, sd)  # the same rule, 8 ms
    true_hs = np.array(st.truth()["events"][f"{side}_hs"])
    assert np.median([np.min(np.abs(true_hs - x)) for x in live.hs[side]]) < 0.015
    offline, _ = cycles_from_events(off, side)
    assert len(cycles) >= 0.9 * len([c for c in offline if c.t_end_s > 10.5]) > 5
    a = np.nanmean([c.asym_sp_pct for c in cycles])
    b = np.nanmean([c.asym_sp_pct for c in offline])
    assert abs(a - b) < 0.25 * np.nanstd([c.asym_sp_pct for c in offline]) + 1.0


def test_a_gap_delays_but_never_invents_an_event() -> None:
    frames, t, markers, names, _ = walk(PATIENT_1, 2, 30.0)
    cal = t < 10.0
    _, c = calibrate(t[cal], {m: v[cal] for m, v in markers.items()}, names)
    live = LiveFootSpeedEvents(c, "left")
    for s in frames:
        values = dict(s.values)
        if 20.0 <= s.t_s < 22.0:
            values["LHEE_x_mm"] = float("nan")  # a 2 s occlusion of the left heel
        live.feed(s.t_s, values)
    assert not [h for h in live.hs["left"] if 19.98 <= h < 22.0]
    assert live.skipped >= 190 and [h for h in live.hs["left"] if h > 22.5]

"""The live (frame-by-frame) gait-event detector agrees with the offline Zeni detection on the simulated walker."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.analysis.asymmetry import cycles_from_events
from backend.domain.analysis.gait_events import detect_gait_events
from backend.domain.analysis.live_gait import LiveAxes, LiveGaitEvents
from sim_devices.ndt.presets import PATIENT_1, PATIENT_2
from sim_devices.ndt.station import NdtStation


def walk(params, seed: int, seconds: float):  # noqa: ANN001, ANN201
    st = NdtStation(seed, params)
    st.start(0.0)
    frames = []
    for k in range(int(seconds * 100)):
        t = k / 100
        frames += [s for s in st.read(t, 0.01) if s.stream == "mocap"]
        st.write(t, 0.01, {"left_motor_rate_khz": 0.0, "right_motor_rate_khz": 0.0})
    names = sorted({k[:-5] for k in frames[0].values})
    t = np.array([s.t_s for s in frames])
    markers = {m: np.array([[s.values[f"{m}_{a}_mm"] for a in "xyz"] for s in frames]) for m in names}
    return frames, t, markers, names, st


@pytest.mark.parametrize("params,side,seed", [(PATIENT_1, "left", 1), (PATIENT_2, "right", 4)])
def test_live_matches_offline(params, side, seed) -> None:  # noqa: ANN001
    frames, t, markers, names, st = walk(params, seed, 70.0)
    cal = t < 10.0
    axes = LiveAxes.from_events(detect_gait_events(t[cal], {m: v[cal] for m, v in markers.items()}), names)
    live = LiveGaitEvents(axes, side)
    cycles = []
    for s in frames:
        if live.feed(s.t_s, s.values):
            c = live.latest_cycle()
            if c is not None:
                cycles.append(c)
    offline, _ = cycles_from_events(detect_gait_events(t, markers), side)
    assert len(cycles) >= 0.9 * len(offline) > 20
    # the same indices within a fraction of their cycle-to-cycle SD
    for key in ("asym_sp_pct", "asym_sl_pct"):
        a = np.array([getattr(c, key) for c in cycles])
        b = np.array([getattr(c, key) for c in offline])
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        assert abs(a.mean() - b.mean()) < 0.25 * b.std() + 1.0
    # heel strikes within 30 ms of the offline detection (same rule, causal smoothing)
    off = np.array(detect_gait_events(t, markers).hs(side))
    d = [np.min(np.abs(off - x)) for x in live.hs[side]]
    assert np.median(d) < 0.03
    # and within 60 ms of the simulator's truth (the coordinate method itself is tens of ms early/late)
    true_hs = np.array(st.truth()["events"][f"{side}_hs"])
    d = [np.min(np.abs(true_hs - x)) for x in live.hs[side]]
    assert np.median(d) < 0.06


def test_gaps_delay_but_never_invent_events() -> None:
    frames, t, markers, names, _ = walk(PATIENT_1, 2, 40.0)
    cal = t < 10.0
    axes = LiveAxes.from_events(detect_gait_events(t[cal], {m: v[cal] for m, v in markers.items()}), names)
    live = LiveGaitEvents(axes, "left")
    for s in frames:
        values = dict(s.values)
        if 20.0 <= s.t_s < 22.0:
            values["LHEE_x_mm"] = float("nan")  # a 2 s occlusion of the left heel
        live.feed(s.t_s, values)
    assert not [h for h in live.hs["left"] if 20.0 <= h < 21.9]
    assert live.skipped >= 190

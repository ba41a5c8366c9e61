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


def test_written_out_speeds_give_the_bits_of_the_sum_form() -> None:
    """The detector's 5-point derivative and its smallest forefoot speed (issue 19: written out, no generator) are
    the same floats as ``sum(w * p for w, p in zip(_SG, window))`` and ``min()`` of the finite speeds, on random
    frames with gaps, zero coordinates and exact ties."""
    import math
    import random
    from collections import deque

    from backend.domain.analysis.gait_live_speed import _SG, _Side

    rng = random.Random(7)
    belt = (rng.uniform(-900.0, 900.0), 0.0, rng.uniform(-5.0, 5.0))
    side = _Side("LHEE", ("LTOE", "LMT5"), belt, 1100.0)
    windows = {m: deque(maxlen=5) for m in ("LHEE", "LTOE", "LMT5")}
    times: deque[float] = deque(maxlen=5)

    def ref_speed(m: str, dt: float) -> float:
        b = windows[m]
        if len(b) < 5:
            return math.nan
        v = [sum(w * p[k] for w, p in zip(_SG, b)) / (10.0 * dt) - belt[k] for k in range(3)]
        return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])

    checked = 0
    for i in range(3000):
        t = 0.01 * i
        pos = {}
        for m in windows:
            r = rng.random()
            pos[m] = None if r < 0.03 else (0.0, 0.0, 0.0) if r < 0.06 else \
                tuple(rng.choice([rng.uniform(-2000.0, 2000.0), 0.0, -0.0]) for _ in range(3))
        if pos["LTOE"] is not None and rng.random() < 0.1:
            pos["LMT5"] = pos["LTOE"]  # equal forefoot speeds: min() keeps the first
        before = side.prev
        side.feed(t, pos)
        if pos["LHEE"] is None or all(pos[m] is None for m in ("LTOE", "LMT5")):
            for w in windows.values():
                w.clear()
            times.clear()
            continue
        times.append(t)
        for m, w in windows.items():
            if pos[m] is None:
                w.clear()
            else:
                w.append(pos[m])
        if len(times) < 5 or side.prev is before:
            continue
        dt = (times[-1] - times[0]) / 4.0
        fs = [x for x in (ref_speed(m, dt) for m in ("LTOE", "LMT5")) if math.isfinite(x)]
        assert side.prev is not None
        assert side.prev[1].hex() == ref_speed("LHEE", dt).hex()
        assert side.prev[2].hex() == min(fs).hex()
        checked += 1
    assert checked > 1000

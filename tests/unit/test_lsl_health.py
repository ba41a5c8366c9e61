"""The LSL driver's per-stream health and clock-offset line, on known inputs (no LSL needed)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.drivers.lsl.health import StreamTracker
from backend.drivers.lsl.timebase import OffsetLine


def test_tracker_counts_dropouts_rate_and_jitter() -> None:
    rng = np.random.default_rng(1)
    tr = StreamTracker("s", 100.0, clocked=True, window_s=2.0)
    t = [k * 0.01 + float(rng.normal(0.0, 0.0005)) for k in range(300)]
    for k, ts in enumerate(t):
        if k in (100, 101, 102, 200):  # four samples lost: a gap of three and a gap of one
            continue
        tr.add(ts, ts)
    assert tr.dropouts == 4
    assert tr.window_full()
    assert tr.measured_rate_hz() == pytest.approx(100.0 * 199 / 200, rel=0.02)  # one lost in the last 2 s
    jit = tr.jitter_s()
    assert jit is not None and 0.0004 < jit < 0.0006  # the 0.5 ms SD put in
    rep = tr.report(now_session_t=t[-1] + 0.05, connected=True, offset_s=0.0, drift_ppm=None, channel_count=2,
                    units=("lb", "lb"))
    assert rep.last_sample_age_s == pytest.approx(0.05) and rep.dropouts == 4


def test_irregular_stream_counts_no_dropouts() -> None:
    tr = StreamTracker("breath", 0.26, clocked=False, window_s=60.0)
    for ts in (0.0, 3.1, 9.5, 12.0):  # breaths are paced by the person
        tr.add(ts, ts)
    assert tr.dropouts == 0


def test_offset_line_fits_offset_and_drift() -> None:
    rng = np.random.default_rng(2)
    line = OffsetLine()
    for k in range(20):  # an estimate every 2 s (liblsl's), 0.2 ms of round-trip noise, 50 ppm drift
        t = 100.0 + 2.0 * k
        line.add(t, 0.010 + 50e-6 * (t - 100.0) + float(rng.normal(0.0, 0.0002)))
    assert line.drift_ppm == pytest.approx(50.0, abs=10.0)
    assert line.offset(120.0) == pytest.approx(0.010 + 50e-6 * 20.0, abs=0.0002)
    repeat = OffsetLine()
    for t in (1.0, 2.0, 3.0):
        repeat.add(t, 0.5)  # liblsl hands back the same estimate until it makes a new one: one point
    assert len(repeat.points) == 1 and repeat.offset(10.0) == 0.5 and repeat.drift_ppm is None

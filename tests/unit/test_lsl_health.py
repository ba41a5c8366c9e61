"""The LSL driver's per-stream health and clock-offset line, on known inputs (no LSL needed)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.drivers.lsl.config import ChannelMap, emulator_config, stream_maps
from backend.drivers.lsl.health import StreamTracker
from backend.drivers.lsl.inlet import LslStreamError, StreamReader
from backend.drivers.lsl.timebase import OffsetLine
from sim_devices.bench_station.station import BENCH_INFO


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


class _FakeInlet:
    """What StreamReader uses of a pylsl inlet: chunks handed in by the test, a zero clock offset."""

    def __init__(self) -> None:
        self.chunks: list[tuple[list[list[float]], list[float]]] = []

    def pull_chunk(self, timeout: float = 0.0) -> tuple[list[list[float]], list[float]]:
        return self.chunks.pop(0) if self.chunks else ([], [])

    def time_correction(self, timeout: float = 0.0) -> float:
        return 0.0

    def flush(self) -> None:
        pass


def _reader() -> tuple[StreamReader, _FakeInlet]:
    smap = stream_maps(emulator_config("bench", "x"), BENCH_INFO)[0]
    # the device sends right, left (by label) and in N: left_force_lb = 0.2248 * N
    chans = (ChannelMap("left_force_lb", "left", "N", 1, 0.2248, 0.0), ChannelMap("right_force_lb", "right", "N", 0))
    inlet = _FakeInlet()
    r = StreamReader(smap, inlet, chans, time_scale=1.0, max_clock_error_s=0.25, window_s=2.0)
    r.start(1000.0)
    return r, inlet


def test_reader_maps_channels_and_time_and_refuses_clock_jumps() -> None:
    r, inlet = _reader()
    inlet.chunks.append(([[1.0, 10.0]], [1000.5]))
    (t, dev_t, off, values), = r.pull(1000.51)
    assert (t, dev_t, off) == (pytest.approx(0.5), 1000.5, 0.0)
    assert values == {"left_force_lb": pytest.approx(2.248), "right_force_lb": 1.0}
    inlet.chunks.append(([[1.0, 1.0]], [1003.0]))  # 2.5 s ahead of its arrival: a device clock that jumped
    with pytest.raises(LslStreamError, match="in the future"):
        r.pull(1000.52)
    r2, inlet2 = _reader()
    inlet2.chunks.append(([[1.0, 1.0], [1.0, 1.0]], [1000.5, 1000.0]))  # back by 0.5 s
    with pytest.raises(LslStreamError, match="went back by 500 ms"):
        r2.pull(1000.6)


def test_reader_forgets_samples_stamped_before_the_session_start() -> None:
    """A sample stamped before the start that reaches the inlet after its flush is not the session's: its negative
    session time made the runner's watchdog take it as the stream's last sample and fault at once."""
    r, inlet = _reader()  # the session started at LSL time 1000.0
    inlet.chunks.append(([[1.0, 1.0], [2.0, 2.0]], [999.5, 1000.01]))
    got = r.pull(1000.02)
    assert [round(t, 6) for t, *_ in got] == [0.01]

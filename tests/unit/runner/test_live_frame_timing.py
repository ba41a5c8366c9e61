"""A due live frame is made at the first tick that read samples (issue 19, sensor-to-socket): its newest sample is
then the one that tick read (at most a loop period old), not up to a stream period old."""

from __future__ import annotations

from dataclasses import replace

from backend.domain.devices.base import StationInfo
from sim_devices import presets
from sim_devices.bench_station.station import LOAD_CELLS, MOCAP, BenchStation
from sim_devices.stream_timing import StreamTiming
from tests.unit.protocols.helpers import run


def _device_check_preset() -> presets.Preset:
    return next(p for p in presets.all_presets() if "device_check" in p.protocols)


def test_live_frames_carry_the_sample_their_tick_read() -> None:
    preset = _device_check_preset()
    station = preset.make_station(1, {})
    rates = [s.rate_hz for s in station.info.streams]
    assert max(rates) <= 200.0  # the loop below runs 5 or more ticks per sample
    # 1 kHz loop on the fast clock, most ticks read no sample; a frame due every 5 ms of wall time, so the half
    # period a due frame waits for a sample tick (2.5 ms of wall) spans many sample ticks even on a loaded machine
    # (with a frame due every wall millisecond, a slow tick could end the 0.5 ms wait before a sample came)
    r, cap = run("device_check", station, {"tare_s": 0.5, "duration_s": 60.0, "control_rate_hz": 1000.0}, {},
                 live_fps=200.0)
    frames = [f for f in cap.frames() if f["state"] == "running" and f.get("sample_t_s") is not None]
    assert len(frames) >= 20
    ages_ms = sorted(1e3 * (f["t_s"] - f["sample_t_s"]) for f in frames)
    # the tick that read a sample is less than a period after its instant, and the time stamp jitters around the
    # instant (Gaussian, the declared SD: 6 SDs bound it); a frame made on a tick without samples held one up to a
    # stream period (5-17 ms) old, and half of them older than a few ms
    jitter_ms = 1e3 * max(s.timestamp_jitter_s for s in station.info.streams)
    assert ages_ms[-1] < 1.0 + 6.0 * jitter_ms, ages_ms[-5:]
    assert ages_ms[len(ages_ms) // 2] < 1.5, ages_ms


class _SlowBench(BenchStation):
    """The sensor bench with both streams at 1 Hz: far slower than the live rate."""

    info = StationInfo("slow_bench", "the sensor bench at 1 Hz", (replace(LOAD_CELLS, rate_hz=1.0),
                                                                     replace(MOCAP, rate_hz=1.0)), ())

    def __init__(self) -> None:
        super().__init__(1, dropout_p=0.0, marker_gap_p=0.0)
        self.timing = {name: StreamTiming(1.0, self.rng) for name in ("load_cells", "mocap")}


def test_a_station_slower_than_the_live_rate_still_gets_its_frames() -> None:
    """A due frame waits for a sample tick at most half a live period: with 1 Hz streams (at most 2 sample ticks
    a second) and a frame due every 0.1 ms of wall time, most frames are made without a sample (a wait without
    that bound, or one of 50 ms, would leave about one frame per sample tick here)."""
    station = _SlowBench()
    duration_s = 60.0
    r, cap = run("device_check", station, {"tare_s": 0.5, "duration_s": duration_s, "control_rate_hz": 1000.0}, {},
                 live_fps=10000.0)
    frames = [f for f in cap.frames() if f["state"] == "running"]
    sample_ticks_at_most = 2 * (duration_s + 1.0)
    assert len(frames) > 4 * sample_ticks_at_most, len(frames)

"""A due live frame is made at the first tick that read samples (issue 19, sensor-to-socket): its newest sample is
then the one that tick read (at most a loop period old), not up to a stream period old."""

from __future__ import annotations

from sim_devices import presets
from tests.unit.protocols.helpers import run


def _device_check_preset() -> presets.Preset:
    return next(p for p in presets.all_presets() if "device_check" in p.protocols)


def test_live_frames_carry_the_sample_their_tick_read() -> None:
    preset = _device_check_preset()
    station = preset.make_station(1, {})
    rates = [s.rate_hz for s in station.info.streams]
    assert max(rates) <= 200.0  # the loop below runs 5 or more ticks per sample
    # 1 kHz loop, a frame due every wall millisecond: on the fast clock, most ticks read no sample
    r, cap = run("device_check", station, {"tare_s": 0.5, "duration_s": 10.0, "control_rate_hz": 1000.0}, {},
                 live_fps=1000.0)
    frames = [f for f in cap.frames() if f["state"] == "running" and f.get("sample_t_s") is not None]
    assert len(frames) >= 20
    ages_ms = [1e3 * (f["t_s"] - f["sample_t_s"]) for f in frames]
    # the station's time stamps jitter around its sample instants (0.5 ms): the tick that read one is at most a
    # period and the jitter later; a frame made on a tick without samples held one up to a stream period old
    assert max(ages_ms) < 2.0, sorted(ages_ms)[-5:]

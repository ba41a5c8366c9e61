"""The LSL station's silence watchdog (``backend/drivers/lsl/watchdog.py``) on a scripted device and clock.

No LSL and no wall-clock timing: the inlets are fakes that hand out the samples a scripted device app has
stamped and delivered by the scripted time, and the test plays the runner's loop (a read every control period,
late ticks caught up at once, the supervisor's backstop watchdog on the scheduled tick time).  Issue 13: "A stream
silent beyond its watchdog ... faults the session ..., within two periods".
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

import pytest

import backend.drivers.lsl.station as station_mod
from backend.domain.runner.supervisor import SafetySupervisor
from backend.drivers.lsl.config import emulator_config
from backend.drivers.lsl.inlet import LslStreamError
from backend.drivers.lsl.station import LslStation
from sim_devices.bench_station.station import BENCH_INFO

CONTROL_S = 0.01  # the runner's loop at 100 Hz
T0 = 1000.0  # the LSL clock at the session start


class _Clock:
    now = T0


class _Device:
    """A device app's stream: samples stamped every ``1/rate`` s from T0, each available ``delay(stamp)`` after
    its stamp, none stamped at or after ``stop`` (a dropped stream or a dead app)."""

    def __init__(self, clock: _Clock, rate_hz: float, n_channels: int, delay: Callable[[float], float],
                 stop: float = float("inf")) -> None:
        self.clock, self.period, self.n = clock, 1.0 / rate_hz, n_channels
        self.delay, self.stop = delay, stop
        self.k = 0

    def pull_chunk(self, timeout: float = 0.0) -> tuple[list[list[float]], list[float]]:
        rows, stamps = [], []
        while True:
            ts = T0 + self.k * self.period
            if ts >= self.stop or ts + self.delay(ts) > self.clock.now:
                return rows, stamps
            rows.append([0.0] * self.n)
            stamps.append(ts)
            self.k += 1

    def time_correction(self, timeout: float = 0.0) -> float:
        return 0.0

    def flush(self) -> None:
        pass

    def close_stream(self) -> None:
        pass


def _station(monkeypatch: pytest.MonkeyPatch, clock: _Clock, devices: dict[str, _Device],
             **options: Any) -> LslStation:
    """An LSL station of kind ``bench`` whose inlets are ``devices`` (``load_cells``, ``mocap``, ``status``)."""
    monkeypatch.setattr(station_mod, "local_clock", lambda: clock.now)
    monkeypatch.setattr(station_mod, "resolve_all", lambda smaps, timeout: {m.spec.name: [object()] for m in smaps})

    def open_stream(smap: Any, timeout: float, found: Any = None) -> tuple[Any, Any]:
        chans = tuple(replace(c, index=i) for i, c in enumerate(smap.channels))
        return devices[smap.spec.name], chans

    monkeypatch.setattr(station_mod, "open_stream", open_stream)
    # the connection check's construction: no command outlets (this kind has no actuators anyway)
    return LslStation(emulator_config("bench", "scripted", options), BENCH_INFO, {}, strict=False)


def _devices(clock: _Clock, delay: Callable[[float], float] = lambda ts: 0.001,
             drop_load_cells_at: float = float("inf")) -> dict[str, _Device]:
    return {"load_cells": _Device(clock, 60.0, 2, delay, stop=drop_load_cells_at),
            "mocap": _Device(clock, 100.0, 12, delay), "status": _Device(clock, 20.0, 4, delay)}


def _run(st: LslStation, clock: _Clock, seconds: float,
         stall: tuple[float, float] | None = None) -> tuple[float, str] | None:
    """The runner's loop: tick k at ``k * CONTROL_S`` (a tick due inside ``stall = (from, to)`` wakes at ``to``,
    then the late ticks follow each other 0.1 ms apart); each reads the station and the supervisor observes.
    Returns the fault ``(session time, message)`` or None."""
    sup = SafetySupervisor(st.info, CONTROL_S)
    st.start(0.0)
    sup.start(0.0)
    woke = T0
    for k in range(1, round(seconds / CONTROL_S) + 1):
        t = k * CONTROL_S
        due = T0 + t
        if stall is not None and stall[0] <= due - T0 < stall[1]:
            due = T0 + stall[1]
        clock.now = max(due, woke + 1e-4)
        woke = clock.now
        try:
            samples = st.read(t, CONTROL_S)
        except LslStreamError as exc:
            return t, str(exc)
        fault = sup.observe(samples, t)
        if fault is not None:
            return t, fault.message
    return None


def test_a_dropped_60_hz_stream_faults_within_two_periods_and_a_control_period(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """With no transport allowance the fault comes within 2 periods + one control period of the last sample; with
    the default one, that allowance later.  (The old code, a fixed 50 ms in the supervisor, faulted 97 ms after it.)"""
    period = 1.0 / 60.0
    for transport_ms in (0.0, None):
        clock = _Clock()
        opts = {} if transport_ms is None else {"transport_ms": transport_ms}
        st = _station(monkeypatch, clock, _devices(clock, drop_load_cells_at=T0 + 1.0), **opts)
        got = _run(st, clock, 2.0)
        assert got is not None, "the dropped stream was not faulted"
        t, message = got
        last = (T0 + 59 * period) - T0  # the last sample stamped before the drop at 1.0 s
        allowance = st.opts.transport_ms * 1e-3
        assert "load_cells" in message and "silent" in message, message
        assert 2 * period + allowance < t - last <= 2 * period + allowance + CONTROL_S + 1e-9, (t - last, message)
        assert st.silence_limit_s("load_cells") == pytest.approx(2 * period + allowance)


def test_a_host_stall_is_not_a_silent_stream(monkeypatch: pytest.MonkeyPatch) -> None:
    """The host (and with it the device app) is held off 80 ms: the loop wakes late and the samples stamped during
    the stall arrive 3 ms after it ends, in a later drain.  No fault; the verdict was held."""
    clock = _Clock()
    stall = (1.0, 1.08)

    def delay(ts: float) -> float:  # stamped on time, pushed only once the device app runs again
        return max(0.001, T0 + stall[1] + 0.003 - ts) if T0 + stall[0] - 0.01 <= ts < T0 + stall[1] else 0.001

    st = _station(monkeypatch, clock, _devices(clock, delay))
    assert _run(st, clock, 1.5, stall=stall) is None
    assert st.watch.holds >= 1
    # a device that really stopped during the stall is still faulted once the host reads promptly again
    clock = _Clock()
    st = _station(monkeypatch, clock, _devices(clock, delay, drop_load_cells_at=T0 + 1.0))
    got = _run(st, clock, 1.5, stall=stall)
    assert got is not None and "load_cells" in got[1], got
    assert got[0] <= stall[1] + st.opts.transport_ms * 1e-3 + 2 * CONTROL_S, got


def test_a_late_delivery_burst_holds_the_verdict_for_one_more_drain(monkeypatch: pytest.MonkeyPatch) -> None:
    """The loop is on time, but the host takes in what the device app stamped from 1.00 s on only late: ``mocap``
    at 1.02 s, ``status`` at 1.03 s, ``load_cells`` at 1.034 s.  At the 1.03 s read ``load_cells`` is 47 ms old, past
    its 38 ms, but the status stream's late sample shows the device was sending on time: the verdict waits for the
    next drain, and ``load_cells``' samples are there."""
    clock = _Clock()

    def late(at: float) -> Callable[[float], float]:
        return lambda ts: T0 + at - ts if T0 + 1.0 <= ts < T0 + at else 0.001

    devices = {"load_cells": _Device(clock, 60.0, 2, late(1.034)), "mocap": _Device(clock, 100.0, 12, late(1.02)),
               "status": _Device(clock, 20.0, 4, late(1.03))}
    st = _station(monkeypatch, clock, devices, transport_ms=5.0)
    assert _run(st, clock, 1.5) is None
    assert st.watch.holds >= 1


def test_a_silent_status_stream_faults_after_the_device_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    devices = _devices(clock)
    devices["status"].stop = T0 + 0.5
    st = _station(monkeypatch, clock, devices, device_timeout_ms=250.0)
    got = _run(st, clock, 2.0)
    assert got is not None and "status stream silent" in got[1], got
    last = 0.5 - 0.05
    assert 0.25 < got[0] - last <= 0.25 + CONTROL_S + 1e-9, got

"""A live frame goes out at a tick that read samples (issue 19, the session hop of sensor-to-socket latency).

The frame was made at the first tick after the live period whatever that tick read; with a stream slower than the
loop (here 100 Hz under a 200 Hz loop) it was often a tick that read nothing, and its newest sample was up to a
stream period old.  Now it waits for the next tick that reads samples (one more live period at most).  The bench
station has no actuators: the newest sample of a frame is a sensor's (a commands stream would be stamped with every
tick's time)."""

from __future__ import annotations

import time as real_time
from typing import Any

from backend.domain.protocols.registry import default_registry
from backend.domain.runner import runner as runner_module
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import LiveDoc
from backend.domain.runner.runner import SessionRunner
from sim_devices.bench_station.station import BenchStation


class _SessionWallTime:
    """``time`` for the runner module whose ``monotonic`` is the session's time: the live period then counts in
    ticks, as it does on a realtime clock (under SimClock the wall clock would run at the speed of the CPU)."""

    def __init__(self) -> None:
        self.runner: Any = None

    def monotonic(self) -> float:
        return self.runner.t_s if self.runner is not None else 0.0

    def __getattr__(self, name: str) -> Any:
        return getattr(real_time, name)


def test_a_frame_goes_out_at_a_tick_that_read_a_sample(monkeypatch) -> None:  # noqa: ANN001
    fake = _SessionWallTime()
    monkeypatch.setattr(runner_module, "time", fake)
    d = default_registry().get("device_check")
    docs: list[Any] = []
    # loop 200 Hz (5 ms); load cells 60 Hz and markers 100 Hz: about a third of the ticks read nothing; live period
    # 0.9 ticks (the old rule made a frame at every tick)
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params({"tare_s": 0.5, "duration_s": 1.0}),
                      station=BenchStation(1), clock=SimClock(), subscribers=[docs.append], live_fps=1 / 0.0045)
    fake.runner = r
    r.run_blocking()
    frames = [doc for doc in docs if isinstance(doc, LiveDoc) and doc.state == "running"]
    assert len(frames) > 50
    for f in frames[1:]:
        assert f.sample_t_s is not None, f"frame at t={f.t_s} carries no new sample"
        # read at this tick: taken within its period (and the streams' jitter, 0.5 ms SD)
        assert f.t_s - f.sample_t_s < 0.005 + 0.002

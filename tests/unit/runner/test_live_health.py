"""The station's own stream health in the live frames (issue 13, "see per-stream health live"): a station whose
driver offers ``live_health()`` has it read on the loop thread at most once per ``LIVE_HEALTH_PERIOD_S`` of wall
time and sent as JSON in that frame (``station_health``); the other frames, and stations without it, carry none."""

from __future__ import annotations

import time

from backend.domain.devices.station_config import StreamHealth
from backend.domain.runner import runner as runner_module
from backend.domain.runner.documents import LiveDoc
from tests.unit.runner.motor_station import MotorStation
from tests.unit.runner.test_runner import make


class HealthStation(MotorStation):
    """The test motor station with a driver's ``live_health()`` that counts its calls."""

    def __init__(self) -> None:
        super().__init__(1)
        self.calls = 0

    def live_health(self) -> list[StreamHealth]:
        self.calls += 1
        return [StreamHealth(name="encoder", expected_rate_hz=100.0, measured_rate_hz=99.5, connected=True,
                             jitter_ms=0.2)]


def test_live_frames_carry_the_station_health_about_once_a_second(monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setattr(runner_module, "LIVE_HEALTH_PERIOD_S", 0.05)
    st = HealthStation()
    r, _, _, docs = make({"hold_s": 1.0}, station=st, live_fps=1000, max_duration_s=3.0)
    t0 = time.monotonic()
    r.run_blocking()
    wall = time.monotonic() - t0
    frames = [d for d in docs if isinstance(d, LiveDoc)]
    with_health = [f for f in frames if f.station_health is not None]
    assert with_health and with_health[0] is frames[0]  # the first frame has it
    (h,) = with_health[0].station_health or []
    assert (h["name"], h["measured_rate_hz"], h["jitter_ms"], h["connected"]) == ("encoder", 99.5, 0.2, True)
    assert "station_health" in with_health[0].to_json()
    assert st.calls == len(with_health) <= wall / 0.05 + 1  # at most one read per period
    assert len(frames) > 2 * len(with_health)  # the others carry none
    assert all("station_health" not in f.to_json() for f in frames if f.station_health is None)


def test_a_station_without_live_health_sends_none() -> None:
    r, _, _, docs = make({"hold_s": 1.0}, live_fps=1000, max_duration_s=1.0)
    r.run_blocking()
    assert all(d.station_health is None for d in docs if isinstance(d, LiveDoc))

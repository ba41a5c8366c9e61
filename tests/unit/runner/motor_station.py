"""A small simulated station with one actuator, for the runner's unit tests: a first-order motor (tau 50 ms)
whose speed is measured at 100 Hz with noise.  Every write is logged with its session time."""

from __future__ import annotations

import math
import threading
from typing import Mapping, Sequence

import numpy as np

from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, StationInfo, StreamSpec
from sim_devices.stream_timing import StreamTiming

INFO = StationInfo(
    "motor",
    "test motor",
    (StreamSpec("encoder", 100.0, (ChannelSpec("speed_rad_s", "rad/s", -100.0, 100.0),)),),
    (ActuatorSpec("voltage_v", "V", -12.0, 12.0, safe_value=0.0, max_rate_per_s=1000.0),),
)


class MotorStation:
    info = INFO

    def __init__(self, seed: int = 0, tau_s: float = 0.05, gain: float = 5.0) -> None:
        self.rng = np.random.default_rng(seed)
        self.timing = StreamTiming(100.0, self.rng, jitter_s=0.0)
        self.tau_s, self.gain = tau_s, gain
        self.speed = 0.0
        self.voltage = 0.0
        self._t = 0.0
        self.writes: list[tuple[float, float]] = []
        self.safe_times: list[float] = []
        self.lock = threading.Lock()

    def start(self, t_s: float) -> None:
        self.timing.start(t_s)
        self._t = t_s

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        with self.lock:
            dt = t_s - self._t
            if dt > 0:
                a = math.exp(-dt / self.tau_s)
                self.speed = a * self.speed + (1 - a) * self.gain * self.voltage
                self._t = t_s
            out = []
            for ts in self.timing.due(t_s):
                value = self.speed + float(self.rng.normal(0, 0.01))
                if self.timing.fault == "out_of_range":
                    value = 1e3
                out.append(Sample("encoder", ts, {"speed_rad_s": value}))
            return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        with self.lock:
            self.voltage = commands["voltage_v"]
            self.writes.append((t_s, self.voltage))

    def safe(self) -> None:
        with self.lock:
            self.voltage = 0.0
            self.safe_times.append(self._t)

    def stop(self) -> None:
        pass

    def inject_fault(self, stream: str, kind: str | None) -> None:
        self.timing.inject_fault(kind)

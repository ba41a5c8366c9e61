"""A simulated motor test rig, the station of the walk-through in ``docs/adding_a_protocol.md``.

A current-controlled DC motor turns a flywheel: ``J dw/dt = k_t i - b w - tau_c sign(w)`` (inertia ``J``, torque
constant ``k_t``, viscous friction ``b``, Coulomb friction ``tau_c``), with the current amplifier's first-order lag
(``tau_amp``).  An incremental encoder (1024 lines, speed from counts per 10 ms) gives the speed at 100 Hz with
quantisation, timing jitter and isolated dropouts (``StreamTiming``); a current sensor gives the amplifier's current.
Each seed draws the rig's parameters around their nominal values (a different rig, or the same one warmer), so a
protocol must measure what it relies on.  ``sim.truth()`` exposes the drawn parameters.
"""

from __future__ import annotations

import math
import threading
from typing import Mapping, Sequence

import numpy as np

from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.devices.sim_hooks import SimHooks
from sim_devices.stream_timing import StreamTiming

ENCODER_LINES = 1024
ENCODER_WINDOW_S = 0.01
INFO = StationInfo(
    "motor_rig",
    "Motor test rig (flywheel, encoder, current sensor)",
    (StreamSpec("encoder", 100.0, (ChannelSpec("speed_rad_s", "rad/s", -200.0, 200.0, role="measured"),
                                   ChannelSpec("current_a", "A", -10.0, 10.0, role="measured"))),),
    (ActuatorSpec("current_a", "A", -4.0, 4.0, safe_value=0.0, max_rate_per_s=200.0,
                  patient_channels=("encoder.current_a",), patient_limit=4.0, gain_per_unit=1.0,
                  one_sided=False),),
)


class MotorRigStation:
    info = INFO

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        r = self.rng
        self.j_kg_m2 = float(2.0e-3 * r.uniform(0.8, 1.25))
        self.kt_nm_a = float(0.05 * r.uniform(0.9, 1.1))
        self.b_nm_s = float(1.0e-3 * r.uniform(0.7, 1.4))
        self.coulomb_nm = float(2.0e-3 * r.uniform(0.5, 1.5))
        self.tau_amp_s = 0.002
        self.timing = StreamTiming(100.0, r, drift_ppm=float(r.normal(0, 30)), jitter_s=0.0003, dropout_p=0.002)
        self._w = 0.0
        self._i = 0.0
        self._i_cmd = 0.0
        self._t = 0.0
        self._lock = threading.Lock()
        self.sim = SimHooks(truth=self.truth)

    def start(self, t_s: float) -> None:
        self.timing.start(t_s)
        self._t = t_s

    def _advance(self, t_s: float) -> None:
        h = 0.0005  # 0.5 ms integration steps (explicit Euler on a 2-state model: stable well below 1/tau)
        while self._t < t_s - 1e-12:
            dt = min(h, t_s - self._t)
            self._i += dt / self.tau_amp_s * (self._i_cmd - self._i)
            friction = self.coulomb_nm * math.tanh(self._w / 0.05)  # smooth sign(w)
            self._w += dt / self.j_kg_m2 * (self.kt_nm_a * self._i - self.b_nm_s * self._w - friction)
            self._t += dt

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        out = []
        with self._lock:
            for ts in self.timing.due(t_s):
                self._advance(ts)
                counts = round(self._w * ENCODER_WINDOW_S * 4 * ENCODER_LINES / (2 * math.pi))
                speed = counts * 2 * math.pi / (4 * ENCODER_LINES * ENCODER_WINDOW_S)
                current = self._i + float(self.rng.normal(0.0, 0.01))
                out.append(Sample("encoder", ts, {"speed_rad_s": speed, "current_a": current}))
            self._advance(t_s)
        return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        with self._lock:
            self._i_cmd = float(commands.get("current_a", self._i_cmd))

    def safe(self) -> None:
        with self._lock:
            self._i_cmd = 0.0

    def stop(self) -> None:
        self.safe()

    def truth(self) -> dict[str, float]:
        return {"inertia_kg_m2": self.j_kg_m2, "torque_constant_nm_a": self.kt_nm_a,
                "viscous_friction_nm_s": self.b_nm_s, "coulomb_friction_nm": self.coulomb_nm,
                "time_constant_s": self.j_kg_m2 / self.b_nm_s, "static_gain_rad_s_a": self.kt_nm_a / self.b_nm_s}

"""A minimal stand-in for the gait-orthosis station: a subject who follows a displayed target work rate.

Used by the ``vo2_*`` presets only while the Lokomat simulator (``sim_devices.lokomat``) offers no station
factory (see ``presets.py``).  It models the inner loop of thesis Fig. 5.3 as a person, not as a recording:
the target shown on the biofeedback display (thesis 4.3.10) is followed after a reaction delay through a
first-order response of the subject's own speed, with a gain error, effort noise (an Ornstein-Uhlenbeck
process), fatigue that slowly lowers what the subject actually produces, and the subject's maximal work rate
as a ceiling.  It has no force or angle sensors: its one stream is the *estimated* active work rate as the
estimator of thesis 4.3 would deliver it (true work rate plus estimation error through the 1.2 rad/s low-pass
of 4.3.7), at 5 Hz like the thesis's Lokomat signals.

Interface: the same actuators as ``sim_devices.lokomat.station.LokomatStation`` -- ``gait_speed_m_s`` (0 =
standing in the harness, the rest phase), ``target_work_rate_w`` (0 = walk passively),
``estimate_work_rate_w`` and ``estimate_visible`` -- and the same ``show_target(target_w, estimate_visible,
estimate_w=None)``, so a protocol drives either station the same way; ``set_walking(bool)`` is a shortcut
for the speed.  ``truth()`` gives ``active_work_rate_w`` (the actual active work rate, W), ``walking``,
``gait_speed_m_s`` and the target.  The one stream differs: an estimate here, forces and angles there.
Protocols reach the truth through ``self.sim`` (``SimHooks``; ``truth_now``: ``active_work_rate_w``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.devices.sim_hooks import SimHooks
from sim_devices.stream_timing import FAULT_KINDS, StreamTiming

WORK_RATE_STREAM = "work_rate"
NOMINAL_SPEED_M_S = 0.5


class WorkRateFollowerStation:
    """A subject on a driven orthosis following a target work rate by biofeedback (see module doc)."""

    def __init__(
        self,
        seed: int,
        max_work_rate_w: float,
        *,
        reaction_delay_s: float = 1.2,
        response_tau_s: float = 2.5,
        gain_error_sd: float = 0.05,
        effort_noise_sd_w: float = 2.0,
        effort_noise_tau_s: float = 6.0,
        fatigue_per_min: float = 0.002,
        estimate_noise_sd_w: float = 1.5,
        rate_hz: float = 5.0,
        max_step_s: float = 0.2,
    ) -> None:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 5]))
        self._rng = rng
        self.max_work_rate_w = float(max_work_rate_w)
        self.reaction_delay_s = reaction_delay_s
        self.response_tau_s = response_tau_s
        #: this session's systematic gain error of the subject (over- or under-shooting the target)
        self.gain = float(1.0 + gain_error_sd * rng.standard_normal())
        self.effort_noise_sd_w = effort_noise_sd_w
        self.effort_noise_tau_s = effort_noise_tau_s
        self.fatigue_per_min = fatigue_per_min
        self.estimate_noise_sd_w = estimate_noise_sd_w
        self.max_step_s = max_step_s
        self._timing = StreamTiming(rate_hz, rng, drift_ppm=30.0, jitter_s=0.002, dropout_p=0.002)
        hi = 2.0 * self.max_work_rate_w + 50.0
        self.info = StationInfo(
            name="work_rate_follower",
            title="Driven gait orthosis with a subject following a target work rate (stand-in)",
            streams=(StreamSpec(WORK_RATE_STREAM, rate_hz, (ChannelSpec("work_rate_w", "W", -50.0, hi),)),),
            actuators=(
                ActuatorSpec("gait_speed_m_s", "m/s", 0.0, 0.9, 0.0, max_rate_per_s=0.1),
                ActuatorSpec("target_work_rate_w", "W", 0.0, 500.0, 0.0),
                ActuatorSpec("estimate_work_rate_w", "W", -200.0, 500.0, 0.0),
                ActuatorSpec("estimate_visible", "1", 0.0, 1.0, 0.0),
            ),
        )
        self._fault: str | None = None
        self._last = 0.0
        self.reset()
        #: the typed simulator hooks (RunContext.sim)
        self.sim = SimHooks(truth=self.truth, truth_now=self.truth_now)

    def reset(self) -> None:
        self._t = 0.0
        self.target_w: float | None = None
        self.estimate_visible = True
        self.gait_speed_m_s = 0.0
        self.estimate_shown_w = 0.0
        self._targets: deque[tuple[float, float]] = deque()
        self._seen_target = 0.0
        self.work_rate_w = 0.0
        self._actual = 0.0
        self._noise = 0.0
        self._estimate = 0.0
        self._active_s = 0.0

    # -- commands from the protocol ---------------------------------------------------------------------
    @property
    def walking(self) -> bool:
        return self.gait_speed_m_s > 0.05

    def show_target(
        self, target_w: float | None, estimate_visible: bool = True, estimate_w: float | None = None
    ) -> None:
        """Show ``target_w`` (W) on the patient display (``None`` or 0: no target, walk passively)."""
        self.target_w = None if not target_w else max(0.0, float(target_w))
        self.estimate_visible = bool(estimate_visible)
        if estimate_w is not None:
            self.estimate_shown_w = float(estimate_w)
        value = 0.0 if self.target_w is None else self.target_w
        if not self._targets or self._targets[-1][1] != value:
            self._targets.append((self._t, value))

    def set_walking(self, walking: bool) -> None:
        self.gait_speed_m_s = NOMINAL_SPEED_M_S if walking else 0.0

    # -- Station Protocol -------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        self.reset()
        self._t = t_s
        self._timing.start(t_s)

    def _step(self, dt: float) -> None:
        t = self._t + dt
        while self._targets and self._targets[0][0] <= t - self.reaction_delay_s:
            self._seen_target = self._targets.popleft()[1]
        a = math.exp(-dt / self.effort_noise_tau_s)
        self._noise = a * self._noise + self.effort_noise_sd_w * math.sqrt(1 - a * a) * float(
            self._rng.standard_normal()
        )
        if self.walking and self._seen_target > 0.0:
            self._active_s += dt
            fatigue = max(0.5, 1.0 - self.fatigue_per_min * self._active_s / 60.0)
            ceiling = self.max_work_rate_w * fatigue
            aim = min(ceiling, self.gain * self._seen_target)
            noise = self._noise
        else:
            aim, noise = 0.0, 0.3 * self._noise  # passive: small involuntary contributions only
        k = 1.0 - math.exp(-dt / self.response_tau_s)
        self.work_rate_w += k * (aim - self.work_rate_w)
        self._actual = max(0.0, self.work_rate_w + noise) if self.walking else 0.0
        # the estimate: true work rate plus estimation error, through the 1.2 rad/s low-pass (thesis 4.3.7)
        meas = self._actual + self.estimate_noise_sd_w * float(self._rng.standard_normal())
        self._estimate += (1.0 - math.exp(-1.2 * dt)) * (meas - self._estimate)
        self._t = t

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        out: list[Sample] = []
        while self._t < t_s - 1e-12:
            dt = min(self.max_step_s, t_s - self._t)
            self._step(dt)
            for ts in self._timing.due(self._t):
                if self._fault == "stuck":
                    v = self._last
                elif self._fault == "out_of_range":
                    v = 1e6
                else:
                    v = self._estimate
                    self._last = v
                out.append(Sample(WORK_RATE_STREAM, ts, {"work_rate_w": v}))
        return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        unknown = set(commands) - {a.name for a in self.info.actuators}
        if unknown:
            raise ValueError(f"unknown actuator(s) {sorted(unknown)}")
        if "gait_speed_m_s" in commands:
            self.gait_speed_m_s = min(0.9, max(0.0, float(commands["gait_speed_m_s"])))
        if {"target_work_rate_w", "estimate_visible", "estimate_work_rate_w"} & set(commands):
            self.show_target(
                commands.get("target_work_rate_w", self.target_w or 0.0),
                bool(commands.get("estimate_visible", 1.0 if self.estimate_visible else 0.0) >= 0.5),
                commands.get("estimate_work_rate_w"),
            )

    def safe(self) -> None:
        """E-stop: the orthosis stops and the target disappears."""
        self.gait_speed_m_s = 0.0
        self.show_target(None)

    def stop(self) -> None:
        self.safe()

    def inject_fault(self, stream_name: str, kind: str | None) -> None:
        self.info.stream(stream_name)
        if kind is not None and kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; one of {FAULT_KINDS}")
        self._fault = kind
        self._timing.inject_fault("silent" if kind == "silent" else None)

    # -- ground truth ------------------------------------------------------------------------------------
    def actual_work_rate_w(self, t_s: float | None = None) -> float:
        """The subject's actual active work rate now (W): what the gas analyser's subject metabolises."""
        return self._actual

    def truth_now(self) -> dict[str, Any]:
        """The subject's true active work rate now (W)."""
        return {"active_work_rate_w": self._actual}

    def truth(self) -> dict[str, Any]:
        return {
            "active_work_rate_w": self.actual_work_rate_w(),
            "walking": self.walking,
            "gait_speed_m_s": self.gait_speed_m_s,
            "target_w": self.target_w,
            "max_work_rate_w": self.max_work_rate_w,
            "gain": self.gain,
        }

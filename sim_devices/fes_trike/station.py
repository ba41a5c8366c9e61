"""The simulated paediatric FES trike (thesis 3.3.1): trike, trainer, hub motor, crank encoder, stimulator.

**Units of eq. 3.1.**  The thesis identifies ``y = 213.4 q^-2 / (1 - 0.7456 q^-1) u`` at 0.2 s (static gain
213.4 / (1 - 0.7456) = 839).  With ``u`` the throttle in **V** (0-5 V, thesis 3.3.3) the gain is physical
when ``y`` is the cadence in **mrad/s**: 839 mrad/s per V is 8.0 rpm per V, so the empty trike turns at about
35-38 rpm at full throttle and the 0-5 V range spans the cadences of children's FES cycling (the ramp test
of Fig. 3.11 runs into saturation).  In deg/s the same number would be 140 rpm per V (700 rpm at 5 V), in
rpm absurd.  The protocols therefore use ``y = 1000 * cadence_rad_s`` (mrad/s) for the model.

**Mechanics at the crank** (a fixed-gear trike: the crank, chain, wheel, hub motor and the trainer's flywheel
turn together; every inertia and torque below is reflected to the crank)::

    (J + J_legs(theta)) domega/dt = tau_motor + tau_rider - tau_friction(omega) - tau_trainer(omega)
                                    - 1/2 J_legs'(theta) omega^2 + tau_noise + tau_push

* ``tau_friction = c tanh(omega / 0.1) + b omega`` (Coulomb and viscous, bearings and chain), with a small
  crank-angle ripple;
* the magnetic trainer: ``tau_trainer = level * k_tr omega / (1 + omega / omega_tr)`` (eddy-current braking,
  linear at low speed, flattening at high speed); ``level`` is the actuator ``trainer_level`` (1-10), level 1
  (its lightest, and its safe value) the identification setting;
* the hub motor (24 V / 200 W): the throttle voltage passes the controller's dead time and first-order lag,
  then ``tau_motor = max(0, k_u (u_lag - u_dead) - k_e omega)``: torque set by the throttle, falling with
  speed (back-EMF), and **never negative** (the motor can accelerate, not brake);
* ``tau_noise``: filtered random torque (chain, tyre, the rider's unmodelled motion).

The nominal values were calibrated (``tests/unit/sim/test_fes_trike.py``) so that identifying the empty trike
with a PRBS at 0.2 s gives eq. 3.1 and the shape of Table 3.1: the throttle's dead time and lag plus the
encoder's 0.1 s speed window add about one sample of delay to the ZOH's one, so ``k = 2`` is the best delay of
a first-order model, and a second pole captures the lag (arx211 beats arx212, as in the thesis).  Not
reproduced: arx111 and arx113 fit about 73 % and 66 % (thesis 81.0 and 78.0), and the delay-3 models of second
and higher order fit far worse than the thesis's 63.7-70.8 % (below 30 %, some unstable): our trike's delay is a
lag, not a dead time, and the thesis's recording is not available to say what else it held.  Each seed
draws the trike's parameters around those values (a different build, tyre pressure, chain tension).

**Sensors and actuators.**  The crank encoder (4096 counts per revolution) streams the quantised crank angle
and the cadence (counts over the last 0.1 s) at 50 Hz; a crank torque sensor streams the rider's torque.  The
stimulator (``backend.domain.control.fes_stimulation``: current and pulse width per muscle and leg) streams
what it delivers at 50 Hz, the channels the supervisor's governor reads.  The stimulator has its own keep-alive:
a channel not refreshed for 100 ms delivers nothing.  ``sim.truth()`` exposes the drawn parameters, the rider's
fitness, spasms and dose; ``sim.truth_now()`` the instantaneous torques.
"""

from __future__ import annotations

import math
import threading
from dataclasses import asdict, dataclass
from typing import Any, Mapping, Sequence, cast

import numpy as np

from backend.domain.control.fes_stimulation import (
    DEVICE_MAX_CURRENT_MA,
    DEVICE_MAX_PULSE_WIDTH_US,
    STIM_FREQUENCY_HZ,
    channels,
    current_actuator,
    pulse_width_actuator,
)
from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, Side, StationInfo, StreamSpec
from backend.domain.devices.sim_hooks import SimHooks
from sim_devices.fes_trike.rider import N_TABLE, Rider, RiderParams
from sim_devices.stream_timing import StreamTiming

STATION_KIND = "fes_trike"
ENCODER_COUNTS = 4096
ENCODER_HZ = 50.0
SPEED_WINDOW_S = 0.1
KEEPALIVE_S = 0.1
BOX_JITTER_S = 0.0008
DT_S = 0.002


def _stim_actuators() -> tuple[ActuatorSpec, ...]:
    out = []
    for m, s in channels():
        out.append(ActuatorSpec(current_actuator(m, s), "mA", 0.0, DEVICE_MAX_CURRENT_MA, safe_value=0.0,
                                patient_channels=(f"stim.{m}_{s}_ma",), patient_limit=DEVICE_MAX_CURRENT_MA,
                                gain_per_unit=1.0, one_sided=True, side=cast(Side, s)))
        out.append(ActuatorSpec(pulse_width_actuator(m, s), "us", 0.0, DEVICE_MAX_PULSE_WIDTH_US, safe_value=0.0,
                                patient_channels=(f"stim.{m}_{s}_us",), patient_limit=DEVICE_MAX_PULSE_WIDTH_US,
                                gain_per_unit=1.0, one_sided=True, side=cast(Side, s)))
    return tuple(out)


INFO = StationInfo(
    STATION_KIND,
    "Paediatric FES trike (hub motor, trainer, crank encoder, torque sensor, stimulator)",
    (
        StreamSpec("crank", ENCODER_HZ, (
            ChannelSpec("crank_angle_deg", "deg", 0.0, 360.0),
            ChannelSpec("cadence_rpm", "rpm", -200.0, 200.0),
            ChannelSpec("rider_torque_nm", "N m", -100.0, 100.0),
        )),
        StreamSpec("stim", ENCODER_HZ, tuple(
            ChannelSpec(f"{m}_{s}_{unit}", unit.replace("ma", "mA"), 0.0, hi, side=cast(Side, s), role="status")
            for m, s in channels() for unit, hi in (("ma", DEVICE_MAX_CURRENT_MA), ("us", DEVICE_MAX_PULSE_WIDTH_US))
        )),
    ),
    (ActuatorSpec("throttle_v", "V", 0.0, 5.0, safe_value=0.0, max_rate_per_s=50.0, one_sided=True),
     # the magnetic trainer's resistance setting: level 1 is its lightest (the identification setting)
     ActuatorSpec("trainer_level", "", 1.0, 10.0, safe_value=1.0, one_sided=True),
     *_stim_actuators()),
)


@dataclass(frozen=True)
class TrikeParams:
    """The empty trike at the crank (nominal values: the calibration of the module docstring)."""

    inertia_kg_m2: float = 1.2
    coulomb_nm: float = 0.35
    viscous_nms: float = 0.30
    trainer_nms: float = 1.0         # k_tr at level 1
    trainer_level: float = 1.0
    trainer_omega_rad_s: float = 30.0
    motor_nm_per_v: float = 1.81
    motor_dead_v: float = 0.1
    back_emf_nms: float = 0.84
    throttle_lag_s: float = 0.15
    dead_time_s: float = 0.01
    noise_nm: float = 0.05
    noise_corner_hz: float = 1.0
    ripple_nm: float = 0.1
    torque_sensor_noise_nm: float = 0.15


def draw_trike(rng: np.random.Generator, base: TrikeParams | None = None) -> TrikeParams:
    """A trike around ``base``: inertia and motor gain +-4 %, frictions +-15 %, lags +-10 %."""
    b = base or TrikeParams()

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi))

    return TrikeParams(
        inertia_kg_m2=b.inertia_kg_m2 * u(0.96, 1.04), coulomb_nm=b.coulomb_nm * u(0.85, 1.15),
        viscous_nms=b.viscous_nms * u(0.85, 1.15), trainer_nms=b.trainer_nms * u(0.95, 1.05),
        trainer_level=b.trainer_level, trainer_omega_rad_s=b.trainer_omega_rad_s,
        motor_nm_per_v=b.motor_nm_per_v * u(0.96, 1.04), motor_dead_v=b.motor_dead_v,
        back_emf_nms=b.back_emf_nms * u(0.95, 1.05), throttle_lag_s=b.throttle_lag_s * u(0.9, 1.1),
        dead_time_s=b.dead_time_s * u(0.9, 1.1), noise_nm=b.noise_nm, noise_corner_hz=b.noise_corner_hz,
        ripple_nm=b.ripple_nm, torque_sensor_noise_nm=b.torque_sensor_noise_nm)


class FesTrikeStation:
    """The simulated trike; ``rider=None`` is the empty trike of the thesis's identification."""

    info = INFO

    def __init__(self, seed: int, trike: TrikeParams | None = None, rider: RiderParams | None = None,
                 *, vary: bool = True, timing: bool = True) -> None:
        self.rng = np.random.default_rng(seed)
        r = self.rng
        self.trike = draw_trike(r, trike) if vary else (trike or TrikeParams())
        self.rider = Rider(rider, np.random.default_rng(seed + 7919)) if rider is not None else None
        self.timing = StreamTiming(ENCODER_HZ, r, drift_ppm=float(r.normal(0, 30)), jitter_s=0.0005,
                                   dropout_p=0.002 if timing else 0.0)
        self.stim_timing = StreamTiming(ENCODER_HZ, np.random.default_rng(seed + 31), jitter_s=0.0003)
        self._t = 0.0
        self._theta = float(r.uniform(0, 2 * math.pi))
        self._omega = 0.0
        self._u_cmd = 0.0
        self._u_lag = 0.0
        self._u_hist: list[tuple[float, float]] = [(0.0, 0.0)]
        self._noise = 0.0
        self._push: list[tuple[float, float, float]] = []  # (t0, t1, N m)
        self._counts_hist: list[tuple[float, int]] = []
        self._stim_cmd: dict[tuple[str, str], list[float]] = {k: [0.0, 0.0] for k in channels()}
        self._stim_written_t = -1.0
        self._tau_motor = 0.0
        self._tau_rider = 0.0
        self._trainer_level = self.trike.trainer_level
        self._lock = threading.Lock()
        #: a fault to inject into the crank stream ("silent": no samples; "nan_angle": the angle invalid), for
        #: the safety tests
        self.crank_fault: str | None = None
        self.sim = SimHooks(truth=self.truth, truth_now=self.truth_now)

    # -- the simulator's own hooks (tests, presets) ---------------------------------------------------------
    def push(self, t0_s: float, duration_s: float, torque_nm: float) -> None:
        """An accelerating torque applied by hand at the crank (thesis Fig. 3.11's disturbance test); listed in
        ``truth()['pushes']`` so that results can score the rejection."""
        with self._lock:
            self._push.append((t0_s, t0_s + duration_s, torque_nm))

    # -- Station --------------------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        self.timing.start(t_s)
        self.stim_timing.start(t_s)
        self._t = t_s
        self._u_hist = [(t_s, 0.0)]

    def _delivered(self, t_s: float) -> dict[tuple[str, str], tuple[float, float]]:
        if t_s - self._stim_written_t > KEEPALIVE_S:  # the stimulator's own keep-alive
            return {k: (0.0, 0.0) for k in self._stim_cmd}
        return {k: (v[0], v[1]) if v[0] > 0 and v[1] > 0 else (0.0, 0.0) for k, v in self._stim_cmd.items()}

    def _throttle_at(self, t_s: float) -> float:
        """The throttle command as the motor controller sees it after its dead time."""
        hist = self._u_hist
        target = t_s - self.trike.dead_time_s
        while len(hist) > 1 and hist[1][0] <= target:
            hist.pop(0)
        return hist[0][1] if hist[0][0] <= target or len(hist) == 1 else 0.0

    def _advance(self, t_s: float) -> None:
        p = self.trike
        j0 = p.inertia_kg_m2
        rider = self.rider
        a_noise = math.exp(-2 * math.pi * p.noise_corner_hz * DT_S)
        s_noise = p.noise_nm * math.sqrt(1 - a_noise * a_noise)
        two_pi = 2 * math.pi
        charge: dict[tuple[str, str], float] = {}
        delivered = self._delivered(self._t)
        if rider is not None:
            rider.stimulate(self._t, delivered)
            charge = {k: c * w * STIM_FREQUENCY_HZ for k, (c, w) in delivered.items()}
            rider.advance_muscles(self._t, t_s - self._t, charge)
        while self._t < t_s - 1e-12:
            dt = min(DT_S, t_s - self._t)
            u_d = self._throttle_at(self._t)
            self._u_lag += dt / p.throttle_lag_s * (u_d - self._u_lag)
            w = self._omega
            tau_m = max(0.0, p.motor_nm_per_v * max(self._u_lag - p.motor_dead_v, 0.0) - p.back_emf_nms * w)
            fric = p.coulomb_nm * math.tanh(w / 0.1) + p.viscous_nms * w \
                + p.ripple_nm * math.sin(2 * self._theta) * (1.0 if w > 0.05 else 0.0)
            trainer = self._trainer_level * p.trainer_nms * w / (1.0 + abs(w) / p.trainer_omega_rad_s)
            self._noise = a_noise * self._noise + s_noise * float(self.rng.standard_normal())
            push = sum(tq for t0, t1, tq in self._push if t0 <= self._t < t1)
            j, coriolis, tau_r = j0, 0.0, 0.0
            if rider is not None:
                idx = int(self._theta / two_pi * N_TABLE) % N_TABLE
                jl, djl = rider.inertia(idx)
                j += jl
                coriolis = 0.5 * djl * w * w
                tau_r = rider.step(self._t, dt, idx, w)
            self._tau_motor, self._tau_rider = tau_m, tau_r
            self._omega = w + dt * (tau_m + tau_r - fric - trainer - coriolis + self._noise + push) / j
            self._theta = (self._theta + dt * self._omega) % two_pi
            self._t += dt

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        out: list[Sample] = []
        with self._lock:
            for ts in self.timing.due(t_s):
                self._advance(ts)
                counts = int(self._theta / (2 * math.pi) * ENCODER_COUNTS)
                total = self._unwrapped_counts(ts, counts)
                angle = counts * 360.0 / ENCODER_COUNTS
                cadence = self._cadence_rpm(total)
                torque = self._tau_rider + float(self.rng.normal(0.0, self.trike.torque_sensor_noise_nm))
                if self.crank_fault == "silent":
                    continue
                if self.crank_fault == "nan_angle":
                    angle = math.nan
                out.append(Sample("crank", ts, {"crank_angle_deg": angle, "cadence_rpm": cadence,
                                                "rider_torque_nm": torque}))
            for ts in self.stim_timing.due(t_s):
                self._advance(ts)
                d = self._delivered(ts)
                vals: dict[str, float] = {}
                for (m, s), (c, w) in d.items():
                    vals[f"{m}_{s}_ma"] = c
                    vals[f"{m}_{s}_us"] = w
                out.append(Sample("stim", ts, vals))
            self._advance(t_s)
        out.sort(key=lambda smp: smp.t_s)
        return out

    def _unwrapped_counts(self, ts: float, counts: int) -> int:
        hist = self._counts_hist
        if not hist:
            total = counts
        else:
            prev = hist[-1][1]
            d = (counts - prev) % ENCODER_COUNTS
            if d > ENCODER_COUNTS // 2:
                d -= ENCODER_COUNTS
            total = prev + d
        # the interface box stamps its counts with its own jittery clock (USB polling): the speed window's
        # length is known only to ``BOX_JITTER_S``, the cadence's noise (about 1 % at 0.1 s)
        hist.append((ts + float(self.rng.normal(0.0, BOX_JITTER_S)), total))
        while len(hist) > 2 and hist[1][0] <= ts - SPEED_WINDOW_S - 1e-9:
            hist.pop(0)
        return total

    def _cadence_rpm(self, total: int) -> float:
        t0, c0 = self._counts_hist[0]
        t1 = self._counts_hist[-1][0]
        if t1 - t0 <= 0.5 * SPEED_WINDOW_S:
            return 0.0
        return (total - c0) / ENCODER_COUNTS / (t1 - t0) * 60.0

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        with self._lock:
            if "throttle_v" in commands:
                u = min(max(float(commands["throttle_v"]), 0.0), 5.0)
                if u != self._u_cmd:
                    self._u_cmd = u
                    self._u_hist.append((t_s, u))
            if "trainer_level" in commands:
                self._trainer_level = min(max(float(commands["trainer_level"]), 1.0), 10.0)
            wrote = False
            for m, s in channels():
                c, w = current_actuator(m, s), pulse_width_actuator(m, s)
                if c in commands:
                    self._stim_cmd[(m, s)][0] = min(max(float(commands[c]), 0.0), DEVICE_MAX_CURRENT_MA)
                    wrote = True
                if w in commands:
                    self._stim_cmd[(m, s)][1] = min(max(float(commands[w]), 0.0), DEVICE_MAX_PULSE_WIDTH_US)
                    wrote = True
            if wrote:
                self._stim_written_t = t_s

    def safe(self) -> None:
        with self._lock:
            self._u_cmd = 0.0
            self._u_hist.append((self._t, 0.0))
            for v in self._stim_cmd.values():
                v[0] = v[1] = 0.0

    def stop(self) -> None:
        self.safe()

    # -- truth ------------------------------------------------------------------------------------------------
    def truth(self) -> dict[str, Any]:
        p = self.trike
        b_lin = p.viscous_nms + p.trainer_level * p.trainer_nms + p.back_emf_nms
        out: dict[str, Any] = {
            "trike": asdict(p),
            "linear_gain_mrad_s_per_v": round(1000.0 * p.motor_nm_per_v / b_lin, 2),
            "mechanical_time_constant_s": round(p.inertia_kg_m2 / b_lin, 4),
            "pushes": [{"t_s": t0, "duration_s": round(t1 - t0, 6), "torque_nm": tq} for t0, t1, tq in self._push],
        }
        if self.rider is not None:
            out["rider"] = {"params": {k: v for k, v in asdict(self.rider.p).items()}, **self.rider.truth()}
        return out

    def truth_now(self) -> dict[str, Any]:
        out: dict[str, Any] = {"motor_torque_nm": self._tau_motor, "rider_torque_nm": self._tau_rider,
                               "cadence_rad_s": self._omega}
        if self.rider is not None:
            out["muscle_torque_nm"] = self.rider.muscle_torque_nm
            out["fitness_mean"] = float(np.mean(list(self.rider.fitness.values())))
        return out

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


#: (channel, current actuator, pulse-width actuator) of every stimulation channel, for ``write``
_STIM_NAMES = tuple((k, current_actuator(*k), pulse_width_actuator(*k)) for k in channels())
#: what a silent stimulator delivers (the keep-alive expired), and its charge (read-only)
_NO_STIM: dict[tuple[str, str], tuple[float, float]] = {k: (0.0, 0.0) for k in channels()}
_NO_CHARGE: dict[tuple[str, str], float] = {k: 0.0 for k in channels()}
#: the ``stim`` stream's channels, current then pulse width per channel (``channels()`` order)
_STIM_CHANNELS = tuple(f"{m}_{s}_{unit}" for m, s in channels() for unit in ("ma", "us"))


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
        self._stim_version = 0           # bumped by every change of a stimulation command
        self._delivered_version = -1
        self._delivered_now: dict[tuple[str, str], tuple[float, float]] = {}
        self._charge_now: dict[tuple[str, str], float] = {}
        self._stim_values_of: object = None
        self._stim_values: tuple[float, ...] = ()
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
        """What the stimulator delivers per channel (read-only: the dict is cached until the next change of a
        command, ``write``/``safe``, since it is asked for several times per tick)."""
        if t_s - self._stim_written_t > KEEPALIVE_S:  # the stimulator's own keep-alive
            return _NO_STIM
        if self._delivered_version != self._stim_version:
            self._delivered_version = self._stim_version
            self._delivered_now = {k: (v[0], v[1]) if v[0] > 0 and v[1] > 0 else (0.0, 0.0)
                                   for k, v in self._stim_cmd.items()}
            self._charge_now = {k: c * w * STIM_FREQUENCY_HZ for k, (c, w) in self._delivered_now.items()}
        return self._delivered_now

    def _charge(self, delivered: dict[tuple[str, str], tuple[float, float]]) -> dict[tuple[str, str], float]:
        """The charge rate per channel of ``delivered`` (``_delivered``'s dict): current x width x frequency."""
        return _NO_CHARGE if delivered is _NO_STIM else self._charge_now

    def _advance(self, t_s: float) -> None:
        """Integrate the crank from ``self._t`` to ``t_s`` in steps of ``DT_S`` (explicit Euler).

        Written for speed (it runs 500 times per simulated second): the loop's state and constants are locals,
        the throttle's dead-time queue (``_throttle_at``) is inlined, and every expression keeps the operations
        and their order of the plain form, so the trajectory is the same to the bit
        (``tests/unit/sim/test_fes_trike.py::test_advance_matches_the_reference_loop``)."""
        p = self.trike
        rider = self.rider
        t = self._t
        if rider is not None:
            delivered = self._delivered(t)
            rider.stimulate(t, delivered)
            rider.advance_muscles(t, t_s - t, self._charge(delivered))
        end = t_s - 1e-12
        if not t < end:
            return
        j0 = p.inertia_kg_m2
        a_noise = math.exp(-2 * math.pi * p.noise_corner_hz * DT_S)
        s_noise = p.noise_nm * math.sqrt(1 - a_noise * a_noise)
        two_pi = 2 * math.pi
        lag_s, dead_v, k_u, k_e = p.throttle_lag_s, p.motor_dead_v, p.motor_nm_per_v, p.back_emf_nms
        coulomb, viscous, ripple = p.coulomb_nm, p.viscous_nms, p.ripple_nm
        level, k_tr, w_tr = self._trainer_level, p.trainer_nms, p.trainer_omega_rad_s
        dead_time = p.dead_time_s
        hist = self._u_hist
        pushes = self._push
        normal = self.rng.standard_normal
        tanh, sin = math.tanh, math.sin
        u_lag, w, theta, noise = self._u_lag, self._omega, self._theta, self._noise
        tau_m = tau_r = 0.0
        if rider is not None:
            rider_step, j_tab, dj_tab = rider.step, rider.inertia_table, rider.dinertia_table
        # the throttle queue's head, and when its next entry takes over (hist changes only in write/safe)
        h0_t, h0_u = hist[0]
        single = len(hist) == 1
        next_t = math.inf if single else hist[1][0]
        while t < end:
            dt = t_s - t
            if dt > DT_S:
                dt = DT_S
            target = t - dead_time      # the throttle after the motor controller's dead time
            if next_t <= target:
                while len(hist) > 1 and hist[1][0] <= target:
                    hist.pop(0)
                h0_t, h0_u = hist[0]
                single = len(hist) == 1
                next_t = math.inf if single else hist[1][0]
            u_d = h0_u if h0_t <= target or single else 0.0
            u_lag += dt / lag_s * (u_d - u_lag)
            x = u_lag - dead_v
            x = k_u * (0.0 if x < 0.0 else x) - k_e * w       # max(0, k_u max(u - u_dead, 0) - k_e w)
            tau_m = x if x > 0.0 else 0.0
            fric = coulomb * tanh(w / 0.1) + viscous * w
            if w > 0.05:                                       # the ripple is 0 below 0.05 rad/s
                fric += ripple * sin(2 * theta)
            trainer = level * k_tr * w / (1.0 + abs(w) / w_tr)
            noise = a_noise * noise + s_noise * normal()
            push = sum(tq for t0, t1, tq in pushes if t0 <= t < t1) if pushes else 0
            if rider is not None:
                idx = int(theta / two_pi * N_TABLE) % N_TABLE
                tau_r = rider_step(t, dt, idx, w)
                w = w + dt * (tau_m + tau_r - fric - trainer - 0.5 * dj_tab[idx] * w * w + noise + push) \
                    / (j0 + j_tab[idx])
            else:
                w = w + dt * (tau_m + 0.0 - fric - trainer - 0.0 + noise + push) / j0
            theta = (theta + dt * w) % two_pi
            t += dt
        self._t, self._u_lag, self._omega, self._theta, self._noise = t, u_lag, w, theta, noise
        self._tau_motor, self._tau_rider = tau_m, tau_r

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
                if d is not self._stim_values_of:  # the channels' values of this pattern, in the stream's order
                    self._stim_values_of = d
                    self._stim_values = tuple(v for key in self._stim_cmd for v in d[key])
                out.append(Sample("stim", ts, dict(zip(_STIM_CHANNELS, self._stim_values))))
            self._advance(t_s)
        if len(out) > 1:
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
            for key, c, w in _STIM_NAMES:
                cmd = self._stim_cmd[key]
                if c in commands:
                    v = min(max(float(commands[c]), 0.0), DEVICE_MAX_CURRENT_MA)
                    if v != cmd[0]:
                        cmd[0] = v
                        self._stim_version += 1
                    wrote = True
                if w in commands:
                    v = min(max(float(commands[w]), 0.0), DEVICE_MAX_PULSE_WIDTH_US)
                    if v != cmd[1]:
                        cmd[1] = v
                        self._stim_version += 1
                    wrote = True
            if wrote:
                self._stim_written_t = t_s

    def safe(self) -> None:
        with self._lock:
            self._u_cmd = 0.0
            self._u_hist.append((self._t, 0.0))
            for v in self._stim_cmd.values():
                v[0] = v[1] = 0.0
            self._stim_version += 1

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

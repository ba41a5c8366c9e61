"""Simulated stance-control knee-ankle-foot orthosis (SCKAFO paper: HosseinNia et al.), both legs.

Per leg:

* **four planar (pressure) sensors** under the foot (MotionLab MA153 class; PS1 heel ... PS4 toe), in N: each
  sensor's load is its share of the leg's weight when in contact (per-sensor gain 0.6-1.4, drawn per seed), a
  preload from the shoe when not (0-25 N, drawn), a first-order settling (8 ms), noise (2 N sd) and contact
  bounce (a short release 5-20 ms after 30 % of contacts).  A fault mode per sensor (``inject_sensor_fault``):
  ``"dead"`` (reads 0) or ``"stuck"`` (reads a full load);
* **knee and ankle encoders**, 4096 CPR (the paper's Avago AEDA 3300), quantised;
* **the knee motor with the orthosis as its load**: the full 5-state model of Table 3 (``state_space`` in
  ``backend/domain/design/sckafo_model.py``: armature current, motor speed and angle, link speed and angle),
  input the armature voltage, discretised exactly (zero-order hold, matrix exponential) at 1 ms, with the leg's
  knee torque as a second input on the link.  The paper's model has no gear ratio (its output is the link); the
  leg's torque at the knee enters the link divided by an effective reduction ``N_GEAR = 100`` (GP 42 C class):
  an assumption of this simulator, stated.  So the motor's assistance at the knee is ``N_GEAR Kt i``
  (0.18 N m/kg x 70 kg = 12.6 N m at 5.0 A);
* **the motor current** (the model's armature current, 20 mA noise);
* **the stance lock** (NEURO TRONIC W class): commanded 0/1, engages or releases 15 ms later; locked, the link
  is held where it was and the lock carries the leg's torque up to 0.38 N m/kg (beyond that it slips: the
  knee flexes freely, and the truth counts it).

The walker (``walker.py``) follows the ``cue`` actuator (the patient display's cue).  ``sim.truth_now()`` gives
the true part, stance of each leg, the true patterns and the leg's knee load; ``sim.truth()`` the drawn
parameters and the counters of true events (buckling: unlocked in stance with the knee flexing past 20 deg).
"""

from __future__ import annotations

import math
import threading
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.linalg import expm

from backend.domain.design.sckafo_model import TABLE3, SckafoParameters, state_space
from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.devices.sim_hooks import SimHooks
from sim_devices.sckafo.walker import Walker, WalkerParams
from sim_devices.stream_timing import StreamTiming

STATION_KIND = "sckafo"
RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
CPR = 4096
N_GEAR = 100.0
LOCK_DELAY_S = 0.015
LOCK_HOLD_NM_PER_KG = 0.38
LEGS = ("right", "left")
SIDE = {"right": "right", "left": "left"}


#: the channel names, per leg, of the feet (PS1..PS4) and joints (knee, ankle, current, lock) streams
_FEET_NAMES = tuple(tuple(f"ps{k}_{leg}_n" for k in range(1, 5)) for leg in LEGS)
_JOINT_NAMES = tuple((f"knee_{leg}_deg", f"ankle_{leg}_deg", f"current_{leg}_a", f"lock_{leg}") for leg in LEGS)
#: an encoder count (rad)
_Q = 2 * math.pi / CPR


def _feet_channels() -> tuple[ChannelSpec, ...]:
    return tuple(ChannelSpec(f"ps{k}_{leg}_n", "N", -50.0, 1500.0, side=leg, role="force", part=f"ps{k}")  # type: ignore[arg-type]
                 for leg in LEGS for k in range(1, 5))


def _joint_channels() -> tuple[ChannelSpec, ...]:
    out: list[ChannelSpec] = []
    for leg in LEGS:
        out += [ChannelSpec(f"knee_{leg}_deg", "deg", -30.0, 130.0, side=leg, role="joint_angle", part="knee"),  # type: ignore[arg-type]
                ChannelSpec(f"ankle_{leg}_deg", "deg", -60.0, 60.0, side=leg, role="joint_angle", part="ankle"),  # type: ignore[arg-type]
                ChannelSpec(f"current_{leg}_a", "A", -20.0, 20.0, side=leg, role="measured", part="knee_motor"),  # type: ignore[arg-type]
                ChannelSpec(f"lock_{leg}", "", 0.0, 1.0, side=leg, role="flag", part="knee_lock")]  # type: ignore[arg-type]
    return tuple(out)


INFO = StationInfo(
    STATION_KIND, "Stance-control knee-ankle-foot orthosis (both legs): foot sensors, encoders, knee motor, lock",
    (StreamSpec("feet", RATE_HZ, _feet_channels()), StreamSpec("joints", RATE_HZ, _joint_channels())),
    tuple(
        [ActuatorSpec(f"knee_{leg}_v", "V", -18.0, 18.0, safe_value=0.0, max_rate_per_s=2000.0,
                      patient_channels=(f"joints.current_{leg}_a",), patient_limit=6.0,
                      gain_per_unit=1.0 / TABLE3.R_m_ohm, one_sided=False, side=leg)  # type: ignore[arg-type]
         for leg in LEGS]
        + [ActuatorSpec(f"lock_{leg}", "", 0.0, 1.0, safe_value=1.0, side=leg) for leg in LEGS]  # type: ignore[arg-type]
        + [ActuatorSpec("cue", "", 0.0, 2.0, safe_value=0.0)]),
)


def discretise(p: SckafoParameters = TABLE3, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of the Table 3 model with inputs (voltage, link torque)."""
    sys = state_space(p)
    a = np.asarray(sys.A)
    b = np.column_stack([np.asarray(sys.B)[:, 0], [0, 0, 0, 1.0 / p.J_o_kg_m2, 0]])
    m = np.zeros((7, 7))
    m[:5, :5], m[:5, 5:] = a * dt, b * dt
    e = expm(m)
    return e[:5, :5], e[:5, 5:]


class _Leg:
    """One leg's state: ``x`` the motor-link state (numpy, for the 5x5 product) and ``xl`` the same as floats;
    per foot sensor (PS1..PS4, lists: the 1 ms step indexes them) its gain, preload, reading, contact and the end
    of its bounce."""

    def __init__(self, rng: np.random.Generator, knee0_rad: float) -> None:
        self.x = np.array([0.0, 0.0, knee0_rad, 0.0, knee0_rad])
        self.xl: list[float] = self.x.tolist()
        self.v = 0.0
        self.lock_cmd = 1.0
        self.locked = True
        self.lock_change_t: float | None = None
        self.lock_angle = knee0_rad
        self.gain = rng.uniform(0.6, 1.4, size=4)
        self.preload = rng.uniform(0.0, 25.0, size=4)
        self.gain_l: list[float] = self.gain.tolist()
        self.preload_l: list[float] = self.preload.tolist()
        self.sensor_l: list[float] = self.preload.tolist()
        self.contact_l: list[float] = [1.0] * 4
        self.bounce_l: list[float] = [0.0] * 4
        self.fault: list[str | None] = [None] * 4
        self.tau_knee = 0.0


class SckafoStation:
    info = INFO

    def __init__(self, seed: int, walker: WalkerParams | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.walker_params = walker or WalkerParams()
        self.walker = Walker(self.walker_params, np.random.default_rng(seed + 7))
        self.ad, self.bd = discretise()
        self._bd0, self._bd1 = self.bd[:, 0].copy(), self.bd[:, 1].copy()
        self._contacts_t: float | None = None   # the walker's contacts at the last step (truth_now)
        self._contacts: tuple[tuple[int, ...], tuple[int, ...]] = ((), ())
        self.legs = [_Leg(self.rng, math.radians(5.0)) for _ in LEGS]
        r = self.rng
        self.timing = {s: StreamTiming(RATE_HZ, r, drift_ppm=float(r.normal(0, 20)), jitter_s=0.00005,
                                       dropout_p=0.0005) for s in ("feet", "joints")}
        self._t = 0.0
        self._lock = threading.Lock()
        self._faults: list[tuple[float, int, int, str]] = []
        self.counters = {"buckled": 0, "lock_slip_s": 0.0, "unlocked_loaded_s": 0.0, "locked_swing_s": 0.0}
        self._buckling = [False, False]
        self.sim = SimHooks(truth=self.truth, truth_now=self.truth_now)

    # -- faults ------------------------------------------------------------------------------------
    def inject_sensor_fault(self, t_s: float, leg: str, sensor: int, kind: str) -> None:
        """From ``t_s`` on, sensor PS``sensor`` (1..4) of ``leg`` reads 0 (``"dead"``) or a full load
        (``"stuck"``)."""
        if kind not in ("dead", "stuck"):
            raise ValueError(f"unknown sensor fault {kind!r}")
        self._faults.append((t_s, LEGS.index(leg), sensor - 1, kind))

    # -- physics -----------------------------------------------------------------------------------
    def _step(self, t: float) -> None:
        """One 1 ms step of the walker, both legs' motor, link and lock, and the foot sensors.

        Written for speed (it runs 1000 times per simulated second): plain floats and lists instead of numpy's
        4-element arrays (numpy's elementwise operations in the same order give the same floats), numpy only for
        the 5x5 product of the exact discretisation (kept: its BLAS summation order is what the results were made
        with), so the simulation is the same to the bit (``tests/unit/sckafo/test_sckafo_station.py``)."""
        w = self.walker
        w.advance(t)
        contacts = w.contacts(t)
        self._contacts_t, self._contacts = t, contacts
        for t0, li, k, kind in self._faults:
            if t >= t0:
                self.legs[li].fault[k] = kind
        weight = self.walker_params.body_mass_kg * 9.81
        feet_down = sum(1 for c in contacts if any(c)) or 1
        hold = LOCK_HOLD_NM_PER_KG * self.walker_params.body_mass_kg
        ad, bd0, bd1 = self.ad, self._bd0, self._bd1
        counters = self.counters
        walking = w.walking
        rng = self.rng
        for li, leg in enumerate(self.legs):
            # lock actuation (delayed)
            want = leg.lock_cmd > 0.5
            if want != leg.locked:
                if leg.lock_change_t is None:
                    leg.lock_change_t = t + LOCK_DELAY_S
                elif t >= leg.lock_change_t:
                    leg.locked, leg.lock_change_t = want, None
                    leg.lock_angle = leg.xl[4]
            else:
                leg.lock_change_t = None
            xl = leg.xl
            knee, rate = xl[4], xl[3]
            tau = w.knee_torque_nm(li, knee, rate)
            if knee < 0.0:   # the orthosis's extension stop
                tau += -2000.0 * knee - 20.0 * rate
            leg.tau_knee = tau
            slipping = leg.locked and abs(tau) > hold
            x = ad @ leg.x
            x += bd0 * leg.v
            x += bd1 * (tau / N_GEAR)
            if leg.locked and not slipping:
                x[3], x[4] = 0.0, leg.lock_angle
            elif slipping:
                counters["lock_slip_s"] += DT
            leg.x = x
            leg.xl = xl = x.tolist()
            stance = w.stance(li)
            if stance and not leg.locked and walking:
                counters["unlocked_loaded_s"] += DT
                if math.degrees(xl[4]) > 20.0 + (0.0 if not self._buckling[li] else -15.0):
                    if not self._buckling[li]:
                        counters["buckled"] += 1
                    self._buckling[li] = True
                else:
                    self._buckling[li] = False
            if not stance and leg.locked:
                counters["locked_swing_s"] += DT
            # foot sensors
            target = contacts[li]
            contact, bounce, gain, preload, sensor = leg.contact_l, leg.bounce_l, leg.gain_l, leg.preload_l, \
                leg.sensor_l
            for kk in range(4):
                if target[kk] > 0.5 and contact[kk] < 0.5 and rng.random() < 0.3:     # a rising contact bounces
                    bounce[kk] = t + float(rng.uniform(0.005, 0.02))
            leg.contact_l = contact = [float(v) for v in target]
            n_leg = max(1.0, float(contact[0] + contact[1] + contact[2] + contact[3]))
            for kk in range(4):
                eff = 0.0 if t < bounce[kk] else contact[kk]
                load = preload[kk] + eff * gain[kk] * weight / feet_down / n_leg
                sensor[kk] += (DT / 0.008) * (load - sensor[kk])

    def _advance(self, t_s: float) -> None:
        while self._t + DT <= t_s + 1e-12:
            self._t += DT
            self._step(self._t)

    # -- Station -----------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        for tm in self.timing.values():
            tm.start(t_s)
        self._t = t_s

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        out: list[Sample] = []
        with self._lock:
            self._advance(t_s)
            noise = self.rng.normal(0.0, 2.0, size=8).tolist()
            for ts in self.timing["feet"].due(t_s):
                vals: dict[str, float] = {}
                for li, leg in enumerate(self.legs):
                    sensor, names = leg.sensor_l, _FEET_NAMES[li]
                    for k in range(4):
                        v = sensor[k] + noise[4 * li + k]
                        if leg.fault[k] == "dead":
                            v = 0.0
                        elif leg.fault[k] == "stuck":
                            v = float(leg.preload[k] + leg.gain[k] * 0.5 * self.walker_params.body_mass_kg * 9.81)
                        vals[names[k]] = v
                out.append(Sample("feet", ts, vals))
            for ts in self.timing["joints"].due(t_s):
                vals = {}
                walking = self.walker.walking
                for li, leg in enumerate(self.legs):
                    knee_n, ankle_n, current_n, lock_n = _JOINT_NAMES[li]
                    vals[knee_n] = math.degrees(round(leg.xl[4] / _Q) * _Q)
                    ankle = 5.0 * math.sin(2 * math.pi * self.walker.leg_phase(li)) if walking else 0.0
                    vals[ankle_n] = math.degrees(round(math.radians(ankle) / _Q) * _Q)
                    vals[current_n] = leg.xl[0] + float(self.rng.normal(0.0, 0.02))
                    vals[lock_n] = 1.0 if leg.locked else 0.0
                out.append(Sample("joints", ts, vals))
        return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        with self._lock:
            for li, leg in enumerate(LEGS):
                if f"knee_{leg}_v" in commands:
                    self.legs[li].v = float(commands[f"knee_{leg}_v"])
                if f"lock_{leg}" in commands:
                    self.legs[li].lock_cmd = float(commands[f"lock_{leg}"])
            if "cue" in commands:
                self.walker.set_cue(t_s, int(round(float(commands["cue"]))))
                self._contacts_t = None   # the walker's state may have changed

    def safe(self) -> None:
        with self._lock:
            for leg in self.legs:
                leg.v, leg.lock_cmd = 0.0, 1.0

    def stop(self) -> None:
        self.safe()

    # -- truth -------------------------------------------------------------------------------------
    def truth_now(self) -> dict[str, Any]:
        w = self.walker
        c = self._contacts if self._contacts_t == self._t else w.contacts(self._t)
        return {"part": float(w.part()), "stance_right": float(w.stance(0)), "stance_left": float(w.stance(1)),
                "walking": float(w.walking), "knee_right_deg": math.degrees(float(self.legs[0].x[4])),
                "knee_left_deg": math.degrees(float(self.legs[1].x[4])),
                "tau_right_nm": self.legs[0].tau_knee, "tau_left_nm": self.legs[1].tau_knee,
                "pattern_right": float(8 * c[0][0] + 4 * c[0][1] + 2 * c[0][2] + c[0][3]),
                "pattern_left": float(8 * c[1][0] + 4 * c[1][1] + 2 * c[1][2] + c[1][3])}

    def truth(self) -> dict[str, Any]:
        p = self.walker_params
        return {"body_mass_kg": p.body_mass_kg, "cycle_s": p.cycle_s, "cycle_cv": p.cycle_cv,
                "weakness": p.weakness, "n_gear": N_GEAR, "lock_delay_s": LOCK_DELAY_S,
                "sensor_gain": [leg.gain.round(4).tolist() for leg in self.legs],
                "sensor_preload_n": [leg.preload.round(3).tolist() for leg in self.legs],
                "sensor_faults": [[t, LEGS[li], k + 1, kind] for t, li, k, kind in self._faults],
                **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.counters.items()}}

"""Simulated Lokomat station: a driven gait orthosis on a treadmill with body-weight support.

Implements the :class:`~backend.domain.devices.base.Station` protocol.

Stream ``orthosis`` (default 5 Hz as in the thesis, 4.3.1; configurable up to 100 Hz): per leg the hip
and knee joint angles (rad, flexion positive) and the forces of the hip drive (actuator 1) and knee drive
(actuator 2) in N, positive pushing the drive longer.  Channel names are those of
:mod:`backend.domain.analysis.work_rate` (``left_hip_angle_rad``, ..., ``right_knee_force_n``).  Samples
carry timing jitter and occasional, isolated drop-outs (never two in a row).

Actuators (written by the runner through ``write``, already limited):

* ``gait_speed_m_s`` -- treadmill and reference-gait speed, 0 = standing (rest phase); safe value 0.  The
  orthosis drives move the legs along the reference gait at this speed, so it is the command that acts on the
  patient: its ``patient_channels`` are the four drive forces, and the runner's force governor slows the gait
  (at the speed's own rate limit, never a sudden stop) as the largest of them approaches
  ``DRIVE_FORCE_CEILING_N`` or the limit a protocol declares.  Measured for the ceiling: 530 N at most over a
  ``max_effort`` and a ``set`` session (lokomat_s1, s2), so the ceiling's band (from 960 N) is not reached in
  an ordinary session; no hard cap (the drive forces are not proportional to the speed).
* ``target_work_rate_w`` -- the target shown on the patient display; 0 means "walk passively".  A target
  far above the subject's capacity (e.g. the top of its range) asks for a maximal effort.
* ``estimate_work_rate_w`` -- the work-rate estimate the display shows (the protocol's estimator output).
* ``estimate_visible`` -- 1 shows the estimate to the subject, 0 hides it (thesis 4.5 recommends hiding
  it in the final passive phase; the subject then uses their own sense of effort).

The same display state can be set with :meth:`LokomatStation.show_target` (for code that drives the
station without the runner).  The subject reacts to what the display shows after their reaction delay.

Physics, at ``physics_rate_hz``: each leg follows the reference gait (:mod:`.reference_gait`), deflected
slightly by the subject's torques through the position controller's finite stiffness.  The drive forces
are what the motion needs (two-link inverse dynamics, :mod:`.leg_mechanics`) minus what the passive
tissues and straps, the foot-belt contact (only the machine's share of it) and the subject's muscles
provide, mapped to the two drives through the drive geometry.  Sensors add noise and tare offsets.

``sim`` (``RunContext.sim``, :class:`~backend.domain.devices.sim_hooks.SimHooks`): ``truth_now()`` the subject's
true work rates at this moment, ``truth()`` the whole ground truth (never a measured channel): the true active
work rate in the thesis's measure (eq. 4.32 on the subject's true segment powers, filtered like the estimate),
its volitional part, the joint-level sum (what eq. 4.40's distortion is measured against), the machine's
passive power, effort, fatigue, spasms, and this session's strap fitting.

Fault injection (tests): ``inject_fault("orthosis", kind)`` with kind ``"silent"`` (no samples),
``"stuck"`` (values frozen) or ``"out_of_range"`` (values beyond the channel limits); ``clear_fault``.
"""

from __future__ import annotations

import math
import threading
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from backend.domain.analysis.lokomat_geometry import LOKOMAT_GEOMETRY, THREE_HALVES_PI, LokomatGeometry
from backend.domain.analysis.work_rate import FILTER_BANDWIDTH_RAD_S, LEGS, ORTHOSIS_STREAM
from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, Side, StationInfo, StreamSpec
from backend.domain.devices.sim_hooks import SimHooks
from sim_devices.lokomat.leg_mechanics import (
    G_M_S2,
    DrivePoints,
    SegmentParams,
    ankle_force_generalized,
    ankle_position,
    ankle_velocity_x,
    inverse_dynamics,
    segment_params,
)
from sim_devices.lokomat.reference_gait import hip_angle, knee_angle, stance_weight
from sim_devices.lokomat.strap_fitting import StrapFitting, draw_fitting
from sim_devices.lokomat.subject import NormalDraws, SubjectParams, VirtualSubject

FAULT_KINDS = ("silent", "stuck", "out_of_range")
#: the orthosis drives' ceiling of force on the patient's legs (N): the governor's limit unless a protocol
#: declares a lower one
DRIVE_FORCE_CEILING_N = 1200.0
NOMINAL_SPEED_M_S = 0.5  # 1.8 km/h, a usual Lokomat speed for incomplete SCI
MAX_SAMPLE_RATE_HZ = 100.0


def _shape_scales() -> tuple[float, float]:
    p = np.linspace(0.0, 1.0, 2000, endpoint=False)
    return (
        max(abs(hip_angle(float(x))[1]) for x in p),
        max(abs(knee_angle(float(x))[1]) for x in p),
    )


_HIP_SHAPE_MAX, _KNEE_SHAPE_MAX = _shape_scales()


def _channels() -> tuple[ChannelSpec, ...]:
    out = []
    for leg in LEGS:
        side: Side | None = "left" if leg.side == "left" else "right" if leg.side == "right" else None
        out.append(ChannelSpec(leg.hip_angle, "rad", -0.8, 1.2, noise_sd_max=0.02, side=side,
                               role="joint_angle", part="hip"))
        out.append(ChannelSpec(leg.knee_angle, "rad", -0.3, 1.8, noise_sd_max=0.02, side=side,
                               role="joint_angle", part="knee"))
        # at rest the standing subject's postural sway moves the drive forces by 14-18 N (hip) and
        # 25-34 N (knee) sd on top of the 4 N sensor noise; a faulty sensor shows much more
        out.append(ChannelSpec(leg.hip_force, "N", -2500.0, 2500.0, noise_sd_max=40.0, side=side,
                               role="force", part="hip_drive"))
        out.append(ChannelSpec(leg.knee_force, "N", -2500.0, 2500.0, noise_sd_max=60.0, side=side,
                               role="force", part="knee_drive"))
    return tuple(out)


class LokomatStation:
    """A seeded simulated Lokomat with a virtual subject.  See the module docstring."""

    def __init__(
        self,
        subject: SubjectParams,
        seed: int,
        *,
        title: str = "Lokomat (simulated)",
        sample_rate_hz: float = 5.0,
        physics_rate_hz: float = 50.0,
        stride_length_m: float | None = None,
        cadence_wobble_sd: float = 0.01,
        geometry: LokomatGeometry = LOKOMAT_GEOMETRY,
        angle_noise_sd_rad: float = 0.003,
        force_noise_sd_n: float = 4.0,
        jitter_sd_s: float = 0.004,
        dropout_probability: float = 0.003,
        fitting_variability: float = 1.0,
        servo_stiffness_nm_rad: tuple[float, float] = (1500.0, 800.0),
        max_acceleration_m_s2: float = 0.2,
        scripted_effort: Callable[[float], float] | None = None,
        fitting_drift: float = 0.15,
        fitting_drift_tau_s: float = 600.0,
        effort_drift: float = 0.1,
    ) -> None:
        if not 0.0 < sample_rate_hz <= MAX_SAMPLE_RATE_HZ:
            raise ValueError(f"sample rate must be in (0, {MAX_SAMPLE_RATE_HZ}] Hz")
        self.seed = seed
        self.subject_params = subject
        ss = np.random.SeedSequence(seed)
        fit_ss, subj_ss, sens_ss, drift_ss = ss.spawn(4)  # the first three as before: same fittings per seed
        self.fitting: StrapFitting = draw_fitting(np.random.default_rng(fit_ss), fitting_variability)
        # within-session drift of the fitting (straps settle, the subject shifts in the harness, tissues warm up,
        # muscle tone rises with effort): the passive forces move part of the way towards those of another
        # fitting, so a passive model from the passive phase carries a gait-locked error later on
        drift_rng = np.random.default_rng(drift_ss)
        self.drift_fitting: StrapFitting = draw_fitting(drift_rng, fitting_variability)
        self.fitting_drift = fitting_drift * float(drift_rng.uniform(0.5, 1.5))
        self.fitting_drift_tau_s = fitting_drift_tau_s
        self.effort_drift = effort_drift * float(drift_rng.uniform(0.5, 1.5))
        self.subject = VirtualSubject(subject, np.random.default_rng(subj_ss))
        self.subject.scripted_effort = scripted_effort
        self._sens_rng = np.random.default_rng(sens_ss)
        self._sn = NormalDraws(self._sens_rng)
        self.geometry = geometry
        self.sample_rate_hz = sample_rate_hz
        self.sample_period_s = 1.0 / sample_rate_hz
        self.physics_dt_s = min(1.0 / physics_rate_hz, self.sample_period_s)
        # stride from body height (0.57 H: about 1.0 m, a 2 s cycle at 0.5 m/s)
        self.stride_length_m = stride_length_m if stride_length_m is not None else 0.57 * subject.height_m
        self.cadence_wobble_sd = cadence_wobble_sd
        self.angle_noise_sd_rad = angle_noise_sd_rad
        self.force_noise_sd_n = force_noise_sd_n
        self.jitter_sd_s = jitter_sd_s
        self.dropout_probability = dropout_probability
        self.servo_stiffness_nm_rad = servo_stiffness_nm_rad
        self.max_acceleration_m_s2 = max_acceleration_m_s2
        self.segments: tuple[SegmentParams, SegmentParams] = tuple(  # type: ignore[assignment]
            segment_params(subject.body_mass_kg, subject.height_m, mass_scale=lf.mass_scale)
            for lf in self.fitting.legs
        )
        self.drives = tuple(DrivePoints(geometry, sp.l1_m) for sp in self.segments)
        self.info = StationInfo(
            name="lokomat",
            title=title,
            streams=(StreamSpec(ORTHOSIS_STREAM, sample_rate_hz, _channels(), max_dropout_fraction=0.02),),
            actuators=(
                ActuatorSpec("gait_speed_m_s", "m/s", 0.0, 0.9, 0.0, max_rate_per_s=0.1,
                             patient_channels=tuple(f"{ORTHOSIS_STREAM}.{ch}" for leg in LEGS
                                                    for ch in (leg.hip_force, leg.knee_force)),
                             patient_limit=DRIVE_FORCE_CEILING_N),
                ActuatorSpec("target_work_rate_w", "W", 0.0, 500.0, 0.0),
                ActuatorSpec("estimate_work_rate_w", "W", -200.0, 500.0, 0.0),
                ActuatorSpec("estimate_visible", "1", 0.0, 1.0, 0.0),
            ),
        )
        self._lock = threading.Lock()
        self._torque_scale = self._calibrate_torque_scale()
        self._reset_state()
        #: the simulator's hooks (RunContext.sim): the whole truth at the end, the subject's work rate now
        self.sim = SimHooks(truth=self.truth, truth_now=self.truth_now)

    # ---------------------------------------------------------------------------------- set-up
    def _calibrate_torque_scale(self) -> float:
        """Scale so that effort 1 at the nominal speed gives ``max_work_rate_w`` (eq. 4.32, cycle mean)."""
        f = NOMINAL_SPEED_M_S / self.stride_length_m
        total = 0.0
        n = 400
        for i in range(n):
            p = i / n
            for leg in (0, 1):
                q = (p + 0.5 * leg) % 1.0
                th_d = hip_angle(q)[1] * f
                tk_d = knee_angle(q)[1] * f
                tau_h, tau_k = self._volitional_shape(q, leg)
                total += abs((tau_h + tau_k) * th_d) + abs(-tau_k * (th_d - tk_d))
        return self.subject_params.max_work_rate_w / (total / n)

    def _volitional_shape(self, q: float, leg: int) -> tuple[float, float]:
        sp = self.subject_params
        w = 2.0 * (sp.left_strength_fraction if leg == 0 else 1.0 - sp.left_strength_fraction)
        return (
            w * hip_angle(q)[1] / _HIP_SHAPE_MAX,
            w * sp.knee_to_hip_torque_ratio * knee_angle(q)[1] / _KNEE_SHAPE_MAX,
        )

    def _volitional_shape_rate(self, q: float, leg: int) -> tuple[float, float]:
        """Derivative of :meth:`_volitional_shape` with respect to the phase."""
        sp = self.subject_params
        w = 2.0 * (sp.left_strength_fraction if leg == 0 else 1.0 - sp.left_strength_fraction)
        return (
            w * hip_angle(q)[2] / _HIP_SHAPE_MAX,
            w * sp.knee_to_hip_torque_ratio * knee_angle(q)[2] / _KNEE_SHAPE_MAX,
        )

    def _reset_state(self) -> None:
        self._started = False
        self._stopped = False
        self._t = 0.0
        self._t0 = 0.0
        self._phase = 0.0
        self._speed = 0.0
        self._speed_cmd = 0.0
        self._wobble = 0.0
        self._next_k = 1
        self._defl = [[0.0, 0.0], [0.0, 0.0]]
        self._stance_share = [lf.machine_stance_share for lf in self.fitting.legs]
        self._posture = [[0.0, 0.0], [0.0, 0.0]]
        self._faults: dict[str, str] = {}
        self._dropped_last = False
        self._last_values: dict[str, float] | None = None
        self._display = (0.0, 0.0, False)
        self._truth_raw = 0.0
        self._truth_filt = 0.0
        self._vol_filt = 0.0
        self._joint_filt = 0.0
        self._net_filt = 0.0
        self._vol_raw = 0.0
        self._segments = (0.0, 0.0, 0.0, 0.0)
        self._machine_power = math.nan
        self._machine_power_filt = 0.0
        self._walk_s = 0.0
        self._drift_mix = 0.0
        self._defl_rate = [[0.0, 0.0], [0.0, 0.0]]
        self._defl_acc = [[0.0, 0.0], [0.0, 0.0]]

    # ---------------------------------------------------------------------------- Station API
    def start(self, t_s: float) -> None:
        with self._lock:
            self._started = True
            self._stopped = False
            self._t0 = t_s
            self._t = t_s
            self._next_k = 1

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        """Integrate up to ``t_s`` and return the orthosis samples taken since the previous call."""
        if not self._started:
            raise RuntimeError("read() before start()")
        out: list[Sample] = []
        if self._stopped:
            return out
        with self._lock:
            dt = self.physics_dt_s
            while self._t < t_s - 1e-12:
                h = min(dt, t_s - self._t)
                t_new = self._t + h
                # samples whose nominal time falls in (t, t_new]
                while True:
                    t_nom = self._t0 + self._next_k * self.sample_period_s
                    if t_nom > t_new + 1e-12:
                        break
                    self._next_k += 1
                    s = self._sample(t_nom)
                    if s is not None:
                        out.append(s)
                self._physics_step(t_new, h)
        return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        with self._lock:
            if "gait_speed_m_s" in commands:
                self._speed_cmd = min(0.9, max(0.0, float(commands["gait_speed_m_s"])))
            tgt, est, vis = self._display
            if "target_work_rate_w" in commands:
                tgt = max(0.0, float(commands["target_work_rate_w"]))
            if "estimate_work_rate_w" in commands:
                est = float(commands["estimate_work_rate_w"])
            if "estimate_visible" in commands:
                vis = float(commands["estimate_visible"]) >= 0.5
            self._set_display(tgt, est, vis)

    def show_target(self, target_w: float | None, estimate_visible: bool, estimate_w: float | None = None) -> None:
        """Set the patient display directly: ``target_w`` (None or 0 = walk passively), whether the
        estimate is shown and, if given, its value.  Equivalent to writing the display actuators."""
        with self._lock:
            _, est, _ = self._display
            self._set_display(
                0.0 if target_w is None else max(0.0, float(target_w)),
                est if estimate_w is None else float(estimate_w),
                bool(estimate_visible),
            )

    def _set_display(self, target_w: float, estimate_w: float, visible: bool) -> None:
        self._display = (target_w, estimate_w, visible)
        self.subject.see(self._t, target_w, estimate_w, visible)

    def safe(self) -> None:
        """Stop walking at once and blank the display; callable from any thread, repeatedly."""
        self._speed_cmd = 0.0
        self._speed = 0.0
        self._display = (0.0, 0.0, False)
        self.subject.see(self._t, 0.0, 0.0, False)

    def stop(self) -> None:
        self.safe()
        self._stopped = True

    # --------------------------------------------------------------------------- faults, truth
    def inject_fault(self, stream_name: str, kind: str) -> None:
        if stream_name != ORTHOSIS_STREAM:
            raise KeyError(stream_name)
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault kind must be one of {FAULT_KINDS}")
        with self._lock:
            self._faults[stream_name] = kind

    def clear_fault(self, stream_name: str) -> None:
        with self._lock:
            self._faults.pop(stream_name, None)

    def truth(self) -> dict[str, Any]:
        """Ground truth at the current simulated time (see module docstring); plain floats and dicts."""
        s = self.subject
        tgt, est, vis = self._display
        return {
            "t_s": self._t,
            "gait_speed_m_s": self._speed,
            "gait_phase": self._phase % 1.0,
            "max_work_rate_w": self.subject_params.max_work_rate_w,
            "available_work_rate_w": s.available_w,
            "critical_power_w": s.critical_power_w,
            "w_prime_balance_j": s.w_prime_j,
            "effort": s.effort,
            "resist": s.resist,
            "spasm_active": s.spasm is not None,
            "active_work_rate_w": self._truth_filt,
            "active_work_rate_raw_w": self._truth_raw,
            "volitional_work_rate_w": self._vol_filt,
            "joint_work_rate_w": self._joint_filt,
            "net_active_power_w": self._net_filt,
            "segment_powers_w": dict(zip(("upper_left", "lower_left", "upper_right", "lower_right"), self._segments)),
            "machine_power_w": self._machine_power_filt,
            "display": {"target_w": tgt, "estimate_w": est, "estimate_visible": vis},
            "fitting": self.fitting.to_dict(),
            "drift_fitting": self.drift_fitting.to_dict(),
            "fitting_drift_mix": self._drift_mix,
        }

    def truth_now(self) -> dict[str, Any]:
        """The simulated subject's work rates now (what a protocol records as its labelled truth stream while it
        runs; ``truth()`` is the whole state, stored once at the end)."""
        return {
            "t_s": self._t,
            "active_work_rate_w": self._truth_filt,
            "active_work_rate_raw_w": self._truth_raw,
            "volitional_work_rate_w": self._vol_filt,
            "net_active_power_w": self._net_filt,
            "effort": self.subject.effort,
        }

    # -------------------------------------------------------------------------------- physics
    def _gait_frequency_hz(self) -> float:
        # the machine's gait timing wanders slightly (belt speed regulation, pattern adaptation)
        return self._speed * (1.0 + self._wobble) / self.stride_length_m

    def _kinematics(
        self, leg: int, phase: float, f_hz: float, ahead_s: float = 0.0
    ) -> tuple[float, float, float, float, float, float]:
        q = (phase + 0.5 * leg) % 1.0
        th, th1, th2 = hip_angle(q)
        tk, tk1, tk2 = knee_angle(q)
        d = self._defl[leg]
        r = self._defl_rate[leg]
        a = self._defl_acc[leg]
        # the deflection's own rate and acceleration are part of the motion (kinematically consistent: the
        # forces of a deflected leg are those of the motion it really makes)
        # (``ahead_s``: a sample taken between physics steps sees the deflection carried on by its rate)
        return (th + d[0] + r[0] * ahead_s, tk + d[1] + r[1] * ahead_s,
                th1 * f_hz + r[0] + a[0] * ahead_s, tk1 * f_hz + r[1] + a[1] * ahead_s,
                th2 * f_hz * f_hz + a[0], tk2 * f_hz * f_hz + a[1])

    def _subject_torques(self, leg: int, q: float, t_s: float) -> tuple[float, float, float, float]:
        """``(tau_h, tau_k)`` of volition (incl. resisting) and the same with spasm added."""
        s = self.subject
        c = (s.effort - s.resist) * self._torque_scale
        vh, vk = self._volitional_shape(q, leg)
        sh, sk = s.spasm_torques(t_s, leg)
        return c * vh, c * vk, c * vh + sh, c * vk + sk

    def _physics_step(self, t_new: float, h: float) -> None:
        # speed: the machine's own acceleration limit
        dv = self._speed_cmd - self._speed
        lim = self.max_acceleration_m_s2 * h
        self._speed += max(-lim, min(lim, dv))
        f = self._gait_frequency_hz()
        old_phase = self._phase
        self._phase += f * h
        aw = math.exp(-h / 5.0)
        self._wobble = aw * self._wobble + self.cadence_wobble_sd * math.sqrt(1.0 - aw * aw) * self._sn()
        # cycle-to-cycle variation of the posture (at each heel strike of a leg)
        for leg in (0, 1):
            off = 0.5 * leg
            if math.floor(old_phase + off) != math.floor(self._phase + off):
                share = self.fitting.legs[leg].machine_stance_share
                self._stance_share[leg] = share * max(0.2, 1.0 + self.subject_params.posture_share_sd * self._sn())
        # postural torque noise (Ornstein-Uhlenbeck, 0.3 s)
        a = math.exp(-h / 0.3)
        b = self.subject_params.posture_noise_nm * math.sqrt(1.0 - a * a)
        for leg in (0, 1):
            pn = self._posture[leg]
            pn[0] = a * pn[0] + b * self._sn()
            pn[1] = a * pn[1] + b * self._sn()
        # subject's true powers at t_new
        seg = []
        vol_abs = 0.0
        joint_abs = 0.0
        net = 0.0
        kd = math.exp(-h / 0.05)
        for leg in (0, 1):
            q = (self._phase + 0.5 * leg) % 1.0
            _, _, dth, dtk, _, _ = self._kinematics(leg, self._phase, f)
            vh, vk, th_tot, tk_tot = self._subject_torques(leg, q, t_new)
            d1, d2 = dth, dth - dtk  # eqs. 4.17-4.18
            seg.append((th_tot + tk_tot) * d1)
            seg.append(-tk_tot * d2)
            vol_abs += abs((vh + vk) * d1) + abs(-vk * d2)
            joint_abs += abs(th_tot * dth) + abs(tk_tot * dtk)
            net += th_tot * dth + tk_tot * dtk
            # servo deflection, lagged 50 ms (first order: rate (target - d) / 50 ms)
            d = self._defl[leg]
            kh, kk = self.servo_stiffness_nm_rad
            rt = self._defl_rate[leg]
            ac = self._defl_acc[leg]
            # the target's rate from the volitional torque's shape and the spasm's envelope (slow effort changes
            # left out),
            # so that the deflection's acceleration has no lag (a lagged one does spurious work: docs/work_rate.md)
            c = (self.subject.effort - self.subject.resist) * self._torque_scale
            sh1, sk1 = self._volitional_shape_rate(q, leg)
            rh, rk = c * sh1 * f, c * sk1 * f
            sp = self.subject.spasm
            if sp is not None and sp.legs[leg]:  # the spasm's sin^2 envelope: its rate analytically
                x = (t_new - sp.t0_s) / sp.duration_s
                if 0.0 < x < 1.0:
                    env_rate = math.sin(2.0 * math.pi * x) * math.pi / sp.duration_s
                    rh += sp.hip_nm * env_rate
                    rk += sp.knee_nm * env_rate
            for j, target, target_rate in ((0, th_tot / kh, rh / kh), (1, tk_tot / kk, rk / kk)):
                d[j] = kd * d[j] + (1.0 - kd) * target
                rt[j] = (target - d[j]) / 0.05
                ac[j] = (target_rate - rt[j]) / 0.05
        raw = abs(seg[0]) + abs(seg[1]) + abs(seg[2]) + abs(seg[3])
        # fitting drift: grows with walking time towards ``fitting_drift``, plus a part that follows the effort
        if self._speed > 0.0:
            self._walk_s += h
        self._drift_mix = min(1.0, self.fitting_drift * (1.0 - math.exp(-self._walk_s / self.fitting_drift_tau_s))
                              + self.effort_drift * self.subject.effort)
        g = 1.0 - math.exp(-FILTER_BANDWIDTH_RAD_S * h)
        self._truth_raw = raw
        self._segments = (seg[0], seg[1], seg[2], seg[3])
        self._vol_raw = vol_abs
        self._truth_filt += g * (raw - self._truth_filt)
        self._vol_filt += g * (vol_abs - self._vol_filt)
        self._joint_filt += g * (joint_abs - self._joint_filt)
        self._net_filt += g * (net - self._net_filt)
        if not math.isnan(self._machine_power):
            self._machine_power_filt += g * (self._machine_power - self._machine_power_filt)
        self._t = t_new
        self.subject.step(t_new, h, self._truth_filt, self._vol_filt)

    def _drive_forces(
        self, leg: int, t_s: float, phase: float, f_hz: float
    ) -> tuple[float, float, float, float, float]:
        """True ``(theta_h, theta_k, F1, F2, machine power)`` of one leg at ``t_s``."""
        sp = self.segments[leg]
        lf = self.fitting.legs[leg]
        th, tk, dth, dtk, ddth, ddtk = self._kinematics(leg, phase, f_hz, max(0.0, t_s - self._t))
        t1 = THREE_HALVES_PI + th  # eq. 4.15
        t2 = t1 - tk  # eq. 4.16
        d1, d2 = dth, dth - dtk
        dd1, dd2 = ddth, ddth - ddtk
        q1, q2 = inverse_dynamics(sp, t1, t2, d1, d2, dd1, dd2)
        # passive tissues, straps, cuffs, friction (joint torques -> generalized)
        ph, pk = lf.passive_joint_torques(th, tk, dth, dtk)
        m = self._drift_mix
        lb = self.drift_fitting.legs[leg]
        if m > 0.0:
            bh, bk = lb.passive_joint_torques(th, tk, dth, dtk)
            ph += m * (bh - ph)
            pk += m * (bk - pk)
        # foot-belt contact: vertical load towards the hip plus belt shear; the machine carries its share
        qq = (phase + 0.5 * leg) % 1.0
        w_self = stance_weight(qq)
        w_other = stance_weight((qq + 0.5) % 1.0)
        sub = self.subject_params
        gq1 = gq2 = 0.0
        if w_self > 0.0:
            load = (sub.body_mass_kg - sub.bws_kg) * G_M_S2 * w_self / (w_self + w_other)
            ax, ay = ankle_position(sp, t1, t2)
            r = math.hypot(ax, ay)
            vx = ankle_velocity_x(sp, t1, t2, d1, d2)
            slip = vx + self._speed  # belt runs backwards at the gait speed
            shear = lf.shear_coefficient + m * (lb.shear_coefficient - lf.shear_coefficient)
            fx = -ax / r * load - shear * load * math.tanh(slip / 0.05)
            fy = -ay / r * load
            gq1, gq2 = ankle_force_generalized(sp, t1, t2, fx, fy)
        share = self._stance_share[leg] * (1.0 + m * (lb.machine_stance_share / lf.machine_stance_share - 1.0))
        pn = self._posture[leg]
        _, _, tau_h, tau_k = self._subject_torques(leg, qq, t_s)
        tau_h += ph + pn[0]
        tau_k += pk + pn[1]
        # M th'' + h + G = Q_L + Q_joint + share * Q_ground   (the subject carries the rest of the load)
        ql1 = q1 - (tau_h + tau_k) - share * gq1
        ql2 = q2 + tau_k - share * gq2
        f1, f2 = self.drives[leg].forces_from_generalized(t1, t2, ql1, ql2)
        return th, tk, f1, f2, abs(ql1 * d1) + abs(ql2 * d2)

    def _sample(self, t_nom: float) -> Sample | None:
        fault = self._faults.get(ORTHOSIS_STREAM)
        if fault == "silent":
            return None
        n = self._sn
        # isolated drop-outs, never two in a row (as sim_devices/stream_timing.py): a longer silence is a
        # fault for the watchdog (2 periods at 5 Hz), injected with inject_fault, not bad luck in a long session
        drop = self._sens_rng.random() < self.dropout_probability and not self._dropped_last
        self._dropped_last = drop
        if drop:
            return None
        jit = max(-0.4, min(0.4, self.jitter_sd_s * n() / self.sample_period_s)) * self.sample_period_s
        ts = t_nom + jit
        if fault == "stuck" and self._last_values is not None:
            return Sample(ORTHOSIS_STREAM, ts, dict(self._last_values))
        f = self._gait_frequency_hz()
        phase = self._phase + f * (ts - self._t)
        values: dict[str, float] = {}
        machine = 0.0
        for leg, ch in enumerate(LEGS):
            th, tk, f1, f2, pw = self._drive_forces(leg, ts, phase, f)
            lf = self.fitting.legs[leg]
            machine += pw
            values[ch.hip_angle] = th + self.angle_noise_sd_rad * n()
            values[ch.knee_angle] = tk + self.angle_noise_sd_rad * n()
            values[ch.hip_force] = f1 + lf.hip_force_offset_n + self.force_noise_sd_n * n()
            values[ch.knee_force] = f2 + lf.knee_force_offset_n + self.force_noise_sd_n * n()
        self._machine_power = machine
        if fault == "out_of_range":
            for spec in self.info.streams[0].channels:
                values[spec.name] = spec.high + 0.5 * (spec.high - spec.low)
            return Sample(ORTHOSIS_STREAM, ts, values)
        self._last_values = values  # also the first value a "stuck" fault then freezes
        return Sample(ORTHOSIS_STREAM, ts, dict(values))

"""A virtual hemiparetic walker on a body-weight-supported treadmill, with the Helen Hayes marker set.

What it models (and what is chosen here, since the NDT paper gives only the asymmetry statistics of Table II):

**Stride timing** (per paretic gait cycle ``HS_p -> TO_np -> HS_np -> TO_p -> HS_p'``): stride time from the
cadence with cycle-to-cycle variation; the non-paretic swing a fixed fraction of the stride; the paretic swing
from a per-cycle swing asymmetry drawn around the walker's current mean (NDT eq. 12 solved for
``SP_paretic = SP_np / (1 - Asym_SP)``); the remaining time split between the two double-support periods.
**Step lengths** (eq. 13): on a treadmill the two steps add up to the belt's travel over a stride,
``SL_p + SL_np = v T`` (plus a small correction that keeps the walker at its place on the belt), split by a
per-cycle step-length asymmetry around the current mean.

**Kinematics** (treadmill frame: x forward, y left, z up, m): each foot is a rigid segment (ankle, heel and toe
points, the Helen Hayes heel, toe and ankle markers) that lands heel first with the toes up (the paretic foot
flatter), rolls to foot flat about the heel, moves back with the belt, rolls about the forefoot from heel off
to toe off, then swings forward (minimum-jerk path with toe clearance, circumduction on the paretic side, and a
terminal-swing retraction before contact).  The pelvis oscillates (vertical at step frequency, lateral and
transverse rotation at stride frequency, fore-aft drift on the belt); knee and thigh/shank markers follow from
two-link inverse kinematics between the hip joint centre and the ankle.  So the events are as detectable, and
as imperfect, as in a lab: the heel's most anterior point comes a little before contact (retraction), a flat
paretic landing blurs heel strike.

**Response to rope pulls** (what the A-B-A protocol measures): every rope pull is scored once per gait cycle of
the opposite leg (the cycle the pull is timed in: "the therapist applies forces on the opposite ASIS at about
the time when the heel struck the ground", NDT section III), by its timing and its swing amplitude:

- timing ``q_t = cos(2 pi (phase - phase_opt))`` (phase of the force maximum in the opposite gait cycle;
  well timed = 1, a quarter cycle off = 0, anti-phase = -1);
- amplitude ``q_a = 1 - (A/A_opt - 1)^2`` (``A`` the force swing max - min; 0 for no pull, 1 at the
  patient's optimum, 0 at twice the optimum and negative beyond: too-strong pulls destabilise);
- stimulus ``s = q_a q_t`` (``s = q_a`` when ``q_a < 0``: too strong is bad whatever the timing).

The stimulus drives two states per stride: *guidance* ``g`` (the immediate effect of being guided, relaxing to
``g_max s`` with rate ``guidance_rate``, gone within a few strides after the pulls stop) and *learning* ``l``
(growing by ``learning_rate * max(s, 0) * (l_max - l)`` per stride, forgetting ``forgetting_per_stride * l``
per stride, and by ``exp(-t/rest_time_constant_s)`` over a rest), and the mean asymmetries are
``baseline * (1 - g - l)``.  So well-timed pulls reduce the asymmetry during B with a learning rate, A'
keeps part of it (partial carry-over), and mistimed or too-strong pulls do not help (they make it worse).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field

Side = Literal["left", "right"]

#: the 16 markers of the Helen Hayes set named in NDT section II ("four on the waist, two on the thighs, ...")
HELEN_HAYES_MARKERS: tuple[str, ...] = (
    "LASI", "RASI", "LPSI", "RPSI",
    "LTHI", "RTHI", "LKNE", "RKNE", "LTIB", "RTIB", "LANK", "RANK",
    "LTOE", "RTOE", "LHEE", "RHEE",
)

# foot geometry in the foot frame (x forward, z up, origin at the ankle joint centre), m
_HEEL_BOTTOM = (-0.055, -0.075)
_TOE_BOTTOM = (0.135, -0.075)
_HEEL_MARKER = (-0.080, -0.045)
_TOE_MARKER = (0.140, -0.040)
_FOOT_CONTACT_LEN = _TOE_BOTTOM[0] - _HEEL_BOTTOM[0]


class WalkerParams(BaseModel):
    """A virtual patient's gait.  Asymmetries are in % by NDT eqs. 12-13 (paretic minus non-paretic)."""

    paretic_side: Side = "left"
    belt_speed_m_s: float = Field(0.40, gt=0.05, le=2.0)
    cadence_steps_min: float = Field(72.0, gt=20, le=160)
    stride_cv: float = 0.03
    swing_non_paretic_frac: float = Field(0.30, gt=0.1, lt=0.5)
    asym_sp_mean_pct: float = 40.0
    asym_sp_sd_pct: float = 5.0
    asym_sl_mean_pct: float = -25.0
    asym_sl_sd_pct: float = 14.0
    # body (m)
    hip_height_m: float = 0.87
    thigh_m: float = 0.43
    shank_m: float = 0.43
    step_width_m: float = 0.16
    pelvis_width_m: float = 0.24
    # gait style
    heel_strike_pitch_deg: float = 14.0
    paretic_heel_strike_pitch_deg: float = 6.0
    toe_off_pitch_deg: float = 30.0
    clearance_m: float = 0.045
    paretic_clearance_m: float = 0.03
    circumduction_m: float = 0.035
    retraction: float = 0.5  # heel's backward speed at contact, in belt speeds (terminal-swing retraction)
    pelvis_fore_aft_m: float = 0.008
    pelvis_yaw_deg: float = 4.0
    # response to rope pulls
    optimal_pull_swing_lb: float = 6.0
    optimal_pull_phase: float = 0.05  # fraction of the opposite gait cycle after its heel strike
    guidance_max: float = 0.22
    guidance_rate: float = 0.25
    learning_max: float = 0.45
    learning_rate: float = 0.008
    forgetting_per_stride: float = 0.0015
    rest_time_constant_s: float = 1500.0


@dataclass
class StridePlan:
    """One paretic gait cycle (absolute times, s; lengths, m)."""

    index: int
    t0: float
    t_to_n: float
    t_hs_n: float
    t_to_p: float
    t1: float
    sl_p: float
    sl_n: float
    target_asym_sp_pct: float
    target_asym_sl_pct: float
    phi_hs_p: float
    phi_hs_n: float
    retraction_p: float
    retraction_n: float


@dataclass
class FootStep:
    """A foot from one heel strike to its next: stance (on the belt) then swing.  ``hx_*`` heel-marker x at HS."""

    t_hs: float
    cx_land: float  # heel contact point x at heel strike
    phi_hs: float
    t_to: float
    t_hs_next: float = math.nan
    cx_land_next: float = math.nan
    phi_hs_next: float = 0.0
    clearance: float = 0.04
    circumduction: float = 0.0
    retraction: float = 0.0
    phi_to: float = math.radians(30.0)  # plantar flexion at toe off (rad, positive number)

    @property
    def t_ff(self) -> float:
        return self.t_hs + 0.15 * (self.t_to - self.t_hs)

    @property
    def t_ho(self) -> float:
        return self.t_to - 0.35 * (self.t_to - self.t_hs)


def _mj(s: float) -> float:
    """Minimum-jerk blend 0 -> 1 (``s`` clipped to [0, 1])."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _clamp(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one number, without numpy's per-call overhead (the stride planner draws a few a stride)."""
    return float(min(max(x, lo), hi))


def _rot(px: float, pz: float, phi: float) -> tuple[float, float]:
    """The foot-frame point ``(px, pz)`` rotated by the pitch ``phi`` (rad)."""
    c, s = math.cos(phi), math.sin(phi)
    return c * px - s * pz, s * px + c * pz


_TAIL_TO_S = 0.025
_TAIL_HS_S = 0.030
_PI, _2PI, _4PI = math.pi, 2 * math.pi, 4 * math.pi
_sin, _cos, _exp, _sqrt, _atan2, _acos = math.sin, math.cos, math.exp, math.sqrt, math.atan2, math.acos


def foot_pose_at(step: FootStep, t: float, v: float) -> tuple[float, float, float, float]:
    """Ankle x, ankle z, foot pitch (rad, + = toes up) and lateral offset (m) at one time ``t`` within ``step``.

    The foot lands on the heel with the toes up, rolls to foot flat about the heel contact point (the first 15 %
    of stance), moves back with the belt, rolls about the forefoot contact point from heel off (the last 35 %)
    to toe off, then swings to the next heel strike (see the module docstring).  Plain Python on one time: the
    station renders each motion-capture frame when it is due (a few tens of microseconds) instead of a whole
    stride at once, and ``math.cos``/``math.sin`` are numpy's float64 results bit for bit.
    """
    hbx, hbz = _HEEL_BOTTOM
    tbx, tbz = _TOE_BOTTOM
    if t < step.t_to:  # stance
        t_ff, t_ho = step.t_ff, step.t_ho
        cx = step.cx_land - v * (t - step.t_hs)  # heel contact point on the belt
        if t < t_ff:
            ph = step.phi_hs * (1.0 - _mj((t - step.t_hs) / max(t_ff - step.t_hs, 1e-6)))
        elif t < t_ho:
            ph = 0.0
        else:
            ph = -_mj((t - t_ho) / max(step.t_to - t_ho, 1e-6)) * step.phi_to
        c, s = math.cos(ph), math.sin(ph)
        # before heel off the foot pivots about the heel contact point, after it about the forefoot contact point
        if t < t_ho:
            return cx + (c * -hbx - s * -hbz), s * -hbx + c * -hbz, ph, 0.0
        return cx + _FOOT_CONTACT_LEN + (c * -tbx - s * -tbz), s * -tbx + c * -tbz, ph, 0.0
    dur = max(step.t_hs_next - step.t_to, 1e-6)
    s = min(max((t - step.t_to) / dur, 0.0), 1.0)
    # start pose (toe off) and end pose (next heel strike)
    phi0 = -step.phi_to
    fx0, fz0 = _rot(-tbx, -tbz, phi0)
    x0 = step.cx_land - v * (step.t_to - step.t_hs) + _FOOT_CONTACT_LEN + fx0
    z0 = fz0
    rx1, rz1 = _rot(-hbx, -hbz, step.phi_hs_next)
    x1 = step.cx_land_next + rx1
    z1 = rz1
    # smoothstep transfer (bell-shaped velocity that rises and falls briskly at the ends, as a real swing
    # foot's does; a minimum-jerk profile would linger near its end points), plus two short tails: the
    # foot leaves the belt still moving back at belt speed
    # (decaying in ~25 ms), and lands moving back at ``retraction`` x belt speed (terminal-swing retraction:
    # the heel's most anterior point comes 20-40 ms before contact, as in real gait)
    u0 = (t - step.t_to) / _TAIL_TO_S
    w1 = (step.t_hs_next - t) / _TAIL_HS_S
    ax = (
        x0 + (x1 - x0) * s * s * (3.0 - 2.0 * s)
        - v * _TAIL_TO_S * u0 * math.exp(-u0)
        + step.retraction * v * _TAIL_HS_S * w1 * math.exp(-w1)
    )
    az = z0 + (z1 - z0) * _mj(s) + step.clearance * 16.0 * s * s * (1.0 - s) * (1.0 - s)
    phi = phi0 + (step.phi_hs_next - phi0) * _mj(s / 0.6)
    sn = math.sin(math.pi * s)
    return ax, az, phi, step.circumduction * (sn * sn)


def foot_pose(step: FootStep, t: np.ndarray, v: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`foot_pose_at` at each of the times ``t`` (any shape): ankle x, ankle z, foot pitch, lateral offset."""
    t = np.asarray(t, dtype=float)
    poses = np.array([foot_pose_at(step, ti, v) for ti in t.reshape(-1).tolist()]).reshape(-1, 4)
    return (poses[:, 0].reshape(t.shape), poses[:, 1].reshape(t.shape), poses[:, 2].reshape(t.shape),
            poses[:, 3].reshape(t.shape))


def heel_marker_x(step: FootStep, t: float, v: float) -> float:
    """The heel marker's x (m) at time ``t`` (the planner places each heel strike by it)."""
    ax, _, phi, _ = foot_pose_at(step, t, v)
    return ax + (math.cos(phi) * _HEEL_MARKER[0] - math.sin(phi) * _HEEL_MARKER[1])


def _step_consts(step: FootStep, v: float) -> tuple[float, tuple[float, ...], tuple[float, ...]]:
    """``step``'s per-step numbers for :class:`StrideRenderer` (toe-off time, stance numbers, swing numbers),
    computed once by the very expressions :func:`foot_pose_at` evaluates at every call (so the poses come out
    bit for bit the same)."""
    hbx, hbz = _HEEL_BOTTOM
    tbx, tbz = _TOE_BOTTOM
    t_ff, t_ho = step.t_ff, step.t_ho
    phi0 = -step.phi_to
    fx0, fz0 = _rot(-tbx, -tbz, phi0)
    x0 = step.cx_land - v * (step.t_to - step.t_hs) + _FOOT_CONTACT_LEN + fx0
    rx1, rz1 = _rot(-hbx, -hbz, step.phi_hs_next)
    x1 = step.cx_land_next + rx1
    stance = (step.t_hs, step.cx_land, t_ff, t_ho, step.phi_hs, max(t_ff - step.t_hs, 1e-6),
              max(step.t_to - t_ho, 1e-6), step.phi_to)
    swing = (max(step.t_hs_next - step.t_to, 1e-6), step.t_hs_next, x0, x1 - x0, fz0, rz1 - fz0, v * _TAIL_TO_S,
             step.retraction * v * _TAIL_HS_S, step.clearance * 16.0, phi0, step.phi_hs_next - phi0,
             step.circumduction)
    return step.t_to, stance, swing


_NHBX, _NHBZ = -_HEEL_BOTTOM[0], -_HEEL_BOTTOM[1]
_NTBX, _NTBZ = -_TOE_BOTTOM[0], -_TOE_BOTTOM[1]
_TMX, _TMZ = _TOE_MARKER
_HMX, _HMZ = _HEEL_MARKER


def _pose(c: tuple[float, tuple[float, ...], tuple[float, ...]], t: float,
          v: float) -> tuple[float, float, float, float]:
    """:func:`foot_pose_at` on a step's :func:`_step_consts` (the same operations in the same order)."""
    t_to = c[0]
    if t < t_to:  # stance
        t_hs, cx_land, t_ff, t_ho, phi_hs, den_ff, den_ho, phi_to = c[1]
        cx = cx_land - v * (t - t_hs)
        if t < t_ff:
            m = (t - t_hs) / den_ff
            m = 0.0 if 0.0 > m else m
            m = 1.0 if 1.0 < m else m
            ph = phi_hs * (1.0 - m * m * m * (10.0 - 15.0 * m + 6.0 * m * m))
        elif t < t_ho:
            ph = 0.0
        else:
            m = (t - t_ho) / den_ho
            m = 0.0 if 0.0 > m else m
            m = 1.0 if 1.0 < m else m
            ph = -(m * m * m * (10.0 - 15.0 * m + 6.0 * m * m)) * phi_to
        co, si = _cos(ph), _sin(ph)
        if t < t_ho:
            return cx + (co * _NHBX - si * _NHBZ), si * _NHBX + co * _NHBZ, ph, 0.0
        return cx + _FOOT_CONTACT_LEN + (co * _NTBX - si * _NTBZ), si * _NTBX + co * _NTBZ, ph, 0.0
    dur, t_hs_next, x0, dx01, z0, dz01, c_to, c_hs, clr16, phi0, dphi, circ = c[2]
    s = (t - t_to) / dur
    s = 0.0 if 0.0 > s else s
    s = 1.0 if 1.0 < s else s
    u0 = (t - t_to) / _TAIL_TO_S
    w1 = (t_hs_next - t) / _TAIL_HS_S
    ax = x0 + dx01 * s * s * (3.0 - 2.0 * s) - c_to * u0 * _exp(-u0) + c_hs * w1 * _exp(-w1)
    az = z0 + dz01 * (s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)) + clr16 * s * s * (1.0 - s) * (1.0 - s)
    m = s / 0.6
    m = 0.0 if 0.0 > m else m
    m = 1.0 if 1.0 < m else m
    sn = _sin(_PI * s)
    return ax, az, phi0 + dphi * (m * m * m * (10.0 - 15.0 * m + 6.0 * m * m)), circ * (sn * sn)


class StrideRenderer:
    """The 16 markers at one time of one stride (:meth:`HemipareticWalker.frame`), with every number that is the
    same over the stride (the plan's times, each foot step's start and end poses, the body's constants)
    computed once when the stride begins instead of at every frame.

    Every marker coordinate comes from the same floating-point operations in the same order as before, so the
    frames are bit for bit those of the per-frame code; what is saved is Python's overhead (attribute look-ups,
    calls, temporary lists), about half of a frame's cost.  Valid while the stride is the walker's current one:
    the walker makes a new one at each stride (a step's swing end is only known once the next stride is planned).
    """

    __slots__ = ("index", "_t0", "_T", "_t_hs_n", "_drift", "_fa", "_y_amp", "_z0", "_yaw_amp", "_s_left", "_hw",
                 "_legs", "_v")

    def __init__(self, walker: "HemipareticWalker", k: int) -> None:
        p, pl = walker.p, walker.plans[k]
        self.index = k
        self._v = v = walker.v
        self._t0, self._T, self._t_hs_n = pl.t0, pl.t1 - pl.t0, pl.t_hs_n
        (a1, f1, ph1), (a2, f2, ph2) = walker._drift  # noqa: SLF001 (the walker's own renderer)
        self._drift = (a1, 2 * math.pi * f1, float(ph1), a2, 2 * math.pi * f2, float(ph2))
        self._fa = p.pelvis_fore_aft_m
        self._y_amp = (1.0 if walker.paretic == "left" else -1.0) * 0.02
        self._z0 = p.hip_height_m + 0.075
        self._yaw_amp = -math.radians(p.pelvis_yaw_deg)
        self._s_left = 0.0 if walker.paretic == "left" else (pl.t_hs_n - pl.t0) / (pl.t1 - pl.t0)
        self._hw = p.pelvis_width_m / 2.0
        l1, l2 = p.thigh_m, p.shank_m
        half_width = p.step_width_m / 2.0
        legs = []
        for side, sgn in (("left", 1.0), ("right", -1.0)):
            if side == walker.paretic:
                before = after = _step_consts(walker.p_steps[k], v)
            else:
                before, after = _step_consts(walker.n_steps[k - 1], v), _step_consts(walker.n_steps[k], v)
            legs.append((before, after, sgn, half_width, l1, l1 * l1, l2 * l2, 2 * l1, l1 + l2 - 1e-6,
                         sgn * 0.08, sgn * 0.05, sgn * 0.07, sgn * 0.035, sgn * 0.005))
        self._legs = tuple(legs)

    def _leg(self, leg: tuple[Any, ...], t: float, hip_x: float, hip_y: float, hip_z: float) -> tuple[float, ...]:
        """One leg's THI, KNE, TIB, ANK, TOE, HEE (x, y, z each) at ``t``: the foot's pose, then two-link inverse
        kinematics between the hip joint centre (``hip_*``, :meth:`frame_by_leg`) and the ankle (see
        :meth:`HemipareticWalker.frame`)."""
        before, after, sgn, half_width, l1, l1_sq, l2_sq, l1_2, reach, o_thi, o_kne, o_tib, o_ank, o_toe = leg
        ax, az, phi, lat = _pose(before if t < self._t_hs_n else after, t, self._v)
        fy = sgn * (half_width + lat)
        cp, sp = _cos(phi), _sin(phi)
        dx, dz = ax - hip_x, az - hip_z
        d = _sqrt(dx * dx + dz * dz)
        dc = reach if reach < d else d
        cos_a = (l1_sq + dc * dc - l2_sq) / (l1_2 * dc)
        cos_a = -1.0 if -1.0 > cos_a else cos_a
        cos_a = 1.0 if 1.0 < cos_a else cos_a
        ang = _atan2(dz, dx) + _acos(cos_a)
        kx, kz = hip_x + l1 * _cos(ang), hip_z + l1 * _sin(ang)
        ky = hip_y + (fy - hip_y) * 0.5
        return (hip_x + 0.6 * (kx - hip_x) + 0.01, hip_y + 0.6 * (ky - hip_y) + o_thi, hip_z + 0.6 * (kz - hip_z),
                kx, ky + o_kne, kz,
                kx + 0.6 * (ax - kx) + 0.01, ky + 0.6 * (fy - ky) + o_tib, kz + 0.6 * (az - kz),
                ax, fy + o_ank, az,
                ax + (cp * _TMX - sp * _TMZ), fy + o_toe, az + (sp * _TMX + cp * _TMZ),
                ax + (cp * _HMX - sp * _HMZ), fy, az + (sp * _HMX + cp * _HMZ))

    def pelvis(self, t: float) -> tuple[float, float, float, float]:
        """:meth:`HemipareticWalker.pelvis` at ``t`` (x, y, z, yaw), the same operations in the same order."""
        s = (t - self._t0) / self._T
        a1, w1, ph1, a2, w2, ph2 = self._drift
        x = 0.0 + a1 * _sin(w1 * t + ph1) + a2 * _sin(w2 * t + ph2) + self._fa * _sin(_4PI * s)
        return (x, self._y_amp * _cos(_2PI * s), self._z0 + 0.015 * _cos(_4PI * (s - 0.15)),
                self._yaw_amp * _cos(_2PI * (s - self._s_left)))

    def frame_by_leg(self, t: float) -> list[float]:
        """The 48 marker coordinates at ``t`` (treadmill frame, m) grouped by part: the four pelvis markers
        (LASI, RASI, LPSI, RPSI), then the left leg's THI, KNE, TIB, ANK, TOE, HEE, then the right leg's
        (:data:`BY_LEG_ORDER` maps it to :data:`HELEN_HAYES_MARKERS` order; the station reorders a chunk of
        frames at once with numpy, cheaper than interleaving the legs here)."""
        # the pelvis (as in pelvis(), written out here)
        s = (t - self._t0) / self._T
        a1, w1, ph1, a2, w2, ph2 = self._drift
        px = 0.0 + a1 * _sin(w1 * t + ph1) + a2 * _sin(w2 * t + ph2) + self._fa * _sin(_4PI * s)
        py = self._y_amp * _cos(_2PI * s)
        pz = self._z0 + 0.015 * _cos(_4PI * (s - 0.15))
        yaw = self._yaw_amp * _cos(_2PI * (s - self._s_left))
        cy, sy = _cos(yaw), _sin(yaw)
        # the pelvis markers: a product is computed once where two markers share it; sy * -hw is -(sy * hw)
        # and a - (-b) is a + b exactly, so this is the per-marker arithmetic bit for bit
        hw = self._hw
        ax, ay = px + cy * 0.07, py + sy * 0.07
        syw, cyw = sy * hw, cy * hw
        bx, by = px + cy * -0.10, py + sy * -0.10
        sp, cp = sy * 0.045, cy * 0.045
        z_asi, z_psi = pz + 0.03, pz + 0.06
        # the hip joint centres, 0.085 m left and right of the pelvis centre: (px + cy * 0.0) - sy * (+-0.085),
        # (py + sy * 0.0) + cy * (+-0.085), pz + -0.075, each product computed once for both legs
        hx, hy = px + cy * 0.0, py + sy * 0.0
        sh, ch = sy * 0.085, cy * 0.085
        hz = pz + -0.075
        lg, rg = self._legs
        return [
            ax - syw, ay + cyw, z_asi,  # LASI
            ax + syw, ay - cyw, z_asi,  # RASI
            bx - sp, by + cp, z_psi,  # LPSI
            bx + sp, by - cp, z_psi,  # RPSI
            *self._leg(lg, t, hx - sh, hy + ch, hz), *self._leg(rg, t, hx + sh, hy - ch, hz),
        ]

    def frame(self, t: float) -> list[float]:
        """The 48 marker coordinates at ``t`` (treadmill frame, m), :data:`HELEN_HAYES_MARKERS` order."""
        v = self.frame_by_leg(t)
        return [v[k] for k in BY_LEG_ORDER]


def _by_leg_order() -> tuple[int, ...]:
    """For each coordinate of a frame in :data:`HELEN_HAYES_MARKERS` order, its index in
    :meth:`StrideRenderer.frame_by_leg`'s layout."""
    parts = ["LASI", "RASI", "LPSI", "RPSI"] + [f"{side}{m}" for side in "LR"
                                                for m in ("THI", "KNE", "TIB", "ANK", "TOE", "HEE")]
    return tuple(3 * parts.index(m) + ax for m in HELEN_HAYES_MARKERS for ax in range(3))


#: ``frame[i] == frame_by_leg[BY_LEG_ORDER[i]]``
BY_LEG_ORDER: tuple[int, ...] = _by_leg_order()


@dataclass
class PullScore:
    """Per side: the rope force over the current gait cycle of the opposite leg (for the pull's score)."""

    t_start: float = math.nan
    f_max: float = -math.inf
    f_min: float = math.inf
    t_max: float = math.nan
    last: float = 0.0  # latest stimulus of this side
    history: list[tuple[float, float, float, float]] = field(default_factory=list)  # (t, phase, swing, s)

    def reset(self, t: float) -> None:
        self.t_start, self.f_max, self.f_min, self.t_max = t, -math.inf, math.inf, math.nan


class HemipareticWalker:
    """Seeded walker: plans strides, renders marker trajectories, responds to rope pulls (see module doc)."""

    def __init__(self, params: WalkerParams, rng: np.random.Generator, t_start_s: float = 0.0) -> None:
        self.p = params
        self.rng = rng
        self.paretic: Side = params.paretic_side
        self.non_paretic: Side = "right" if self.paretic == "left" else "left"
        self._phi_to = math.radians(params.toe_off_pitch_deg)
        self.v = params.belt_speed_m_s
        self.stride_s = 120.0 / params.cadence_steps_min
        self.guidance = 0.0
        self.learning = 0.0
        self.walking = True
        self.scores: dict[str, PullScore] = {"left": PullScore(), "right": PullScore()}
        self.strides: list[StridePlan] = []
        self.plans: dict[int, StridePlan] = {}
        self.p_steps: dict[int, FootStep] = {}
        self.n_steps: dict[int, FootStep] = {}
        # slow wandering on the belt (fore-aft), m: two slow sinusoids with random phases
        self._drift = [(0.03, 1 / 40.0, rng.uniform(0, 2 * np.pi)), (0.015, 1 / 13.0, rng.uniform(0, 2 * np.pi))]
        self._x_ref = 0.5 * self.v * self.stride_s / 2.0 + 0.10
        self.true_events: dict[str, list[float]] = {"left_hs": [], "right_hs": [], "left_to": [], "right_to": []}
        #: heel strikes per leg of every stride planned so far (the last ones may lie in the future)
        self.hs_times: dict[str, list[float]] = {"left": [], "right": []}
        self.stride_log: list[dict[str, float]] = []
        self._renderer: StrideRenderer | None = None
        # start a stride before t_start so that both feet have a history
        first = t_start_s - self.stride_s * float(rng.uniform(0.2, 1.0))
        self._init_plans(first)

    # -- planning ----------------------------------------------------------------------------------------
    def mean_asymmetry_pct(self) -> tuple[float, float]:
        f = 1.0 - self.guidance - self.learning
        return self.p.asym_sp_mean_pct * f, self.p.asym_sl_mean_pct * f

    def _plan(self, k: int, t0: float, x_land_p: float) -> StridePlan:
        p, rng = self.p, self.rng
        T = self.stride_s * (1.0 + p.stride_cv * _clamp(rng.normal(), -3.0, 3.0))
        mean_sp, mean_sl = self.mean_asymmetry_pct()
        a_sp = _clamp(rng.normal(mean_sp, p.asym_sp_sd_pct), -70.0, 70.0) / 100.0
        a_sl = _clamp(rng.normal(mean_sl, p.asym_sl_sd_pct), -80.0, 60.0) / 100.0
        sp_n = p.swing_non_paretic_frac * T * (1.0 + 0.03 * float(rng.normal()))
        sp_p = sp_n / (1.0 - a_sp)
        min_ds = 0.12 * T
        if sp_n + sp_p > T - min_ds:  # infeasible: shrink both swings keeping their ratio
            scale = (T - min_ds) / (sp_n + sp_p)
            sp_n, sp_p = sp_n * scale, sp_p * scale
        ds = T - sp_n - sp_p
        d1 = ds * _clamp(0.5 + 0.05 * rng.normal(), 0.3, 0.7)
        L = self.v * T + 0.3 * (self._x_ref - x_land_p)
        sl_p = L / (2.0 - a_sl)
        sl_n = L - sl_p
        hs_pitch = math.radians(p.heel_strike_pitch_deg)
        hs_pitch_p = math.radians(p.paretic_heel_strike_pitch_deg)
        return StridePlan(
            index=k, t0=t0, t_to_n=t0 + d1, t_hs_n=t0 + d1 + sp_n, t_to_p=t0 + d1 + sp_n + (ds - d1),
            t1=t0 + T, sl_p=sl_p, sl_n=sl_n, target_asym_sp_pct=a_sp * 100, target_asym_sl_pct=a_sl * 100,
            phi_hs_p=hs_pitch_p * (1.0 + 0.15 * float(rng.normal())),
            phi_hs_n=hs_pitch * (1.0 + 0.1 * float(rng.normal())),
            retraction_p=p.retraction * float(rng.uniform(0.5, 1.5)),
            retraction_n=p.retraction * float(rng.uniform(0.5, 1.5)),
        )

    def _init_plans(self, t0: float) -> None:
        p = self.p
        x_land = self._x_ref
        self.plans[0] = self._plan(0, t0, x_land)
        self.plans[1] = self._plan(1, self.plans[0].t1, x_land)
        pl = self.plans[0]
        # paretic step 0 lands at x_ref; the non-paretic step -1 (landed before t0) is reconstructed backwards
        self.p_steps[0] = FootStep(
            pl.t0, x_land, pl.phi_hs_p, pl.t_to_p, clearance=p.paretic_clearance_m,
            circumduction=p.circumduction_m, retraction=pl.retraction_p, phi_to=self._phi_to,
        )
        t_hs_prev_n = pl.t0 - (pl.t1 - pl.t_hs_n)
        cx_prev_n = x_land - pl.sl_n + self.v * (pl.t0 - t_hs_prev_n)
        self.n_steps[-1] = FootStep(
            t_hs_prev_n, cx_prev_n, pl.phi_hs_n, pl.t_to_n, clearance=p.clearance_m, retraction=pl.retraction_n,
            phi_to=self._phi_to,
        )
        self._link(0)

    def _link(self, k: int) -> None:
        """Complete P[k] and N[k-1]/N[k] from plans k and k+1 (see module doc for the order)."""
        p = self.p
        pl, nx = self.plans[k], self.plans[k + 1]
        # the heel strikes of stride k as planned (what an observer will see happen, in time order)
        self.hs_times[self.paretic].append(pl.t0)
        self.hs_times[self.non_paretic].append(pl.t_hs_n)
        P = self.p_steps[k]
        # non-paretic heel strike of this stride: SL_np ahead of the paretic heel
        hx_p = heel_marker_x(P, pl.t_hs_n, self.v)
        cx_n = self._contact_for_heel_x(hx_p + pl.sl_n, pl.phi_hs_n)
        prev = self.n_steps[k - 1]
        prev.t_hs_next, prev.cx_land_next, prev.phi_hs_next = pl.t_hs_n, cx_n, pl.phi_hs_n
        N = FootStep(
            pl.t_hs_n, cx_n, pl.phi_hs_n, nx.t_to_n, clearance=p.clearance_m, retraction=nx.retraction_n,
            phi_to=self._phi_to,
        )
        self.n_steps[k] = N
        # paretic heel strike closing the stride: SL_p ahead of the non-paretic heel
        hx_n = heel_marker_x(N, pl.t1, self.v)
        cx_p = self._contact_for_heel_x(hx_n + pl.sl_p, nx.phi_hs_p)
        P.t_hs_next, P.cx_land_next, P.phi_hs_next = pl.t1, cx_p, nx.phi_hs_p
        self.p_steps[k + 1] = FootStep(
            nx.t0, cx_p, nx.phi_hs_p, nx.t_to_p, clearance=p.paretic_clearance_m,
            circumduction=p.circumduction_m, retraction=nx.retraction_p, phi_to=self._phi_to,
        )
        # N[k]'s swing end needs P[k+1]'s stance: done when stride k+1 is linked

    @staticmethod
    def _contact_for_heel_x(heel_x: float, phi: float) -> float:
        hx, _ = _rot(_HEEL_MARKER[0] - _HEEL_BOTTOM[0], _HEEL_MARKER[1] - _HEEL_BOTTOM[1], phi)
        return heel_x - hx

    def current_index(self) -> int:
        return max(self.p_steps) - 1

    def advance_stride(self) -> StridePlan:
        """Finish the current stride (learning update, truth log) and plan the next one; returns the new stride."""
        k = self.current_index()
        pl = self.plans[k]
        self._record(pl)
        self._learn()
        nxt = k + 1
        x_land_next = self.p_steps[nxt].cx_land
        self.plans[nxt + 1] = self._plan(nxt + 1, self.plans[nxt].t1, x_land_next)
        self._link(nxt)
        for d in (self.plans, self.p_steps):
            for old in [i for i in d if i < nxt - 2]:
                del d[old]
        for old in [i for i in self.n_steps if i < nxt - 3]:
            del self.n_steps[old]
        self._renderer = None
        return self.plans[nxt]

    def stride(self, k: int | None = None) -> StridePlan:
        return self.plans[self.current_index() if k is None else k]

    # -- learning ------------------------------------------------------------------------------------------
    def _learn(self) -> None:
        p = self.p
        s = 0.5 * (self.scores["left"].last + self.scores["right"].last)
        self.scores["left"].last = 0.0
        self.scores["right"].last = 0.0
        self.guidance += p.guidance_rate * (p.guidance_max * s - self.guidance)
        self.learning += p.learning_rate * max(s, 0.0) * (p.learning_max - self.learning)
        self.learning -= p.forgetting_per_stride * self.learning
        self.stride_log[-1]["stimulus"] = s

    def observe_force(self, side: str, t: float, f: float) -> None:
        """Rope tension on ``side`` at ``t`` (called by the station at every integration step)."""
        sc = self.scores[side]
        if f > sc.f_max:
            sc.f_max, sc.t_max = f, t
        if f < sc.f_min:
            sc.f_min = f

    def observe_forces(self, t: float, left_lb: float, right_lb: float) -> None:
        """:meth:`observe_force` of both ropes at ``t`` in one call (the station's every integration step)."""
        sc = self.scores["left"]
        if left_lb > sc.f_max:
            sc.f_max, sc.t_max = left_lb, t
        if left_lb < sc.f_min:
            sc.f_min = left_lb
        sc = self.scores["right"]
        if right_lb > sc.f_max:
            sc.f_max, sc.t_max = right_lb, t
        if right_lb < sc.f_min:
            sc.f_min = right_lb

    def opposite_heel_strike(self, side: str, t: float) -> None:
        """The leg opposite to ``side``'s rope struck at ``t``: score ``side``'s pull over the cycle just ended."""
        p = self.p
        sc = self.scores[side]
        if math.isfinite(sc.t_start) and t - sc.t_start > 0.3 and math.isfinite(sc.t_max):
            period = t - sc.t_start
            phase = (sc.t_max - sc.t_start) / period
            swing = max(sc.f_max - sc.f_min, 0.0)
            if swing < 0.3:  # no pull (noise, a taut rope at rest)
                s = 0.0
            else:
                x = swing / p.optimal_pull_swing_lb
                q_a = 1.0 - (x - 1.0) ** 2
                d = phase - p.optimal_pull_phase
                q_t = math.cos(2.0 * math.pi * d)
                s = q_a if q_a < 0 else q_a * q_t
                s = max(s, -1.0)
            sc.last = s
            sc.history.append((t, phase, swing, s))
        sc.reset(t)

    def rest(self, duration_s: float) -> None:
        """The patient rests (off the treadmill) for ``duration_s``: guidance gone, learning partly forgotten."""
        self.guidance = 0.0
        self.learning *= math.exp(-duration_s / self.p.rest_time_constant_s)

    # -- truth ----------------------------------------------------------------------------------------------
    def _record(self, pl: StridePlan) -> None:
        P = self.p_steps[pl.index]
        N_prev, N = self.n_steps[pl.index - 1], self.n_steps[pl.index]
        hp_at_t1 = heel_marker_x(self.p_steps[pl.index + 1], pl.t1, self.v)
        hn_at_t1 = heel_marker_x(N, pl.t1, self.v)
        hp_at_hsn = heel_marker_x(P, pl.t_hs_n, self.v)
        hn_at_hsn = heel_marker_x(N, pl.t_hs_n, self.v)
        sl_p, sl_n = hp_at_t1 - hn_at_t1, hn_at_hsn - hp_at_hsn
        sp_p, sp_n = pl.t1 - pl.t_to_p, pl.t_hs_n - pl.t_to_n
        ev = self.true_events
        ev[f"{self.paretic}_hs"].append(pl.t0)
        ev[f"{self.non_paretic}_to"].append(pl.t_to_n)
        ev[f"{self.non_paretic}_hs"].append(pl.t_hs_n)
        ev[f"{self.paretic}_to"].append(pl.t_to_p)
        mean_sp, mean_sl = self.mean_asymmetry_pct()
        self.stride_log.append({
            "index": pl.index, "t_start_s": pl.t0, "t_end_s": pl.t1,
            "swing_paretic_s": sp_p, "swing_non_paretic_s": sp_n,
            "step_length_paretic_m": sl_p, "step_length_non_paretic_m": sl_n,
            "asym_sp_pct": (sp_p - sp_n) / sp_p * 100.0, "asym_sl_pct": (sl_p - sl_n) / sl_p * 100.0,
            "mean_asym_sp_pct": mean_sp, "mean_asym_sl_pct": mean_sl,
            "guidance": self.guidance, "learning": self.learning,
        })
        del N_prev

    # -- rendering -------------------------------------------------------------------------------------------
    def pelvis(self, t: float, pl: StridePlan) -> tuple[float, float, float, float]:
        """Pelvis centre x, y, z and yaw (rad) at time ``t`` of stride ``pl`` (treadmill frame): vertical at step
        frequency, lateral and transverse rotation at stride frequency, fore-aft drift on the belt."""
        p = self.p
        s = (t - pl.t0) / (pl.t1 - pl.t0)
        s_hs_n = (pl.t_hs_n - pl.t0) / (pl.t1 - pl.t0)
        drift = 0.0  # slow wandering on the belt
        for a, f, ph in self._drift:
            drift = drift + a * math.sin(2 * math.pi * f * t + ph)
        x = drift + p.pelvis_fore_aft_m * math.sin(4 * math.pi * s)
        sgn = 1.0 if self.paretic == "left" else -1.0
        y = sgn * 0.02 * math.cos(2 * math.pi * s)  # toward the stance (paretic) leg after its heel strike
        z = p.hip_height_m + 0.075 + 0.015 * math.cos(4 * math.pi * (s - 0.15))
        # the left ASIS is forward when the left leg is forward (left heel strike)
        s_left = 0.0 if self.paretic == "left" else s_hs_n
        yaw = -math.radians(p.pelvis_yaw_deg) * math.cos(2 * math.pi * (s - s_left))
        return x, y, z, yaw

    def render(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Marker positions (treadmill frame, m) at times ``t`` inside the current stride: name -> ``(n, 3)``."""
        times = np.asarray(t, dtype=float).reshape(-1).tolist()
        block = np.array([self.frame(ti) for ti in times]).reshape(len(times), len(HELEN_HAYES_MARKERS), 3)
        return {m: block[:, j, :] for j, m in enumerate(HELEN_HAYES_MARKERS)}

    def renderer(self) -> StrideRenderer:
        """The current stride's :class:`StrideRenderer` (made at the stride's first frame, kept for the others)."""
        k = self.current_index()
        r = self._renderer
        if r is None or r.index != k:
            r = self._renderer = StrideRenderer(self, k)
        return r

    def frame(self, t: float) -> list[float]:
        """The 16 markers' positions (treadmill frame, m) at one time ``t`` inside the current stride: x, y, z of
        each marker in :data:`HELEN_HAYES_MARKERS` order (48 numbers).

        Plain Python on one time (about 300 float operations, :class:`StrideRenderer`): the station renders each
        motion-capture frame when the 250 Hz loop first needs it, instead of a whole stride's ~170 frames with
        numpy in one tick (1-3 ms a stride, most of it numpy's per-call overhead, in the tick that crossed the
        stride's end).
        """
        return self.renderer().frame(t)

    def truth(self) -> dict[str, object]:
        return {
            "paretic_side": self.paretic,
            "events": {k: list(v) for k, v in self.true_events.items()},
            "strides": list(self.stride_log),
            "guidance": self.guidance,
            "learning": self.learning,
            "mean_asym_pct": dict(zip(("sp", "sl"), self.mean_asymmetry_pct())),
            "pull_scores": {s: list(sc.history) for s, sc in self.scores.items()},
        }

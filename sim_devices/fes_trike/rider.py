"""A virtual child with a spinal cord injury on the FES trike: leg mechanics, FES muscle torque, fatigue, spasms.

A model, never a recording: every rider is drawn from a seed around the nominal child below, and the muscle
torque it gives depends on the stimulation it receives, its crank angle, angular velocity, fatigue and chance.

**Legs (planar, recumbent trike).**  Hip at the origin, crank centre ahead of it; thigh ``l1`` and shank-to-pedal
``l2`` close a four-bar with the crank (``r``), so the knee and hip angles are functions of the crank angle
(two-link inverse kinematics; the knee is above the hip-pedal line).  Joint moments ``M`` map to the crank by
virtual work, ``tau_crank = sum_j M_j dphi_j/dtheta`` (the crank-Jacobian formulation of FES-cycling models:
Gfoehler & Lugner 2000, IEEE Trans. Rehabil. Eng. 8(2), thesis ref. [38]; the "kinematic effectiveness" of
hip and knee of Bellman, Cheng, Downey, Hass & Dixon 2016, IEEE Trans. Neural Syst. Rehabil. Eng. 24(12),
1373-1383, which also defines the stimulation windows as where that effectiveness is positive).  The legs add
an angle-dependent inertia ``J(theta) = sum m |dp_cm/dtheta|^2 + I_seg (dphi_seg/dtheta)^2`` (with the
``-1/2 J'(theta) omega^2`` term) and a gravity torque ``-dV/dtheta``.  Each quantity, and the passive and
force-length terms below, is tabulated over the crank angle at build time (720 points, nearest point in the
loop).

**Passive joint moments.**  The double-exponential elastic form of Riener & Edrich 1999 (J. Biomech. 32,
539-544), one term at each end of the joint's range, plus viscous damping; magnitudes scaled down for a child
(our choice: the adult values of that paper times ~0.5).

**FES muscle torque** (after Riener & Quintern 1997, Bioelectrochem. Bioenerg. 43; Riener & Fuhr 1998, IEEE
Trans. Rehabil. Eng. 6(2), 113-124, the muscle-activation model they use):
recruitment from the pulse charge ``Q = I * PW`` (a smooth ramp between a threshold and a saturation charge,
Durfee & MacLean 1989); first-order activation dynamics (time constants 0.1 s rising, 0.15 s falling, a
0.03 s transport delay); a force-length factor (Gaussian in the joint angle around the muscle's optimum) and a
Hill force-velocity factor ``(1 - v/vmax)/(1 + v/(0.25 vmax))`` on the joint's shortening velocity; the
quadriceps extend the knee, the hamstrings flex the knee and extend the hip, the gluteals extend the hip.

**Fatigue and recovery** (Riener, Quintern & Schmidt 1996, J. Biomech. 29; Riener & Fuhr 1998): a fitness
``f`` per muscle, ``df/dt = (f_min - f) a / T_fat + (1 - f)(1 - a) / T_rec``, multiplying its force.  Paralysed
muscle fatigues fast: ``T_fat`` drawn around 90 s of full activation, ``T_rec`` around 400 s, ``f_min`` 0.2.

**Spasticity.**  Bursts of involuntary extensor or flexor moment at the knee (0.5-2 s, 1-4 N m), triggered
as a Poisson process whose rate rises with the knee's stretch velocity (a velocity-dependent stretch reflex,
the clinical definition of spasticity, Lance 1980).

Noise and variation: segment lengths and masses, muscle strengths (left/right asymmetry), thresholds and
time constants are drawn per seed; the torque sensor adds noise.  All parameter values are ours, chosen in the
ranges of the cited papers scaled to a child of about 10 years (body mass ~30 kg).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np

from backend.domain.control.fes_stimulation import LEG_SIDES, MUSCLES

G = 9.81
N_TABLE = 720


@dataclass(frozen=True)
class RiderParams:
    """One child (defaults: the nominal child; :func:`draw_rider` varies them)."""

    name: str = "child"
    body_mass_kg: float = 30.0
    thigh_m: float = 0.33
    shank_m: float = 0.36          # knee to pedal spindle
    hip_to_crank_x_m: float = 0.55
    hip_to_crank_y_m: float = -0.05
    crank_m: float = 0.10
    thigh_mass_kg: float = 3.0
    shank_mass_kg: float = 2.0     # shank and foot
    #: peak isometric joint moment per muscle (N m), left then right
    max_moment_nm: dict[str, tuple[float, float]] = field(default_factory=lambda: {
        "quadriceps": (14.0, 12.0), "hamstrings": (8.0, 7.0), "gluteals": (10.0, 9.0)})
    #: recruitment: threshold and saturation pulse charge (nC = mA * us)
    charge_threshold_nc: float = 4000.0
    charge_saturation_nc: float = 18000.0
    tau_act_s: float = 0.10
    tau_deact_s: float = 0.15
    act_delay_s: float = 0.03
    fatigue_s: float = 90.0
    recovery_s: float = 400.0
    fitness_min: float = 0.2
    #: passive joint damping (N m s/rad) and elastic scale (our child scaling of Riener & Edrich 1999)
    joint_damping_nms: float = 0.3
    passive_scale: float = 0.5
    #: spasm rate at rest (1/s) and its rise per rad/s of knee stretch velocity
    spasm_rate_hz: float = 1.0 / 120.0
    spasm_rate_per_rad_s: float = 1.0 / 60.0
    spasm_max_nm: float = 4.0


def draw_rider(rng: np.random.Generator, base: RiderParams | None = None, spasticity: float = 1.0) -> RiderParams:
    """A rider drawn around ``base``: lengths +-4 %, masses +-10 %, strengths +-20 % per muscle and side,
    thresholds +-15 %, fatigue and recovery times +-25 %; ``spasticity`` scales the spasm rates."""
    b = base or RiderParams()

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi))

    strengths = {m: (v[0] * u(0.8, 1.2), v[1] * u(0.8, 1.2)) for m, v in b.max_moment_nm.items()}
    return RiderParams(
        name=b.name, body_mass_kg=b.body_mass_kg,
        thigh_m=b.thigh_m * u(0.96, 1.04), shank_m=b.shank_m * u(0.96, 1.04),
        hip_to_crank_x_m=b.hip_to_crank_x_m, hip_to_crank_y_m=b.hip_to_crank_y_m, crank_m=b.crank_m,
        thigh_mass_kg=b.thigh_mass_kg * u(0.9, 1.1), shank_mass_kg=b.shank_mass_kg * u(0.9, 1.1),
        max_moment_nm=strengths,
        charge_threshold_nc=b.charge_threshold_nc * u(0.85, 1.15),
        charge_saturation_nc=b.charge_saturation_nc * u(0.85, 1.15),
        tau_act_s=b.tau_act_s * u(0.8, 1.2), tau_deact_s=b.tau_deact_s * u(0.8, 1.2), act_delay_s=b.act_delay_s,
        fatigue_s=b.fatigue_s * u(0.75, 1.25), recovery_s=b.recovery_s * u(0.75, 1.25),
        fitness_min=b.fitness_min, joint_damping_nms=b.joint_damping_nms * u(0.8, 1.2),
        passive_scale=b.passive_scale * u(0.8, 1.2),
        spasm_rate_hz=b.spasm_rate_hz * spasticity, spasm_rate_per_rad_s=b.spasm_rate_per_rad_s * spasticity,
        spasm_max_nm=b.spasm_max_nm,
    )


@dataclass(frozen=True)
class LegTables:
    """Per-leg functions of the crank angle, tabulated on ``N_TABLE`` points over one revolution."""

    knee: np.ndarray      # knee flexion (rad, 0 = straight)
    hip: np.ndarray       # hip flexion (rad, thigh angle from the forward horizontal, positive up)
    dknee: np.ndarray     # d knee / d theta
    dhip: np.ndarray
    inertia: np.ndarray   # J(theta) of this leg at the crank (kg m^2)
    dinertia: np.ndarray  # dJ/dtheta
    gravity: np.ndarray   # -dV/dtheta (N m)


def leg_tables(p: RiderParams, phase_rad: float) -> LegTables:
    """Kinematics of one leg whose crank is at ``theta + phase_rad`` (0 for the left, pi for the right)."""
    th = np.linspace(0.0, 2 * math.pi, N_TABLE, endpoint=False) + phase_rad
    cx, cy, r, l1, l2 = p.hip_to_crank_x_m, p.hip_to_crank_y_m, p.crank_m, p.thigh_m, p.shank_m
    # 0 = crank up (top dead centre), pedalling direction: forward at the top (clockwise seen from the right)
    px, py = cx + r * np.sin(th), cy + r * np.cos(th)
    d = np.hypot(px, py)
    cos_knee_inner = np.clip((l1 ** 2 + l2 ** 2 - d ** 2) / (2 * l1 * l2), -1.0, 1.0)
    knee = math.pi - np.arccos(cos_knee_inner)                  # flexion
    alpha = np.arctan2(py, px)                                  # hip-pedal line
    cos_beta = np.clip((l1 ** 2 + d ** 2 - l2 ** 2) / (2 * l1 * d), -1.0, 1.0)
    hip = alpha + np.arccos(cos_beta)                           # thigh above the hip-pedal line
    kx, ky = l1 * np.cos(hip), l1 * np.sin(hip)
    step = 2 * math.pi / N_TABLE

    def deriv(x: np.ndarray) -> np.ndarray:
        return (np.roll(x, -1) - np.roll(x, 1)) / (2 * step)

    # centres of mass: mid-thigh, 0.45 of the shank from the knee; segment inertias as rods
    t_cx, t_cy = 0.5 * kx, 0.5 * ky
    s_cx, s_cy = kx + 0.45 * (px - kx), ky + 0.45 * (py - ky)
    shank_angle = np.unwrap(np.arctan2(py - ky, px - kx))
    i_thigh = p.thigh_mass_kg * l1 ** 2 / 12.0
    i_shank = p.shank_mass_kg * l2 ** 2 / 12.0
    J = (p.thigh_mass_kg * (deriv(t_cx) ** 2 + deriv(t_cy) ** 2) + i_thigh * deriv(np.unwrap(hip)) ** 2
         + p.shank_mass_kg * (deriv(s_cx) ** 2 + deriv(s_cy) ** 2) + i_shank * deriv(shank_angle) ** 2)
    V = G * (p.thigh_mass_kg * t_cy + p.shank_mass_kg * s_cy)
    return LegTables(knee, hip, deriv(knee), deriv(np.unwrap(hip)), J, deriv(J), -deriv(V))


def _passive(phi: float, lo: float, hi: float, scale: float) -> float:
    """Double-exponential elastic moment (Riener & Edrich 1999 form): pushes back near both range ends."""
    return scale * (2.0 * math.exp(-6.0 * (phi - lo)) - 2.0 * math.exp(6.0 * (phi - hi)))


#: joint range ends for the elastic terms (rad): knee flexion 0.1-2.3, hip flexion -0.2-1.9
KNEE_RANGE = (0.1, 2.3)
HIP_RANGE = (-0.2, 1.9)
#: optimal joint angles (rad) and widths of the force-length Gaussians; maximal shortening velocities (rad/s)
OPTIMUM = {"quadriceps": (1.1, 0.9), "hamstrings": (0.8, 0.9), "gluteals": (1.2, 1.0)}
V_MAX = {"quadriceps": 12.0, "hamstrings": 12.0, "gluteals": 10.0}
#: ``force_velocity``'s constants per muscle (``v_max``, ``0.25 v_max``, ``0.1 v_max``), for ``Rider.step``
_VQ, _VQ4, _VQ10 = V_MAX["quadriceps"], 0.25 * V_MAX["quadriceps"], 0.1 * V_MAX["quadriceps"]
_VH, _VH4, _VH10 = V_MAX["hamstrings"], 0.25 * V_MAX["hamstrings"], 0.1 * V_MAX["hamstrings"]
_VG, _VG4, _VG10 = V_MAX["gluteals"], 0.25 * V_MAX["gluteals"], 0.1 * V_MAX["gluteals"]


def force_velocity(v_short: float, v_max: float) -> float:
    """Hill's hyperbola for shortening (``v_short > 0``), a 1.3 plateau when lengthening fast."""
    if v_short >= 0.0:
        return max(0.0, (1.0 - v_short / v_max) / (1.0 + v_short / (0.25 * v_max)))
    return min(1.3, 1.0 - 0.3 * v_short / (0.1 * v_max))


def _leg_moment(muscle: float, omega: float, dk: float, dh: float, mq: float | None, mh: float | None,
                mg: float | None, fq: float, fh: float, fg: float) -> float:
    """``muscle`` plus one leg's FES moment at the crank (``Rider.step``): ``mq, mh, mg`` are ``M_max a f`` of
    quadriceps, hamstrings, gluteals (``None``: off), ``fq, fh, fg`` their force-length factors here, ``dk, dh``
    the knee's and hip's ``dphi/dtheta``.  :func:`force_velocity` is inlined (this runs every 2 ms) with the
    same operations in the same order, and the terms are added to ``muscle`` one by one as before, so the sum
    is the same to the bit."""
    knee_v, hip_v = dk * omega, dh * omega
    if mq is not None:  # knee extension: shortens when the knee extends (knee_v < 0)
        v = -knee_v
        if v >= 0.0:
            fv = (1.0 - v / _VQ) / (1.0 + v / _VQ4)
            fv = fv if fv > 0.0 else 0.0
        else:
            fv = 1.0 - 0.3 * v / _VQ10
            fv = fv if fv < 1.3 else 1.3
        muscle -= mq * fq * fv * dk
    if mh is not None:  # knee flexion and hip extension
        v = knee_v
        if v >= 0.0:
            fv1 = (1.0 - v / _VH) / (1.0 + v / _VH4)
            fv1 = fv1 if fv1 > 0.0 else 0.0
        else:
            fv1 = 1.0 - 0.3 * v / _VH10
            fv1 = fv1 if fv1 < 1.3 else 1.3
        v = -hip_v
        if v >= 0.0:
            fv2 = (1.0 - v / _VH) / (1.0 + v / _VH4)
            fv2 = fv2 if fv2 > 0.0 else 0.0
        else:
            fv2 = 1.0 - 0.3 * v / _VH10
            fv2 = fv2 if fv2 < 1.3 else 1.3
        muscle += mh * fh * (fv1 * dk - 0.5 * fv2 * dh)
    if mg is not None:  # hip extension
        v = -hip_v
        if v >= 0.0:
            fv = (1.0 - v / _VG) / (1.0 + v / _VG4)
            fv = fv if fv > 0.0 else 0.0
        else:
            fv = 1.0 - 0.3 * v / _VG10
            fv = fv if fv < 1.3 else 1.3
        muscle -= mg * fg * fv * dh
    return muscle


class Rider:
    """The child's state (activations, fitness, spasm) and the torques it applies at the crank."""

    def __init__(self, p: RiderParams, rng: np.random.Generator) -> None:
        self.p = p
        self.rng = rng
        self.legs = (leg_tables(p, 0.0), leg_tables(p, math.pi))
        self.keys = [(m, s) for s in LEG_SIDES for m in MUSCLES]
        # per channel, in ``keys`` order (lists: advance_muscles runs every read interval): activation, fitness,
        # dose (integral of delivered charge rate, nC * pulses / s * s); ``act``, ``fitness``, ``dose_nc_s`` are
        # their dict views by (muscle, side)
        self._act = [0.0] * len(self.keys)
        self._fit = [1.0] * len(self.keys)
        self._dose = [0.0] * len(self.keys)
        self._queue: list[tuple[float, tuple[float, ...]]] = []
        self._recruit: tuple[float, ...] = (0.0,) * len(self.keys)
        self.spasm_until = -1.0
        self.spasm_nm = 0.0
        self.spasm_side = 0
        self.spasms = 0
        self.muscle_torque_nm = 0.0
        self.passive_torque_nm = 0.0
        self._fast_rng = random.Random(int(rng.integers(0, 2 ** 31)))  # the per-step spasm draw (numpy is slow)
        #: the last delivered pattern and its recruitment (``stimulate`` is called every read interval, the
        #: pattern changes far less often)
        self._stim_key: tuple[tuple[float, float], ...] | None = None
        self._stim_recruit: tuple[float, ...] = ()
        self._stim_src: object = None
        self._m_max = [p.max_moment_nm[m][LEG_SIDES.index(side)] for m, side in self.keys]
        self._tabulate()
        self._muscle_factors()

    def recruitment(self, current_ma: float, pulse_width_us: float) -> float:
        q = max(current_ma, 0.0) * max(pulse_width_us, 0.0)
        lo, hi = self.p.charge_threshold_nc, self.p.charge_saturation_nc
        x = min(max((q - lo) / (hi - lo), 0.0), 1.0)
        return x * x * (3.0 - 2.0 * x)  # smooth ramp (the sigmoid recruitment curve)

    def stimulate(self, t_s: float, delivered: dict[tuple[str, str], tuple[float, float]]) -> None:
        """The stimulator's delivered (current, pulse width) per channel from ``t_s`` on.

        The recruitment is recomputed only when the pattern changed, and an entry equal to the last one queued is
        not queued again: taking it from the queue would set the same recruitment (the queue's times never
        decrease), so the activations are bit-identical to queueing every call.  ``delivered`` is read, never
        kept beyond its identity: a caller must not change a dict it has passed (the station passes a new dict
        when the pattern changes)."""
        if delivered is not self._stim_src:  # the station hands the same (unchanged) dict while nothing changes
            self._stim_src = delivered
            key = tuple(delivered.get(k, (0.0, 0.0)) for k in self.keys)
            if key != self._stim_key:
                self._stim_key = key
                self._stim_recruit = tuple(self.recruitment(*d) for d in key)
        if self._queue and self._queue[-1][1] is self._stim_recruit:
            return
        elif not self._queue and self._recruit is self._stim_recruit:
            return
        self._queue.append((t_s + self.p.act_delay_s, self._stim_recruit))

    def inertia(self, idx: int) -> tuple[float, float]:
        """Both legs' inertia at the crank and its derivative at table index ``idx`` (``_tabulate``'s sums)."""
        return self.inertia_table[idx], self.dinertia_table[idx]

    @property
    def act(self) -> dict[tuple[str, str], float]:
        """Activation per (muscle, side) (a copy)."""
        return dict(zip(self.keys, self._act))

    @property
    def fitness(self) -> dict[tuple[str, str], float]:
        """Fitness per (muscle, side) (a copy)."""
        return dict(zip(self.keys, self._fit))

    @property
    def dose_nc_s(self) -> dict[tuple[str, str], float]:
        """Delivered charge per (muscle, side), nC * pulses / s * s (a copy)."""
        return dict(zip(self.keys, self._dose))

    def advance_muscles(self, t_s: float, dt: float, stim_charge: dict[tuple[str, str], float]) -> None:
        """Advance activations, fitness and dose by ``dt`` from ``t_s`` (explicit Euler; the station calls it
        once per read interval, 10-20 ms, well below the 0.1 s activation time constant)."""
        queue = self._queue
        while queue and queue[0][0] <= t_s:
            self._recruit = queue.pop(0)[1]
        if dt <= 0.0:
            return
        p = self.p
        tau_act, tau_deact, f_min, t_fat, t_rec = p.tau_act_s, p.tau_deact_s, p.fitness_min, p.fatigue_s, \
            p.recovery_s
        act, fit, dose = self._act, self._fit, self._dose
        changed = False
        mm: list[float | None] = []   # _muscle_factors, in the same pass
        for i, (r, key, m_max) in enumerate(zip(self._recruit, self.keys, self._m_max)):
            a = act[i]
            f = fit[i]
            q = stim_charge.get(key, 0.0)
            if r == 0.0 and a == 0.0 and f == 1.0 and q == 0.0:
                mm.append(None)  # at rest and fully recovered: the update below leaves a, f and the dose as they are
                continue
            a += min(dt / (tau_act if r > a else tau_deact), 1.0) * (r - a)
            act[i] = a
            f += dt * ((f_min - f) * a / t_fat + (1.0 - f) * (1.0 - a) / t_rec)
            fit[i] = f
            dose[i] += dt * q
            changed = True
            mm.append(m_max * a * f if a > 1e-6 else None)
        if changed:
            self._mm = tuple(mm)
            self._any_muscle = any(v is not None for v in mm)

    def _muscle_factors(self) -> None:
        """Per leg (left, right) and muscle (quadriceps, hamstrings, gluteals), ``keys`` order: ``M_max a f``,
        the muscle's peak moment scaled by its activation and fitness, or ``None`` when the activation is below
        1e-6 (the muscle is off).  Activations and fitness change only in :meth:`advance_muscles`, so
        :meth:`step` (every 2 ms) reads these instead of recomputing them."""
        mm = tuple(m_max * a * f if a > 1e-6 else None
                   for m_max, a, f in zip(self._m_max, self._act, self._fit))
        self._mm = mm
        self._any_muscle = any(v is not None for v in mm)

    def _tabulate(self) -> None:
        """Per crank-table index: the elastic and gravity torque, the damping factor, and per leg the joint
        Jacobians and force-length factors (plain lists: the loop indexes them every 2 ms)."""
        p = self.p
        el = np.zeros(N_TABLE)
        d2 = np.zeros(N_TABLE)
        for leg in self.legs:
            knee_el = np.array([_passive(float(k), *KNEE_RANGE, p.passive_scale) for k in leg.knee])
            hip_el = np.array([_passive(float(h), *HIP_RANGE, p.passive_scale) for h in leg.hip])
            el += knee_el * leg.dknee + hip_el * leg.dhip + leg.gravity
            d2 += leg.dknee ** 2 + leg.dhip ** 2
        self._el, self._d2 = el.tolist(), d2.tolist()
        #: both legs' inertia at the crank and its derivative per table index (the station's loop reads them)
        self.inertia_table: list[float] = (self.legs[0].inertia + self.legs[1].inertia).tolist()
        self.dinertia_table: list[float] = (self.legs[0].dinertia + self.legs[1].dinertia).tolist()
        self._dk = [leg.dknee.tolist() for leg in self.legs]
        self._dh = [leg.dhip.tolist() for leg in self.legs]
        self._fl: list[dict[str, list[float]]] = []
        for leg in self.legs:
            fl = {}
            for m in MUSCLES:
                opt, width = OPTIMUM[m]
                joint = leg.hip if m == "gluteals" else leg.knee
                fl[m] = np.exp(-((joint - opt) / width) ** 2).tolist()
            self._fl.append(fl)
        #: per index, everything ``step`` reads, in one tuple: elastic/gravity torque, damping factor, then per leg
        #: (left, right) dknee, dhip and the force-length factors of quadriceps, hamstrings, gluteals
        self._rows = [(self._el[i], self._d2[i],
                       *[v for leg_i in (0, 1) for v in (self._dk[leg_i][i], self._dh[leg_i][i],
                                                          self._fl[leg_i]["quadriceps"][i],
                                                          self._fl[leg_i]["hamstrings"][i],
                                                          self._fl[leg_i]["gluteals"][i])])
                      for i in range(N_TABLE)]

    def step(self, t_s: float, dt: float, idx: int, omega: float) -> float:
        """The rider's torque at the crank (N m) at crank table index ``idx`` and speed ``omega``; spasms are
        drawn over ``dt``.  Joint moments map to the crank through ``dphi/dtheta`` (module docstring):
        quadriceps ``-M dknee``, hamstrings ``M dknee - M/2 dhip``, gluteals ``-M dhip``, each ``M = M_max a f
        FL(phi) FV(v)``, left leg then right (``_leg_moment``)."""
        p = self.p
        el, d2, dk0, dh0, fq0, fh0, fg0, dk1, dh1, fq1, fh1, fg1 = self._rows[idx]
        passive = el - p.joint_damping_nms * d2 * omega
        muscle = 0.0
        if self._any_muscle:
            mq0, mh0, mg0, mq1, mh1, mg1 = self._mm
            muscle = _leg_moment(muscle, omega, dk0, dh0, mq0, mh0, mg0, fq0, fh0, fg0)
            muscle = _leg_moment(muscle, omega, dk1, dh1, mq1, mh1, mg1, fq1, fh1, fg1)
        # spasms: a knee-extensor or -flexor burst; rate rises with the knee's stretch velocity
        spasm = 0.0
        if t_s < self.spasm_until:
            spasm = self.spasm_nm * (dk0 if self.spasm_side == 0 else dk1)
        else:
            stretch = abs(dk0 * omega)
            rate = p.spasm_rate_hz + p.spasm_rate_per_rad_s * stretch
            if self._fast_rng.random() < rate * dt:
                self.spasms += 1
                self.spasm_until = t_s + float(self.rng.uniform(0.5, 2.0))
                self.spasm_side = int(self.rng.integers(0, 2))
                sign = -1.0 if self.rng.random() < 0.6 else 1.0  # extensor spasms more often
                self.spasm_nm = sign * float(self.rng.uniform(1.0, p.spasm_max_nm))
        self.muscle_torque_nm = muscle
        self.passive_torque_nm = passive + spasm
        return muscle + passive + spasm

    def truth(self) -> dict[str, object]:
        return {
            "fitness": {f"{m}_{s}": round(f, 4) for (m, s), f in zip(self.keys, self._fit)},
            "spasms": self.spasms,
            "dose_uc": {f"{m}_{s}": round(d * 1e-3, 3) for (m, s), d in zip(self.keys, self._dose)},
        }

"""The virtual walker of the simulated SCKAFO station: a person with an incomplete SCI (ASIA C/D) on crutches.

What the SCKAFO paper's patient does (its "Mechanical design" section): the hip is under the patient's control, the
knee is weak (no rectus femoris: the orthosis locks it in stance and assists it in swing), the gait is slow with
crutches.  This model gives, per stride, the gait-cycle timing and what the feet and the leg do:

* **Timing.**  Cycle time per stride ``T_k = T (1 + cv z_k)`` (``z_k`` standard normal, clipped to +-2.5), the
  Table 2 part boundaries (0, 10, 23, 35, 50, 60, 73, 85, 100 % of the cycle) each moved by a small per-stride
  jitter, and a slow cadence drift (a sine of 60 s period, +-``drift`` of the cycle time).  The right leg's
  cycle is the reference; the left leg is half a cycle later (Table 2).
* **Feet.**  Which of the four planar sensors of each foot is loaded in each part is Table 1 (PS1 heel ... PS4
  toe); each sensor's own contact and release times are offset from the part boundary by a few ms, so the
  patterns pass through combinations not in Table 1 at the transitions (what a detector has to tolerate).
* **Hip.**  The patient's hip flexion ``theta_h = 10 + 20 cos(2 pi p)`` deg (``p`` the leg's cycle fraction:
  flexed at initial contact, extended at the end of stance; Winter's normal hip, Fig. 3 of the paper, shrunk
  for a slow gait).
* **Knee torques** (N m at the knee, flexion positive): the shank's gravity ``m_s g l_s sin(theta_h -
  theta_k)`` in swing (the shank hangs from the thigh the hip swings), the patient's own weak knee
  ``(1 - weakness)`` of a PD towards the normal knee trajectory, and in stance the body weight's flexion moment
  on the knee ``share(t) m g r`` (``r`` the knee's lever, 3 cm; the share rises over the loading response),
  which the lock holds (0.38 N m/kg, the paper's specification).
* **Cue.**  The patient follows the display's cue: 0 stand, 1 shift the weight (lift each foot in turn, for the
  calibration of the sensor thresholds), 2 walk.  Walking starts with the right foot's swing from standing
  (85 % of its cycle) and stops at the end of the stride in which the cue went back to 0.

Anthropometry: shank + foot mass 0.061 M and its centre of mass 0.25 m below the knee (Winter, *Biomechanics
and Motor Control of Human Movement*, Table 4.1, for a 1.7 m person).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np

#: Table 2: the part boundaries, % of the gait cycle (part i spans BOUNDS[i-1] .. BOUNDS[i])
BOUNDS_PCT = (0.0, 10.0, 23.0, 35.0, 50.0, 60.0, 73.0, 85.0, 100.0)
#: Table 1: the planar sensors (PS1..PS4) of the (right, left) foot in each part 1..8
TABLE1: dict[int, tuple[tuple[int, int, int, int], tuple[int, int, int, int]]] = {
    1: ((1, 0, 0, 0), (0, 0, 0, 1)), 2: ((1, 1, 0, 0), (0, 0, 0, 0)), 3: ((1, 1, 1, 0), (0, 0, 0, 0)),
    4: ((1, 1, 1, 1), (0, 0, 0, 0)), 5: ((0, 0, 0, 1), (1, 0, 0, 0)), 6: ((0, 0, 0, 0), (1, 1, 0, 0)),
    7: ((0, 0, 0, 0), (1, 1, 1, 0)), 8: ((0, 0, 0, 0), (1, 1, 1, 1))}
STANDING = ((1, 1, 1, 1), (1, 1, 1, 1))
G = 9.81


def part_of(p: float, bounds: tuple[float, ...] = BOUNDS_PCT) -> int:
    """The Table 2 part (1..8) at cycle fraction ``p`` in [0, 1): the first ``i`` with ``100 (p mod 1) <
    bounds[i]`` (8 if none)."""
    pct = 100.0 * (p % 1.0)
    for i in range(1, 9):
        if pct < bounds[i]:
            return i
    return 8


def _part_sorted(pct: float, bounds: tuple[float, ...]) -> int:
    """:func:`part_of` from the percentage, for ``bounds[1:9]`` in ascending order (a stride's bounds are): the
    first ``i >= 1`` with ``pct < bounds[i]`` is bisection's insertion point to the right."""
    i = bisect_right(bounds, pct, 1, 9)
    return i if i < 9 else 8


_KNEE_XS = (0.0, 0.12, 0.40, 0.60, 0.73, 0.90, 1.0)
_KNEE_YS = (5.0, 15.0, 5.0, 35.0, 60.0, 10.0, 5.0)


def normal_knee_deg(p: float) -> float:
    """A normal knee flexion over the cycle (Winter): 15 deg in loading response, ~5 at terminal stance, 60 at
    73 % (mid swing), back to 5 at initial contact; piecewise linear through those points."""
    return _interp_knee(p % 1.0)


def _interp_knee(x: float) -> float:
    """``np.interp(x, _KNEE_XS, _KNEE_YS)`` for ``0 <= x < 1`` in plain Python (it runs twice per 1 ms step):
    numpy's operations in numpy's order (``slope (x - x_j) + y_j``, ``y_j`` at a knot), so the same to the bit
    (``tests/unit/sckafo/test_sckafo_station.py``)."""
    xs, ys = _KNEE_XS, _KNEE_YS
    j = bisect_right(xs, x) - 1
    if j >= 6:
        return ys[6]
    if j < 0:
        return ys[0]
    if xs[j] == x:
        return ys[j]
    return (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j]) * (x - xs[j]) + ys[j]


@dataclass(frozen=True)
class WalkerParams:
    body_mass_kg: float = 70.0
    cycle_s: float = 1.9                 # slow gait on crutches (normal ~1.1 s)
    cycle_cv: float = 0.05               # stride-to-stride variation
    drift: float = 0.06                  # slow cadence drift, fraction of the cycle time
    boundary_jitter_pct: float = 1.0     # per-stride jitter of each Table 2 boundary
    sensor_skew_s: float = 0.008         # each sensor's own contact/release offset (sd)
    weakness: float = 0.8                # 0: a normal knee, 1: no voluntary knee torque
    knee_lever_m: float = 0.03           # body weight's flexion lever at the knee in stance


class Walker:
    """The stride timing and the leg's state at time ``t`` (see the module docstring)."""

    def __init__(self, params: WalkerParams, rng: np.random.Generator) -> None:
        self.p = params
        self.rng = rng
        self.mode = 0            # the cue being followed: 0 stand, 1 weight shift, 2 walk
        self.walking = False
        self.stop_requested = False
        self.t_cycle0 = 0.0      # start of the right leg's current cycle (p = 0)
        self.cycle_s = params.cycle_s
        self.bounds: tuple[float, ...] = BOUNDS_PCT
        self.p_now = 0.0
        self.shift_t0 = 0.0
        self._skew = rng.normal(0.0, params.sensor_skew_s, size=(2, 4))
        self._stride_consts()
        self._part: int | None = None   # part() of the current state (None: to compute)
        m_s, l_s = 0.061 * params.body_mass_kg, 0.25
        self._gravity_nm = m_s * G * l_s   # the shank's gravity moment's factor (knee_torque_nm)

    def _stride_consts(self) -> None:
        """Per stride: each sensor's offset as a fraction of the cycle, and whether the bounds are in order."""
        self._skew_frac = [[float(v) / self.cycle_s for v in row] for row in self._skew]
        b = self.bounds
        self._sorted = all(b[i] <= b[i + 1] for i in range(1, 8))

    def set_cue(self, t_s: float, cue: int) -> None:
        if cue == self.mode:
            return
        if cue == 2 and not self.walking:
            self.walking, self.stop_requested = True, False
            self._new_stride(t_s)
            self.t_cycle0 = t_s - 0.85 * self.cycle_s   # from standing: the right foot lifts (its 85 %)
        elif cue != 2 and self.walking:
            self.stop_requested = True
        if cue == 1:
            self.shift_t0 = t_s
        self.mode = cue
        self._part = None

    def _new_stride(self, t_s: float) -> None:
        p, r = self.p, self.rng
        z = float(np.clip(r.standard_normal(), -2.5, 2.5))
        slow = 1.0 + p.drift * math.sin(2 * math.pi * t_s / 60.0)
        self.cycle_s = p.cycle_s * slow * (1.0 + p.cycle_cv * z)
        inner = [b + float(r.normal(0.0, p.boundary_jitter_pct)) for b in BOUNDS_PCT[1:-1]]
        self.bounds = (0.0, *sorted(inner), 100.0)
        self._skew = r.normal(0.0, p.sensor_skew_s, size=(2, 4))
        self._stride_consts()
        self._part = None

    def advance(self, t_s: float) -> None:
        if not self.walking:
            return
        while t_s - self.t_cycle0 >= self.cycle_s:
            self.t_cycle0 += self.cycle_s
            if self.stop_requested:
                self.walking = False
                self._part = None
                return
            self._new_stride(self.t_cycle0)
        self.p_now = (t_s - self.t_cycle0) / self.cycle_s
        self._part = None

    def part(self) -> int:
        """The true Table 2 part now (0: standing); kept until the state changes (it is asked for several
        times per step)."""
        part = self._part
        if part is None:
            part = self._part = (self._part_at(self.p_now) if self.walking else 0)
        return part

    def _part_at(self, p: float) -> int:
        """``part_of(p, self.bounds)``, by bisection when the stride's bounds are in order."""
        return _part_sorted(100.0 * (p % 1.0), self.bounds) if self._sorted else part_of(p, self.bounds)

    def contacts(self, t_s: float) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """Which sensors are truly loaded, each with its own small timing offset at the transitions."""
        if not self.walking:
            if self.mode == 1:   # weight shift: stand, lift the right foot, stand, lift the left foot (8 s)
                ph = ((t_s - self.shift_t0) % 8.0) / 8.0
                none = (0, 0, 0, 0)
                return (none, STANDING[1]) if 0.3 <= ph < 0.5 else (STANDING[0], none) if 0.8 <= ph < 1.0 \
                    else STANDING
            return STANDING
        p_now, part_at = self.p_now, self._part_at
        s0, s1 = self._skew_frac
        return (tuple([TABLE1[part_at(p_now + s0[k])][0][k] for k in range(4)]),
                tuple([TABLE1[part_at(p_now + s1[k])][1][k] for k in range(4)]))

    def leg_phase(self, leg: int) -> float:
        """The leg's own cycle fraction (the left leg half a cycle after the right)."""
        return (self.p_now - 0.5 * leg) % 1.0

    def stance(self, leg: int) -> bool:
        if not self.walking:
            return True
        part = self.part()
        return part in (1, 2, 3, 4, 5) if leg == 0 else part in (1, 5, 6, 7, 8)

    def hip_deg(self, leg: int) -> float:
        return 10.0 + 20.0 * math.cos(2 * math.pi * self.leg_phase(leg)) if self.walking else 0.0

    def knee_torque_nm(self, leg: int, knee_rad: float, knee_rate_rad_s: float) -> float:
        """The leg's torque at the knee (flexion positive) from gravity, the weak knee and, in stance, the body
        weight (what the lock holds)."""
        p = self.p
        walking = self.walking
        phase = (self.p_now - 0.5 * leg) % 1.0                   # leg_phase(leg)
        hip = 10.0 + 20.0 * math.cos(2 * math.pi * phase) if walking else 0.0
        shank = math.radians(hip) - knee_rad
        tau = self._gravity_nm * math.sin(shank)
        target = math.radians(_interp_knee(phase % 1.0)) if walking else math.radians(5.0)
        tau += (1.0 - p.weakness) * (30.0 * (target - knee_rad) - 1.0 * knee_rate_rad_s)
        if self.stance(leg):
            own = phase if walking else 0.3
            share = min(1.0, own / 0.06) if own < 0.6 else 0.3
            tau += (share if walking else 0.5) * p.body_mass_kg * G * p.knee_lever_m
        return tau

"""Active work-rate estimation during robot-assisted gait (Pennycott thesis, sections 4.3.3-4.3.9, Fig. 4.10).

The Lokomat drives the legs along a position-controlled reference gait, so the *net* work rate at a
given point of the gait is the same whether the subject is passive or active; whatever the subject
contributes, the machine's actuators contribute less.  The subject's active work rate on a segment is
therefore the difference between the machine's power there in passive walking (predicted by a passive
force model fitted beforehand) and its measured power now (eqs. 4.9-4.10):

    W_S,upper = (F1^P dx1/dth1 + F2^P dx2/dth1 - F1^A dx1/dth1 - F2^A dx2/dth1) dth1/dt        (4.9)
    W_S,lower = (F1^P dx1/dth2 + F2^P dx2/dth2 - F1^A dx1/dth2 - F2^A dx2/dth2) dth2/dt        (4.10)

with the moment arms of eqs. 4.11-4.14 and the angle conversion of eqs. 4.15-4.18
(:mod:`backend.domain.analysis.lokomat_geometry`).  The four segment powers (upper/lower, left/right) are
summed as absolute values (eq. 4.32), low-pass filtered at 1.2 rad/s (rise time ~1.8 s, section 4.3.7)
and the mean apparent work rate of passive walking is subtracted (eq. 4.41).

Discrete form (our choice, stated): the Lokomat gives angles, not angular velocities, sampled at 5 Hz.
We use eqs. 4.3-4.4 literally, as work over the interval between two samples divided by its length:
``W = (Q(mid) * delta_theta) / delta_t`` where the generalized force difference ``Q`` uses the moment
arms at the mid-interval angles and the force differences averaged over the interval's two ends (the
midpoint/trapezoidal rule for ``integral F dx``).  This is exact for a constant force and needs no
numerical differentiation.  The filter is discretised exactly for the interval's (constant) power,
``y += (1 - exp(-w dt)) (u - y)``, so it stays correct under sample jitter and drop-outs.

Bias of the absolute-value sum (thesis 4.3.7, eqs. 4.33-4.40) -- shown to the clinician with the estimate
---------------------------------------------------------------------------------------------------------
1. *Partition by segment.*  Eq. 4.32 sums |.| per segment.  An interaction term ``X`` that moves work
   between the upper and lower segment (the thesis's internal knee force, ``X = (F_r^A - F_r^P) L
   dth1/dt cos(phi)``; in a joint-torque model, the knee torque's reaction on the thigh, ``X =
   tau_knee * dth1/dt``) cancels in the plain sum but not in the sum of moduli: the estimate is
   ``|W_up + X| + |W_low - X|`` (eq. 4.40) instead of ``|W_up| + |W_low|``.  The distortion lies in
   ``[-2|X|, 2|X|]`` (:func:`internal_force_bias_w`).
2. *Noise rectification.*  A zero-mean error ``e`` (sd ``s``) of the passive model gives
   ``E|e| = s sqrt(2/pi)`` per segment in passive walking: the positive offset that eq. 4.41 removes.
   With active power ``P`` on a segment, ``E|P + e| - |P|`` shrinks towards 0, so after the offset
   removal the estimate reads *low* by up to the offset (:func:`expected_estimate_bias_w`, the
   "expected size" to display next to the estimate).
3. A subject pushing *against* the motion (eccentric work) also raises the estimate, because of the
   moduli; the thesis (4.5) saw this in the final passive phase and recommends not showing the estimate
   to the subject there.

Measured on the simulator (docs/work_rate.md): item 2 dominates.  With passive fits of 75-85 % the
offset is 5-8 W, and a subject truly producing 14 W reads about 7 W (5 Hz) or 8 W (100 Hz).  We therefore
also offer ``corrected_w`` (our extension, not the thesis's): each segment's filtered modulus is mapped
back through the folded-normal mean (:func:`rectification_corrected_w`) before summing.  It reads within
a few percent of the truth at 100 Hz and 80-85 % of it at 5 Hz (the rest is lost to the 5 Hz sampling of
the gait), at the price of a +2-3 W reading for a passive subject.  ``estimate_w`` stays the thesis's.

Runtime use: :class:`WorkRateEstimator` is the step object the loop calls once per orthosis sample
(plain Python, no numpy).  The passive model is fitted at the end of the passive phase with
:func:`backend.domain.analysis.passive_force_model.calibrate_passive_model`, which also computes the
offset of eq. 4.41 and returns a ready estimator.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Callable, Mapping, Protocol, Sequence

import numpy as np
from numpy.typing import NDArray

from backend.domain.analysis.lokomat_geometry import (
    LOKOMAT_GEOMETRY,
    THREE_HALVES_PI,
    LokomatGeometry,
    segment_angles_array,
)

# ----------------------------------------------------------------------------------------- channel names


@dataclass(frozen=True, slots=True)
class LegChannels:
    """Channel names of one leg in the orthosis stream: joint angles (rad) and drive forces (N).

    ``hip_force`` is actuator 1 (hip drive, F1), ``knee_force`` actuator 2 (knee drive, F2).  A force is
    positive when it pushes the drive longer, so the machine's power is ``F * dx/dt`` (eq. 4.1).
    """

    side: str
    hip_angle: str
    knee_angle: str
    hip_force: str
    knee_force: str


LEFT = LegChannels("left", "left_hip_angle_rad", "left_knee_angle_rad", "left_hip_force_n", "left_knee_force_n")
RIGHT = LegChannels(
    "right", "right_hip_angle_rad", "right_knee_angle_rad", "right_hip_force_n", "right_knee_force_n"
)
LEGS: tuple[LegChannels, LegChannels] = (LEFT, RIGHT)
ANGLE_CHANNELS: tuple[str, ...] = tuple(c for leg in LEGS for c in (leg.hip_angle, leg.knee_angle))
FORCE_CHANNELS: tuple[str, ...] = tuple(c for leg in LEGS for c in (leg.hip_force, leg.knee_force))
#: order of the four segment powers everywhere in this module
SEGMENTS: tuple[str, str, str, str] = ("upper_left", "lower_left", "upper_right", "lower_right")
#: name of the orthosis stream of the Lokomat station
ORTHOSIS_STREAM = "orthosis"

#: low-pass bandwidth of thesis section 4.3.7
FILTER_BANDWIDTH_RAD_S = 1.2


# --------------------------------------------------------------------------------- segment powers (4.9-10)


def segment_active_powers_w(
    f1_passive_n: float,
    f2_passive_n: float,
    f1_n: float,
    f2_n: float,
    theta1_rad: float,
    theta2_rad: float,
    dtheta1_rad_s: float,
    dtheta2_rad_s: float,
    geometry: LokomatGeometry = LOKOMAT_GEOMETRY,
) -> tuple[float, float]:
    """Continuous-time eqs. 4.9-4.10 for one leg: ``(W_S,upper, W_S,lower)`` in W."""
    a11, a21, a22 = geometry.moment_arms(theta1_rad, theta2_rad)
    df1 = f1_passive_n - f1_n
    df2 = f2_passive_n - f2_n
    return (df1 * a11 + df2 * a21) * dtheta1_rad_s, (df2 * a22) * dtheta2_rad_s


def interval_segment_powers_w(
    theta_h0_rad: float,
    theta_k0_rad: float,
    df1_0_n: float,
    df2_0_n: float,
    theta_h1_rad: float,
    theta_k1_rad: float,
    df1_1_n: float,
    df2_1_n: float,
    dt_s: float,
    geometry: LokomatGeometry = LOKOMAT_GEOMETRY,
) -> tuple[float, float]:
    """Discrete eqs. 4.3-4.4 / 4.9-4.10 over one sampling interval of one leg.

    ``df*`` are passive-minus-measured drive forces ``F^P - F^A`` at the interval's two ends.  Returns
    the mean active power on the upper and lower segment over the interval, in W.
    """
    th_mid = 0.5 * (theta_h0_rad + theta_h1_rad)
    tk_mid = 0.5 * (theta_k0_rad + theta_k1_rad)
    t1 = THREE_HALVES_PI + th_mid  # eq. 4.15
    a11, a21, a22 = geometry.moment_arms(t1, t1 - tk_mid)  # eq. 4.16
    dth1 = theta_h1_rad - theta_h0_rad  # eq. 4.17
    dth2 = dth1 - (theta_k1_rad - theta_k0_rad)  # eq. 4.18
    df1 = 0.5 * (df1_0_n + df1_1_n)
    df2 = 0.5 * (df2_0_n + df2_1_n)
    return (df1 * a11 + df2 * a21) * dth1 / dt_s, (df2 * a22) * dth2 / dt_s


def total_work_rate_w(segment_powers_w: Sequence[float]) -> float:
    """Eq. 4.32: sum of the absolute segment work rates."""
    return sum(abs(p) for p in segment_powers_w)


# -------------------------------------------------------------------------------------------- filter


def rise_time_s(bandwidth_rad_s: float = FILTER_BANDWIDTH_RAD_S) -> float:
    """10-90 % rise time of the first-order low-pass ``w / (s + w)``: ``ln(9) / w`` (1.83 s at 1.2 rad/s)."""
    return math.log(9.0) / bandwidth_rad_s


class FirstOrderLowPass:
    """First-order low-pass ``w / (s + w)`` (thesis 4.3.7: 1.2 rad/s, rise time 1.8 s), plain Python.

    ``update(u, dt_s)`` treats ``u`` as constant over the last ``dt_s`` (exact ZOH discretisation), so
    irregular intervals need no special care.
    """

    __slots__ = ("bandwidth_rad_s", "y")

    def __init__(self, bandwidth_rad_s: float = FILTER_BANDWIDTH_RAD_S, y0: float = 0.0) -> None:
        if bandwidth_rad_s <= 0.0:
            raise ValueError("bandwidth must be positive")
        self.bandwidth_rad_s = bandwidth_rad_s
        self.y = y0

    def update(self, u: float, dt_s: float) -> float:
        self.y += (1.0 - math.exp(-self.bandwidth_rad_s * dt_s)) * (u - self.y)
        return self.y

    def reset(self, y0: float = 0.0) -> None:
        self.y = y0


def low_pass_series(
    u: Sequence[float] | NDArray[np.float64],
    dt_s: Sequence[float] | NDArray[np.float64],
    bandwidth_rad_s: float = FILTER_BANDWIDTH_RAD_S,
    y0: float = 0.0,
) -> NDArray[np.float64]:
    """Filter a series whose ``u[i]`` holds for ``dt_s[i]`` (same discretisation as the step object)."""
    x = np.asarray(u, dtype=float)
    d = np.asarray(dt_s, dtype=float)
    y = np.empty_like(x)
    f = FirstOrderLowPass(bandwidth_rad_s, y0)
    for i in range(x.size):
        y[i] = f.update(float(x[i]), float(d[i]))
    return y


# ------------------------------------------------------------------------------------------ offset (4.41)


def passive_offset_w(apparent_work_rate_w: Sequence[float] | NDArray[np.float64]) -> float:
    """Eq. 4.41: mean apparent work rate over the passive samples, subtracted from the estimate."""
    a = np.asarray(apparent_work_rate_w, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        raise ValueError("no passive samples to compute the offset from")
    return float(a.mean())


# -------------------------------------------------------------------------------------------- bias (4.40)


def internal_force_bias_w(upper_w: float, lower_w: float, interaction_w: float) -> float:
    """Distortion of eq. 4.40: ``|W_up + X| + |W_low - X| - (|W_up| + |W_low|)``, within ``[-2|X|, 2|X|]``."""
    return abs(upper_w + interaction_w) + abs(lower_w - interaction_w) - abs(upper_w) - abs(lower_w)


def expected_abs_w(mean_w: float, sd_w: float) -> float:
    """``E|P + e|`` for ``e ~ N(0, sd^2)`` (mean of a folded normal distribution)."""
    if sd_w <= 0.0:
        return abs(mean_w)
    z = mean_w / sd_w
    return sd_w * math.sqrt(2.0 / math.pi) * math.exp(-0.5 * z * z) + mean_w * math.erf(z / math.sqrt(2.0))


def expected_estimate_bias_w(segment_powers_w: Sequence[float], residual_sd_w: Sequence[float]) -> float:
    """Expected error of the offset-corrected estimate from noise rectification (module docstring, item 2).

    ``segment_powers_w`` are the true active powers of the four segments, ``residual_sd_w`` the sd of
    each segment's apparent power in passive walking (the passive model's error, see
    ``PassiveCalibration.segment_residual_sd_w``).  The offset of eq. 4.41 is ``sum E|e_i|``; the
    expected estimate is ``sum E|P_i + e_i|``; the returned bias is their difference minus the true
    ``sum |P_i|``: 0 at zero power, towards ``-offset`` when ``|P_i| >> sd_i``.  Segment powers that vary
    within the gait cycle are treated at their given values (call it per phase and average for more).
    """
    if len(segment_powers_w) != len(residual_sd_w):
        raise ValueError("one residual sd per segment power")
    bias = 0.0
    for p, s in zip(segment_powers_w, residual_sd_w):
        bias += expected_abs_w(p, s) - abs(p) - expected_abs_w(0.0, s)
    return bias


def display_bias_range_w(level_w: float, residual_sd_w: Sequence[float]) -> tuple[float, float]:
    """For display: the expected noise-rectification bias at an active level ``level_w`` (W, eq. 4.32 sum).

    Returns ``(bias_if_power_evenly_spread, bias_if_power_in_one_segment)``: two bracketing cases of how
    the subject's power is shared between the four segments.
    """
    n = len(residual_sd_w)
    even = expected_estimate_bias_w([level_w / n] * n, residual_sd_w)
    one = expected_estimate_bias_w([level_w] + [0.0] * (n - 1), residual_sd_w)
    return even, one


def _folded_mean_unit(z: float) -> float:
    """``E|z + e|`` for ``e ~ N(0, 1)``."""
    return math.sqrt(2.0 / math.pi) * math.exp(-0.5 * z * z) + z * math.erf(z / math.sqrt(2.0))


_Z_GRID: tuple[float, ...] = tuple(0.02 * i for i in range(0, 501))  # 0 .. 10
_M_GRID: tuple[float, ...] = tuple(_folded_mean_unit(z) for z in _Z_GRID)  # strictly increasing


def rectification_corrected_w(mean_abs_w: float, noise_mean_abs_w: float) -> float:
    """Invert the noise rectification of one segment (our extension, not in the thesis).

    ``mean_abs_w`` is the filtered ``|W_S,segment|``; ``noise_mean_abs_w`` the same quantity in passive
    walking (the segment's share of the offset of eq. 4.41).  Treating the segment power as a constant
    ``P`` plus Gaussian error of sd ``s = noise_mean_abs_w / sqrt(2/pi)``, solves ``E|P + e| = mean_abs_w``
    for ``|P|`` (0 when the reading is at or below the passive level).  Plain Python, a table lookup.
    """
    if noise_mean_abs_w <= 0.0:
        return max(0.0, mean_abs_w)
    sd = noise_mean_abs_w / _M_GRID[0]
    m = mean_abs_w / sd
    if m <= _M_GRID[0]:
        return 0.0
    if m >= _M_GRID[-1]:
        return mean_abs_w
    j = bisect.bisect_right(_M_GRID, m)
    # the table brackets the root; bisection on the folded mean refines it (linear interpolation alone is off
    # by up to 25 % near z = 0, where E|z + e| is flat: found by the property test)
    lo, hi = _Z_GRID[j - 1], _Z_GRID[j]
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if expected_abs_w(mid, 1.0) < m:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) * sd


# ---------------------------------------------------------------------------------------- step object


@dataclass(frozen=True, slots=True)
class WorkRateEstimate:
    """One output of :class:`WorkRateEstimator` for the interval ending at ``t_s``.

    ``segments_w`` in :data:`SEGMENTS` order (eqs. 4.9-4.10, signed), ``raw_w`` their absolute sum (4.32),
    ``filtered_w`` after the 1.2 rad/s low-pass, ``estimate_w = filtered_w - offset_w`` (4.41; not clipped,
    it can read slightly negative in passive walking).  ``corrected_w`` (only when the estimator was
    given per-segment passive levels) is our rectification-corrected estimate: each segment's filtered
    modulus passed through :func:`rectification_corrected_w`, then summed.
    """

    t_s: float
    segments_w: tuple[float, float, float, float]
    raw_w: float
    filtered_w: float
    estimate_w: float
    corrected_w: float | None = None


PassiveMap = Callable[[float, float], float]


class ArrayPassiveMap(Protocol):
    """A fitted passive map evaluated over whole recordings (what ``design.static_maps`` fits)."""

    def predict(
        self, theta_h_rad: NDArray[np.float64], theta_k_rad: NDArray[np.float64]
    ) -> NDArray[np.float64]: ...


class ArrayPassiveMaps(Protocol):
    """The offline estimate's maps by force channel: a mapping or a :class:`PassiveForceModel`."""

    def __getitem__(self, channel: str, /) -> ArrayPassiveMap: ...


class WorkRateEstimator:
    """Runtime active work-rate estimator (thesis Fig. 4.10): call :meth:`update` once per orthosis sample.

    ``passive_maps`` maps each force channel (:data:`FORCE_CHANNELS`) to a passive force model
    ``F^P(theta_h_rad, theta_k_rad)`` in N (a fitted static map).  ``offset_w`` is eq. 4.41's passive
    offset.  ``segment_noise_w`` (optional, the four segments' mean ``|W|`` in passive walking, whose sum
    is the offset) enables the rectification-corrected output ``corrected_w``.  A sample lacking a channel or
    holding a non-finite value returns ``None`` and breaks the
    interval chain (no work is computed across the gap); so does a gap longer than ``max_gap_s``.  The
    filter holds its value through gaps.
    """

    __slots__ = ("_maps", "offset_w", "geometry", "max_gap_s", "_filter", "_prev", "last", "_noise", "_seg_filters")

    def __init__(
        self,
        passive_maps: Mapping[str, PassiveMap],
        offset_w: float = 0.0,
        bandwidth_rad_s: float = FILTER_BANDWIDTH_RAD_S,
        geometry: LokomatGeometry = LOKOMAT_GEOMETRY,
        max_gap_s: float = 1.0,
        segment_noise_w: Sequence[float] | None = None,
    ) -> None:
        missing = [c for c in FORCE_CHANNELS if c not in passive_maps]
        if missing:
            raise ValueError(f"passive model lacks {missing}")
        self._maps = tuple(
            (passive_maps[leg.hip_force], passive_maps[leg.knee_force]) for leg in LEGS
        )
        self.offset_w = float(offset_w)
        self.geometry = geometry
        self.max_gap_s = max_gap_s
        self._filter = FirstOrderLowPass(bandwidth_rad_s)
        self._prev: tuple[float, tuple[tuple[float, float, float, float], ...]] | None = None
        self.last: WorkRateEstimate | None = None
        if segment_noise_w is not None and len(segment_noise_w) != 4:
            raise ValueError("segment_noise_w needs one value per segment")
        self._noise = None if segment_noise_w is None else tuple(float(x) for x in segment_noise_w)
        self._seg_filters = tuple(FirstOrderLowPass(bandwidth_rad_s) for _ in range(4))

    def reset(self) -> None:
        """Forget the previous sample and zero the filters."""
        self._prev = None
        self._filter.reset()
        for f in self._seg_filters:
            f.reset()
        self.last = None

    def update(self, t_s: float, values: Mapping[str, float]) -> WorkRateEstimate | None:
        """Take one sample (channel -> value); return the estimate for the interval it closes, if any."""
        legs: list[tuple[float, float, float, float]] = []
        for leg, (map1, map2) in zip(LEGS, self._maps):
            try:
                th = values[leg.hip_angle]
                tk = values[leg.knee_angle]
                f1 = values[leg.hip_force]
                f2 = values[leg.knee_force]
            except KeyError:
                self._prev = None
                return None
            if not (math.isfinite(th) and math.isfinite(tk) and math.isfinite(f1) and math.isfinite(f2)):
                self._prev = None
                return None
            legs.append((th, tk, map1(th, tk) - f1, map2(th, tk) - f2))
        cur = (t_s, tuple(legs))
        prev = self._prev
        self._prev = cur
        if prev is None:
            return None
        dt = t_s - prev[0]
        if dt <= 0.0 or dt > self.max_gap_s:
            return None
        g = self.geometry
        (th0, tk0, a0, b0), (uh0, uk0, c0, d0) = prev[1]
        (th1, tk1, a1, b1), (uh1, uk1, c1, d1) = legs
        ul, ll = interval_segment_powers_w(th0, tk0, a0, b0, th1, tk1, a1, b1, dt, g)
        ur, lr = interval_segment_powers_w(uh0, uk0, c0, d0, uh1, uk1, c1, d1, dt, g)
        raw = abs(ul) + abs(ll) + abs(ur) + abs(lr)  # eq. 4.32
        y = self._filter.update(raw, dt)
        corrected = None
        if self._noise is not None:
            lp0, lp1, lp2, lp3 = self._seg_filters
            n0, n1, n2, n3 = self._noise
            corrected = (
                rectification_corrected_w(lp0.update(abs(ul), dt), n0)
                + rectification_corrected_w(lp1.update(abs(ll), dt), n1)
                + rectification_corrected_w(lp2.update(abs(ur), dt), n2)
                + rectification_corrected_w(lp3.update(abs(lr), dt), n3)
            )
        est = WorkRateEstimate(t_s, (ul, ll, ur, lr), raw, y, y - self.offset_w, corrected)
        self.last = est
        return est


# ------------------------------------------------------------------------------------ offline (numpy)


def segment_powers_offline(
    passive_maps: ArrayPassiveMaps,
    t_s: NDArray[np.float64],
    values: Mapping[str, NDArray[np.float64]],
    geometry: LokomatGeometry = LOKOMAT_GEOMETRY,
    max_gap_s: float = 1.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Vectorised :class:`WorkRateEstimator` arithmetic over a recorded series (calibration, analysis).

    ``passive_maps[channel]`` must offer ``predict(theta_h, theta_k)`` (a fitted static map).  Returns
    ``(t_end_s, segments_w)``: for each valid interval its end time and the four segment powers
    (shape ``(n, 4)``, :data:`SEGMENTS` order).  Intervals with a non-finite value at either end, or
    longer than ``max_gap_s``, are dropped.
    """
    t = np.asarray(t_s, dtype=float)
    cols = []
    ok = np.isfinite(t)
    for leg in LEGS:
        th = np.asarray(values[leg.hip_angle], dtype=float)
        tk = np.asarray(values[leg.knee_angle], dtype=float)
        f1 = np.asarray(values[leg.hip_force], dtype=float)
        f2 = np.asarray(values[leg.knee_force], dtype=float)
        ok &= np.isfinite(th) & np.isfinite(tk) & np.isfinite(f1) & np.isfinite(f2)
        cols.append((th, tk, f1, f2, leg))
    seg = []
    dt = np.diff(t)
    valid = ok[1:] & ok[:-1] & (dt > 0.0) & (dt <= max_gap_s)
    dt_safe = np.where(valid, dt, 1.0)
    for th, tk, f1, f2, leg in cols:
        th0 = np.where(ok, th, 0.0)
        tk0 = np.where(ok, tk, 0.0)
        df1 = np.where(ok, passive_maps[leg.hip_force].predict(th0, tk0) - f1, 0.0)
        df2 = np.where(ok, passive_maps[leg.knee_force].predict(th0, tk0) - f2, 0.0)
        th_mid = 0.5 * (th0[1:] + th0[:-1])
        tk_mid = 0.5 * (tk0[1:] + tk0[:-1])
        t1, t2 = segment_angles_array(th_mid, tk_mid)
        a11, a21, a22 = geometry.moment_arms_array(t1, t2)
        dth1 = np.diff(th0)
        dth2 = dth1 - np.diff(tk0)
        m1 = 0.5 * (df1[1:] + df1[:-1])
        m2 = 0.5 * (df2[1:] + df2[:-1])
        seg.append((m1 * a11 + m2 * a21) * dth1 / dt_safe)
        seg.append((m2 * a22) * dth2 / dt_safe)
    segments = np.column_stack(seg)[valid]
    return t[1:][valid], dt[valid], segments


def estimate_offline(
    passive_maps: ArrayPassiveMaps,
    t_s: NDArray[np.float64],
    values: Mapping[str, NDArray[np.float64]],
    offset_w: float = 0.0,
    bandwidth_rad_s: float = FILTER_BANDWIDTH_RAD_S,
    geometry: LokomatGeometry = LOKOMAT_GEOMETRY,
    max_gap_s: float = 1.0,
) -> dict[str, NDArray[np.float64]]:
    """Whole-series estimate: ``t_s``, ``segments_w``, ``raw_w`` (4.32), ``filtered_w``, ``estimate_w`` (4.41)."""
    t_end, dt, seg = segment_powers_offline(passive_maps, t_s, values, geometry, max_gap_s)
    raw = np.abs(seg).sum(axis=1)
    filt = low_pass_series(raw, dt, bandwidth_rad_s)
    return {"t_s": t_end, "segments_w": seg, "raw_w": raw, "filtered_w": filt, "estimate_w": filt - offset_w}

"""Signed, gait-phase-resolved estimate of the subject's active power in the Lokomat (our method; docs/work_rate.md).

Why.  The thesis's estimate (eq. 4.32) sums the *moduli* of the four segment powers.  Every passive-model
error then adds to it (rectification), whatever its sign, so the offset of eq. 4.41 has to be subtracted and the
estimate reads low by up to that offset once the subject works (docs/work_rate.md, eqs. WR.3-WR.4).  The
estimate here keeps the sign and resolves the passive-model error by gait phase instead:

    P_hat(t) = LPF{ sum_seg dQ_seg(t) * dTheta_seg/dphi(phi(t)) * f(t)  -  r(phi(t)) }             (WR.7)

* ``dQ_seg = (J^T (F^P - F^A))_seg``: the passive-minus-measured generalized force on a segment, with the
  moment arms of eqs. 4.11-4.14 at the measured angles (the force part of eqs. 4.9-4.10);
* ``phi(t)``, ``f(t)``: the gait phase (cycles) and frequency, tracked by projecting the four measured angles onto
  the gait loop ``Theta(phi)`` learned in the passive phase (a Fourier series in phase, :class:`GaitLoop`);
* ``dTheta_seg/dphi * f``: the segment's angular velocity from the loop model, exact at any sampling rate
  (differencing 5 Hz samples reads the active power 7-19 % low, eq. WR.6);
* ``r(phi)``: the passive-model residual, the mean of the same signed power in passive walking as a Fourier series
  in phase, fitted on the validation half of the passive phase (its mean is the signed analogue of eq. 4.41);
* ``LPF``: the thesis's first-order low-pass at 1.2 rad/s (4.3.7).

Bias that remains (derived in docs/work_rate.md, eqs. WR.8-WR.11): zero-mean noise averages out instead of being
rectified; a passive-model error that is the same in the passive and the active phase is removed by ``r``, however
gait-locked it is.  What remains is (i) the cycle mean of the *change* of the passive forces between the
calibration and now (a conservative change, elastic or inertial, has zero cycle mean; only dissipative or
phase-locked changes count: friction, the stance load share), (ii) the sign convention: eccentric work counts
negative, and concentric work equal to the thesis's segment sum within its interaction term (eq. 4.40; -0.8 % for
the simulator's velocity-shaped torques), and (iii) the calibration's own sampling error, stated as ``sd``.

Uncertainty: ``sd_w`` of each output combines the residual noise after the filter (measured on the validation
half through the same filter) and the drift between the two quarters of the validation half (a within-session
estimate of (i)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from backend.domain.analysis.lokomat_geometry import LOKOMAT_GEOMETRY, THREE_HALVES_PI, LokomatGeometry
from backend.domain.analysis.work_rate import FILTER_BANDWIDTH_RAD_S, FORCE_CHANNELS, LEGS, FirstOrderLowPass
from backend.domain.runner.loop_guard import off_loop

#: the four angles the gait loop holds, in this order
LOOP_ANGLES: tuple[str, ...] = tuple(c for leg in LEGS for c in (leg.hip_angle, leg.knee_angle))
#: harmonics of the gait loop and of the passive forces in phase (the knee's loading bump needs about 10)
LOOP_HARMONICS = 12
FORCE_HARMONICS = 15
#: frequency tracker's time constant (s)
FREQUENCY_TAU_S = 2.0
TWO_PI = 2.0 * math.pi


def fourier_basis(phi: NDArray[np.float64], harmonics: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``[1, cos 2 pi k phi, sin 2 pi k phi]_k`` and its derivative with respect to ``phi``: shapes ``(n, 2H+1)``."""
    p = np.atleast_1d(np.asarray(phi, dtype=float))
    k = np.arange(1, harmonics + 1, dtype=float)
    x = TWO_PI * np.outer(p, k)
    c, s = np.cos(x), np.sin(x)
    b = np.hstack([np.ones((p.size, 1)), c, s])
    db = np.hstack([np.zeros((p.size, 1)), -TWO_PI * k * s, TWO_PI * k * c])
    return b, db


class FourierSeries:
    """Fast scalar evaluation of ``fourier_basis(phi) @ coef`` and its phase derivative (the per-sample step)."""

    __slots__ = ("k2pi", "c0", "cc", "cs", "dc", "ds")

    def __init__(self, coef: NDArray[np.float64], harmonics: int) -> None:
        k2pi = TWO_PI * np.arange(1, harmonics + 1, dtype=float)
        self.k2pi = k2pi
        self.c0 = np.array(coef[0], dtype=float)
        self.cc = np.ascontiguousarray(coef[1 : harmonics + 1].T)  # (m, H)
        self.cs = np.ascontiguousarray(coef[harmonics + 1 :].T)
        self.dc = self.cs * k2pi  # d/dphi of sin terms -> cos
        self.ds = -self.cc * k2pi  # d/dphi of cos terms -> sin

    def value(self, phi: float) -> NDArray[np.float64]:
        x = self.k2pi * phi
        return self.c0 + self.cc @ np.cos(x) + self.cs @ np.sin(x)

    def value_and_rate(self, phi: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x = self.k2pi * phi
        c, s = np.cos(x), np.sin(x)
        return self.c0 + self.cc @ c + self.cs @ s, self.dc @ c + self.ds @ s


@dataclass(frozen=True)
class GaitLoop:
    """The four joint angles as Fourier series in gait phase, ``Theta(phi)`` (rad), learned in passive walking."""

    coef: NDArray[np.float64]  # (2H+1, 4)
    harmonics: int
    frequency_hz: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "_series", FourierSeries(self.coef, self.harmonics))

    def angles(self, phi: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``Theta(phi)`` and ``dTheta/dphi`` (rad, rad per cycle), the four angles in :data:`LOOP_ANGLES` order."""
        series: FourierSeries = self._series  # type: ignore[attr-defined]
        return series.value_and_rate(phi)

    def project(self, measured: NDArray[np.float64], phi0: float, prior_weight: float = 0.0, iters: int = 3) -> float:
        """Gauss-Newton: the phase near ``phi0`` whose loop point is closest to the measured angles."""
        phi = phi0
        for _ in range(iters):
            th, dth = self.angles(phi)
            r = measured - th
            num = float(dth @ r) - prior_weight * (phi - phi0)
            den = float(dth @ dth) + prior_weight
            step = num / den
            phi += max(-0.1, min(0.1, step))
        return phi

    def search(self, measured: NDArray[np.float64], n: int = 200) -> float:
        """Global phase search (start-up): the grid point nearest the measured angles, refined."""
        grid = np.arange(n) / n
        b, _ = fourier_basis(grid, self.harmonics)
        d = ((b @ self.coef - measured) ** 2).sum(axis=1)
        return self.project(measured, float(grid[int(np.argmin(d))]))

    def to_dict(self) -> dict[str, Any]:
        return {"coef": self.coef.tolist(), "harmonics": self.harmonics, "frequency_hz": self.frequency_hz}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "GaitLoop":
        return cls(np.asarray(d["coef"], dtype=float), int(d["harmonics"]), float(d["frequency_hz"]))


def _crossing_phases(t: NDArray[np.float64], hip: NDArray[np.float64]) -> NDArray[np.float64]:
    """Initial phases (cycles) from downward crossings of the hip angle's mean, interpolated between samples."""
    x = hip - np.nanmean(hip)
    cross: list[float] = []
    for i in range(1, x.size):
        if x[i - 1] > 0.0 >= x[i] and np.isfinite(x[i - 1]) and np.isfinite(x[i]):
            tc = t[i - 1] + (t[i] - t[i - 1]) * x[i - 1] / (x[i - 1] - x[i])
            if not cross or tc - cross[-1] > 0.6:
                cross.append(float(tc))
    if len(cross) < 3:
        raise ValueError("fewer than three gait cycles in the passive data")
    c = np.asarray(cross)
    return np.interp(t, c, np.arange(c.size, dtype=float), left=np.nan, right=np.nan)


@off_loop
def fit_gait_loop(
    t_s: NDArray[np.float64], values: Mapping[str, NDArray[np.float64]], harmonics: int = LOOP_HARMONICS
) -> GaitLoop:
    """Learn ``Theta(phi)`` from passive walking: phases from hip-angle crossings, least squares, one refinement
    (each sample's phase re-projected onto the first loop, then the loop refitted)."""
    t = np.asarray(t_s, dtype=float)
    a = np.column_stack([np.asarray(values[c], dtype=float) for c in LOOP_ANGLES])
    phi = _crossing_phases(t, a[:, 0])
    ok = np.isfinite(phi) & np.all(np.isfinite(a), axis=1)
    if np.count_nonzero(ok) < 4 * harmonics + 10:
        raise ValueError("too few passive samples to learn the gait loop")
    span = float(np.nanmax(phi[ok]) - np.nanmin(phi[ok]))
    freq = span / float(t[ok][-1] - t[ok][0])
    b, _ = fourier_basis(phi[ok] % 1.0, harmonics)
    coef = np.linalg.lstsq(b, a[ok], rcond=None)[0]
    loop = GaitLoop(coef, harmonics, freq)
    idx = np.flatnonzero(ok)
    idx = idx[:: max(1, idx.size // 3000)]  # the refinement needs a few thousand samples, not 24 000 at 100 Hz
    ref = np.array([loop.project(a[i], float(phi[i] % 1.0)) for i in idx])
    b, _ = fourier_basis(ref % 1.0, harmonics)
    coef = np.linalg.lstsq(b, a[idx], rcond=None)[0]
    return GaitLoop(coef, harmonics, freq)


@dataclass(frozen=True, slots=True)
class ActivePowerSample:
    """One output: ``active_w`` (eq. WR.7), its ``sd_w``, the unfiltered ``raw_w``, the phase and frequency."""

    t_s: float
    active_w: float
    sd_w: float
    raw_w: float
    phase: float
    frequency_hz: float


class ActivePowerTracker:
    """Step object of eq. WR.7: call :meth:`update` once per orthosis sample (all channels present).

    ``forces`` holds the Fourier coefficients of the passive drive forces ``F^P(phi)`` (shape ``(2H+1, 4)``,
    :data:`FORCE_CHANNELS` order, N); without it the tracker only tracks the phase (``raw_w`` is then the
    measured-force part alone, used by the calibration).  Gaps longer than ``max_gap_s`` restart the phase
    search.
    """

    def __init__(
        self,
        loop: GaitLoop,
        forces: NDArray[np.float64] | None = None,
        sd_w: float = math.nan,
        bandwidth_rad_s: float = FILTER_BANDWIDTH_RAD_S,
        geometry: LokomatGeometry = LOKOMAT_GEOMETRY,
        max_gap_s: float = 1.0,
    ) -> None:
        self.loop = loop
        self.forces = forces
        self.force_harmonics = 0 if forces is None else (forces.shape[0] - 1) // 2
        self._force_series = None if forces is None else FourierSeries(forces, self.force_harmonics)
        self.sd_w = sd_w
        self.geometry = geometry
        self.max_gap_s = max_gap_s
        self._filter = FirstOrderLowPass(bandwidth_rad_s)
        self._t: float | None = None
        self._phi = 0.0
        self._f = loop.frequency_hz
        self._raw_prev = 0.0
        self.last: ActivePowerSample | None = None

    def reset(self) -> None:
        """Forget the phase and zero the filter."""
        self._t = None
        self._filter.reset()
        self.last = None

    def restart(self) -> None:
        """Break the sample chain (a gap): the next sample searches the phase again."""
        self._t = None

    def segment_terms(self, phi: float, meas: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per drive, the factor that multiplies ``(F^P - F^A)`` in the signed leg power (m/s): row of 4."""
        _, dtheta = self.loop.angles(phi % 1.0)
        f = self._f
        out = np.empty(4)
        g = self.geometry
        for i in range(2):
            th, tk = float(meas[2 * i]), float(meas[2 * i + 1])
            t1 = THREE_HALVES_PI + th  # eq. 4.15
            a11, a21, a22 = g.moment_arms(t1, t1 - tk)  # eqs. 4.11-4.16
            w1 = float(dtheta[2 * i]) * f  # d theta_1/dt (eq. 4.17)
            w2 = (float(dtheta[2 * i]) - float(dtheta[2 * i + 1])) * f  # d theta_2/dt (eq. 4.18)
            out[2 * i] = a11 * w1  # hip drive: upper segment only (dx1/dtheta2 = 0)
            out[2 * i + 1] = a21 * w1 + a22 * w2  # knee drive: upper and lower segment
        return out

    def step_phase(self, t_s: float, meas: NDArray[np.float64]) -> tuple[float, float]:
        """Advance the phase tracker; returns ``(phi, dt)`` (``dt`` 0 after a restart)."""
        prev_t = self._t
        if prev_t is None or t_s - prev_t > self.max_gap_s or t_s <= prev_t:
            phi = self.loop.search(meas)
            dt = 0.0
        else:
            dt = t_s - prev_t
            phi = self.loop.project(meas, self._phi + self._f * dt, prior_weight=0.05, iters=2)
            g = 1.0 - math.exp(-dt / FREQUENCY_TAU_S)
            self._f += g * ((phi - self._phi) / dt - self._f)
        self._t = t_s
        self._phi = phi
        return phi, dt

    def update(self, t_s: float, values: Mapping[str, float]) -> ActivePowerSample | None:
        """Take one sample; ``None`` when a channel is missing or not finite (the chain restarts)."""
        try:
            ang = [values[c] for c in LOOP_ANGLES]
            frc = [values[c] for c in FORCE_CHANNELS]
        except KeyError:
            self._t = None
            return None
        if not all(math.isfinite(x) for x in ang) or not all(math.isfinite(x) for x in frc):
            self._t = None
            return None
        meas = np.array(ang, dtype=float)
        fa = np.array(frc, dtype=float)
        phi, dt = self.step_phase(t_s, meas)
        terms = self.segment_terms(phi, meas)
        fp = self._force_series.value(phi % 1.0) if self._force_series is not None else np.zeros(4)
        raw = float(terms @ (fp - fa))  # signed sum of eqs. 4.9-4.10 over the four segments
        # the previous sample's value held over the interval, as the thesis's filter (ZOH)
        y = self._filter.update(self._raw_prev, dt) if dt > 0.0 else self._filter.y
        self._raw_prev = raw
        out = ActivePowerSample(t_s, y, self.sd_w, raw, phi % 1.0, self._f)
        self.last = out
        return out


@dataclass(frozen=True)
class ActivePowerCalibration:
    """What eq. WR.7 needs from the passive phase, and the stated uncertainty (see the module docstring).

    ``forces``: ``F^P(phi)`` fitted on the whole passive phase.  Stated uncertainty, from a model fitted on the
    first half and run over the second: ``offset_w``, the mean signed apparent power there (calibration error plus
    within-session drift); ``noise_sd_w``, sd of that apparent power after the filter; ``cycle_sd_w``, sd of its
    per-cycle means (the CI of a phase mean is ``cycle_sd_w / sqrt(cycles)``).  ``sd_w = sqrt(noise^2 +
    offset^2)`` goes with each live output.
    """

    loop: GaitLoop
    forces: NDArray[np.float64]
    offset_w: float
    noise_sd_w: float
    cycle_sd_w: float

    @property
    def sd_w(self) -> float:
        return math.hypot(self.noise_sd_w, self.offset_w)

    def tracker(self, **kw: Any) -> ActivePowerTracker:
        return ActivePowerTracker(self.loop, self.forces, self.sd_w, **kw)

    def mean_ci_w(self, duration_s: float, z: float = 1.96) -> float:
        """Half-width of the CI of a mean over ``duration_s`` of walking: cycle noise and the offset term."""
        cycles = max(1.0, duration_s * self.loop.frequency_hz)
        return z * math.hypot(self.cycle_sd_w / math.sqrt(cycles), self.offset_w)

    def to_dict(self) -> dict[str, Any]:
        return {
            "loop": self.loop.to_dict(),
            "forces": self.forces.tolist(),
            "offset_w": self.offset_w,
            "noise_sd_w": self.noise_sd_w,
            "cycle_sd_w": self.cycle_sd_w,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ActivePowerCalibration":
        return cls(
            GaitLoop.from_dict(d["loop"]),
            np.asarray(d["forces"], dtype=float),
            float(d["offset_w"]),
            float(d["noise_sd_w"]),
            float(d["cycle_sd_w"]),
        )


def _phases_and_terms(
    loop: GaitLoop, t: NDArray[np.float64], v: Mapping[str, NDArray[np.float64]]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Track a recorded series: per valid sample its time, phase, the 4 velocity terms and the 4 forces."""
    trk = ActivePowerTracker(loop)
    ts, ph, terms, fa = [], [], [], []
    for i in range(t.size):
        meas = np.array([v[c][i] for c in LOOP_ANGLES], dtype=float)
        f = np.array([v[c][i] for c in FORCE_CHANNELS], dtype=float)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(f))):
            trk.restart()
            continue
        phi, _ = trk.step_phase(float(t[i]), meas)
        ts.append(float(t[i]))
        ph.append(phi % 1.0)
        terms.append(trk.segment_terms(phi, meas))
        fa.append(f)
    return np.asarray(ts), np.asarray(ph), np.asarray(terms).reshape(-1, 4), np.asarray(fa).reshape(-1, 4)


def _filtered(x: NDArray[np.float64], t: NDArray[np.float64], bandwidth_rad_s: float) -> NDArray[np.float64]:
    dt = np.diff(t, prepend=t[0])
    lp = FirstOrderLowPass(bandwidth_rad_s)
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = lp.update(float(x[i - 1]) if i else 0.0, float(dt[i])) if dt[i] <= 1.0 else lp.y
    return out


@off_loop
def calibrate_active_power(
    t_s: Sequence[float] | NDArray[np.float64],
    values: Mapping[str, Sequence[float] | NDArray[np.float64]],
    split: float = 0.5,
    force_harmonics: int = FORCE_HARMONICS,
    bandwidth_rad_s: float = FILTER_BANDWIDTH_RAD_S,
) -> ActivePowerCalibration:
    """Learn the gait loop and ``F^P(phi)`` from a passive phase (samples in time order), and state the error.

    The model in use is fitted on the whole phase; the stated offset and spread come from a model fitted on the
    first ``split`` and run over the rest (so they are out-of-sample, as the thesis's eq. 4.41 offset is).
    """
    t = np.asarray(t_s, dtype=float)
    v = {c: np.asarray(a, dtype=float) for c, a in values.items()}
    loop = fit_gait_loop(t, v)
    ts, ph, terms, fa = _phases_and_terms(loop, t, v)
    if ts.size < 8 * force_harmonics + 20:
        raise ValueError("too few passive samples for the phase-resolved passive force model")
    b, _ = fourier_basis(ph, force_harmonics)
    forces = np.asarray(np.linalg.lstsq(b, fa, rcond=None)[0], dtype=np.float64)
    k = int(round(split * ts.size))
    half = np.linalg.lstsq(b[:k], fa[:k], rcond=None)[0]
    app = ((b[k:] @ half - fa[k:]) * terms[k:]).sum(axis=1)  # signed apparent power, validation part
    tv = ts[k:]
    filt = _filtered(app, tv, bandwidth_rad_s)
    skip = int(np.searchsorted(tv, tv[0] + 5.0))
    noise_sd = float(np.std(filt[skip:], ddof=1))
    cyc = np.floor(np.cumsum(np.r_[0.0, np.diff(ph[k:]) % 1.0])).astype(int)
    means = [float(app[cyc == c].mean()) for c in np.unique(cyc)[1:-1] if np.count_nonzero(cyc == c) >= 3]
    cycle_sd = float(np.std(means, ddof=1)) if len(means) > 2 else noise_sd
    return ActivePowerCalibration(loop, forces, float(app.mean()), noise_sd, cycle_sd)

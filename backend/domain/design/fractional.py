"""Fractional-order control design for the SCKAFO knee (SCKAFO paper eqs. 5-18), Oustaloup and GL.

Plant (eq. 4): ``P(s) = G / (s (T s + 1))`` with ``G = 3.58``, ``T = 0.01 s``.

**I^alpha(PD) from the ideal Bode loop (eqs. 5-7).**  ``P_ref = 1/(tau_ref s^(alpha+1))`` has constant
phase ``-(alpha+1) pi/2``, so a phase margin phi_m gives ``alpha = 1 - 2 phi_m/pi`` and the crossover
``|P_ref(j w_c)| = 1`` gives ``tau_ref = w_c^-(alpha+1)``.  ``C = P_ref/P = (T s + 1)/(G tau_ref s^alpha)
= s^-alpha (Kp + Kd s)`` with ``Kp = 1/(G tau_ref)``, ``Kd = T/(G tau_ref)``.
w_c = 100 rad/s, phi_m = 40 deg -> alpha = 5/9, tau_ref = 100^(-14/9) = 7.74e-4 (paper: 0.00077).

**PI^lambda, ``C = Kp + Ki s^-lambda`` (eqs. 8-18).**  Specifications (I) phase margin, (II) flat phase
``dArg(CP)/dw = 0`` at w_c, (III) crossover.  Eq. 14 gives ``Kip = Ki/Kp`` from (I) for a given lambda,
eq. 16 gives Kip from (II); eqs. 17-18 give Kp, Ki from (III).
*Flat phase is infeasible for this plant at 100 rad/s*: the discriminant ``B^2 - 4 A^2 w_c^-2lambda`` of
eq. 15 is negative for every lambda in (0, 1) (zero only at lambda = 1, where eq. 16's root is
negative), and with Kip from eq. 14 the phase slope at w_c stays between -4.1e-3 and -5.0e-3 rad/(rad/s).
So with ``lambda`` free we say so and solve (I) and (III), choosing the lambda in (0, 1] that makes the
phase slope smallest in magnitude (which is lambda = 1 here, the integer PI); with lambda fixed we solve
(I) and (III) directly.  With lambda = 0.68: Kp = 37.46 (paper 37.48) but Ki = 90.01 (paper 86.87):
eq. 14 at lambda = 0.68 gives Kip = 2.403 whereas the paper's Ki/Kp = 2.318, which eq. 14 gives at
lambda = 0.670.  The paper's triple itself meets the specifications closely (crossover 99.9 rad/s,
phase margin 40.2 deg, by direct evaluation of ``C(jw)P(jw)``), so the printed lambda is rounded.

**Realisation of s^(+-alpha).**  Oustaloup's recursive filter over ``[w_b, w_h]`` with ``2N+1`` pole-zero
pairs (Oustaloup et al. 2000)::

    s^a ~ w_h^a prod_{k=-N..N} (s + w'_k)/(s + w_k),
    w'_k = w_b (w_h/w_b)^((k+N+(1-a)/2)/(2N+1)),  w_k = w_b (w_h/w_b)^((k+N+(1+a)/2)/(2N+1))

and the Grunwald-Letnikov sum ``D^a f(t) ~ h^-a sum_j w_j f(t - j h)``, ``w_0 = 1``,
``w_j = w_{j-1} (1 - (a+1)/j)`` (short-memory principle when truncated).  Neither scipy nor
python-control provides these, so they are written here (a dozen lines each); the tests cross-check
them against each other and against the exact ``t^a/Gamma(1+a)`` response of ``s^-a``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
from scipy.optimize import brentq, minimize_scalar

from backend.domain.runner.loop_guard import off_loop

__all__ = [
    "IPDDesign",
    "FopiDesign",
    "design_ipd",
    "fopi_kip_phase",
    "fopi_kip_flat",
    "fopi_gain",
    "fopi_phase_slope",
    "design_fopi",
    "loop_response",
    "achieved_specs",
    "oustaloup_zpk",
    "oustaloup",
    "oustaloup_error",
    "gl_weights",
    "gl_operator",
]


def _check_plant(gain: float, time_constant: float) -> None:
    if not (gain > 0 and math.isfinite(gain)):
        raise ValueError("plant gain must be a positive number")
    if not (time_constant > 0 and math.isfinite(time_constant)):
        raise ValueError("plant time_constant must be a positive number (s)")


def _check_specs(crossover_rad_s: float, phase_margin_deg: float) -> None:
    if not (crossover_rad_s > 0 and math.isfinite(crossover_rad_s)):
        raise ValueError("crossover_rad_s must be a positive number")
    if not 0 < phase_margin_deg < 90:
        raise ValueError("phase_margin_deg must be in (0, 90) for these designs")


@dataclass(frozen=True)
class IPDDesign:
    """I^alpha(PD): ``C(s) = s^-alpha (Kp + Kd s)`` (eq. 7) from the ideal loop of eq. 5."""

    alpha: float
    tau_ref: float
    kp: float
    kd: float

    def to_dict(self) -> dict[str, float]:
        return {"alpha": self.alpha, "tau_ref": self.tau_ref, "kp": self.kp, "kd": self.kd}


@off_loop
def design_ipd(gain: float, time_constant: float, crossover_rad_s: float, phase_margin_deg: float) -> IPDDesign:
    """SCKAFO eqs. 5-7 (see module docstring)."""
    _check_plant(gain, time_constant)
    _check_specs(crossover_rad_s, phase_margin_deg)
    alpha = 1.0 - 2.0 * math.radians(phase_margin_deg) / math.pi
    tau_ref = crossover_rad_s ** (-(alpha + 1.0))
    kp = 1.0 / (gain * tau_ref)
    return IPDDesign(alpha, tau_ref, kp, time_constant * kp)


def fopi_kip_phase(lam: float, time_constant: float, crossover_rad_s: float, phase_margin_deg: float) -> float:
    """Eq. 14: Ki/Kp meeting the phase-margin specification (I) at w_c for a given lambda."""
    w, T = crossover_rad_s, time_constant
    t = math.tan(math.radians(phase_margin_deg) + math.atan(w * T) - math.pi / 2)
    return -t / (w ** -lam * (math.sin(lam * math.pi / 2) + math.cos(lam * math.pi / 2) * t))


def fopi_kip_flat(lam: float, time_constant: float, crossover_rad_s: float) -> tuple[float, float] | None:
    """Eq. 16: the two roots Kip of eq. 15 (flat phase, spec II), or None when they are not real."""
    w, T = crossover_rad_s, time_constant
    a = T / (1.0 + (w * T) ** 2)
    b = 2 * a * w ** -lam * math.cos(lam * math.pi / 2) - lam * w ** (-lam - 1) * math.sin(lam * math.pi / 2)
    disc = b * b - 4 * a * a * w ** (-2 * lam)
    if disc < 0:
        return None
    r = math.sqrt(disc)
    den = 2 * a * w ** (-2 * lam)
    return ((-b + r) / den, (-b - r) / den)


def fopi_gain(lam: float, kip: float, gain: float, time_constant: float, crossover_rad_s: float) -> float:
    """Eq. 17: Kp giving ``|C(j w_c) P(j w_c)| = 1`` (spec III)."""
    w, T = crossover_rad_s, time_constant
    re = 1 + kip * w ** -lam * math.cos(lam * math.pi / 2)
    im = kip * w ** -lam * math.sin(lam * math.pi / 2)
    return w * math.sqrt(1 + (w * T) ** 2) / (gain * math.sqrt(re * re + im * im))


def loop_response(
    w: np.ndarray | float, kp: float, ki: float, lam: float, gain: float, time_constant: float
) -> np.ndarray:
    """``C(jw) P(jw)`` with ``C = Kp + Ki (jw)^-lambda`` (principal branch) and eq. 4's plant."""
    s = 1j * np.asarray(w, dtype=float)
    return (kp + ki * s ** (-lam)) * gain / (s * (time_constant * s + 1.0))


def fopi_phase_slope(w: float, kp: float, ki: float, lam: float, time_constant: float) -> float:
    """``d Arg(C P)/dw`` (rad per rad/s) at w, analytic derivative of eq. 12."""
    k = ki / kp
    x = k * w ** -lam * math.sin(lam * math.pi / 2)
    y = k * w ** -lam * math.cos(lam * math.pi / 2) + 1.0
    dx = -lam * x / w
    dy = -lam * (y - 1.0) / w
    return -(dx * y - x * dy) / (x * x + y * y) - time_constant / (1.0 + (w * time_constant) ** 2)


def achieved_specs(kp: float, ki: float, lam: float, gain: float, time_constant: float,
                   w_lo: float = 1e-2, w_hi: float = 1e5) -> dict[str, float]:
    """Crossover (root of ``|CP| = 1``), phase margin and phase slope, evaluated on ``C(jw)P(jw)`` directly."""
    f = lambda lw: math.log(abs(complex(loop_response(math.exp(lw), kp, ki, lam, gain, time_constant))))  # noqa: E731
    grid = np.linspace(math.log(w_lo), math.log(w_hi), 400)
    vals = np.array([f(g) for g in grid])
    idx = np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))
    if idx.size == 0:
        raise ValueError("the loop has no gain crossover in the searched band")
    i = int(idx[0])
    wc = math.exp(brentq(f, grid[i], grid[i + 1], xtol=1e-14))
    phase = float(np.angle(loop_response(wc, kp, ki, lam, gain, time_constant)))
    if phase > 0:
        phase -= 2 * math.pi
    return {
        "crossover_rad_s": wc,
        "phase_margin_deg": math.degrees(math.pi + phase),
        "phase_slope": fopi_phase_slope(wc, kp, ki, lam, time_constant),
    }


@dataclass(frozen=True)
class FopiDesign:
    kp: float
    ki: float
    lam: float
    achieved: dict[str, float]
    flat_phase_feasible: bool
    note: str = ""
    lambda_fixed: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kp": self.kp,
            "ki": self.ki,
            "lambda": self.lam,
            "achieved": dict(self.achieved),
            "flat_phase_feasible": self.flat_phase_feasible,
            "lambda_fixed": self.lambda_fixed,
            "note": self.note,
        }


def _flat_phase_solution(T: float, wc: float, pm_deg: float) -> float | None:
    """lambda in (0, 1] where eq. 14 and a positive root of eq. 16 agree, if any."""
    lams = np.linspace(0.01, 1.0, 991)

    def resid(lam: float, branch: int) -> float | None:
        roots = fopi_kip_flat(lam, T, wc)
        if roots is None:
            return None
        return fopi_kip_phase(lam, T, wc, pm_deg) - roots[branch]

    for branch in (0, 1):
        prev = None
        for lam in lams:
            r = resid(float(lam), branch)
            if r is not None and prev is not None and prev[1] is not None and np.sign(r) != np.sign(prev[1]):
                try:
                    sol = brentq(lambda x, b=branch: resid(x, b) or 0.0, prev[0], float(lam))
                except ValueError:
                    sol = None
                if sol is not None:
                    roots = fopi_kip_flat(sol, T, wc)
                    if roots is not None and roots[branch] > 0:
                        return float(sol)
            prev = (float(lam), r)
    return None


@off_loop
def design_fopi(
    gain: float,
    time_constant: float,
    crossover_rad_s: float,
    phase_margin_deg: float,
    lam: float | None = None,
) -> FopiDesign:
    """PI^lambda tuning by SCKAFO eqs. 14-18 (``/design/fopi``); lambda fixed or free (module docstring)."""
    _check_plant(gain, time_constant)
    _check_specs(crossover_rad_s, phase_margin_deg)
    T, wc, pm = time_constant, crossover_rad_s, phase_margin_deg
    flat = _flat_phase_solution(T, wc, pm)
    note = ""
    fixed = lam is not None
    if lam is not None:
        if not 0 < float(lam) <= 1:
            raise ValueError("lambda must be in (0, 1]")
        lam_v = float(lam)
        if flat is None:
            note = ("flat-phase specification (II) cannot be met for this plant at this crossover; "
                    "lambda fixed, (I) and (III) solved")
    elif flat is not None:
        lam_v = flat
        note = "all three specifications met"
    else:
        def cost(x: float) -> float:
            kip = fopi_kip_phase(x, T, wc, pm)
            if not kip > 0:
                return 1e9
            return abs(fopi_phase_slope(wc, 1.0, kip, x, T))

        grid = np.linspace(0.02, 1.0, 99)
        costs = [cost(float(g)) for g in grid]
        i = int(np.argmin(costs))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        res = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-8})
        lam_v = float(res.x) if res.fun <= costs[i] else float(grid[i])
        note = ("flat-phase specification (II) cannot be met for this plant at this crossover "
                "(eq. 15 has no real positive root compatible with eq. 14); solved (I) and (III) with the "
                f"lambda in (0, 1] of smallest phase slope, lambda = {lam_v:.4f}")
    kip = fopi_kip_phase(lam_v, T, wc, pm)
    if not kip > 0:
        raise ValueError(
            f"no positive Ki meets the phase margin with lambda = {lam_v:g} (eq. 14 gives Ki/Kp = {kip:g})"
        )
    kp = fopi_gain(lam_v, kip, gain, T, wc)
    ki = kip * kp
    ach = achieved_specs(kp, ki, lam_v, gain, T)
    return FopiDesign(kp, ki, lam_v, ach, flat is not None, note, fixed)


# --------------------------------------------------------------------------------------------------
# Oustaloup and Grunwald-Letnikov


def oustaloup_zpk(alpha: float, w_b: float, w_h: float, n: int = 4) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles (both negative reals, rad/s) and gain of Oustaloup's approximation of ``s^alpha``."""
    if not (w_h > w_b > 0):
        raise ValueError("need 0 < w_b < w_h")
    if n < 0:
        raise ValueError("order n must be >= 0")
    if not -1 < alpha < 1:
        raise ValueError("alpha must be in (-1, 1); split an integer part off first")
    ratio = w_h / w_b
    m = 2 * n + 1
    ks = np.arange(-n, n + 1)
    zeros = -w_b * ratio ** ((ks + n + (1 - alpha) / 2) / m)
    poles = -w_b * ratio ** ((ks + n + (1 + alpha) / 2) / m)
    return zeros, poles, float(w_h ** alpha)


def oustaloup(alpha: float, w_b: float, w_h: float, n: int = 4) -> control.TransferFunction:
    """Oustaloup's recursive approximation of ``s^alpha`` on ``[w_b, w_h]`` rad/s, ``2n+1`` pole-zero pairs.

    As a polynomial transfer function (for python-control analysis); its coefficients span many decades,
    so realise it in state space or as first-order sections (:func:`oustaloup_zpk`), never by
    discretising the polynomials directly.
    """
    zeros, poles, gain = oustaloup_zpk(alpha, w_b, w_h, n)
    num = gain * np.real(np.poly(zeros))
    den = np.real(np.poly(poles))
    return control.tf(num, den)


def oustaloup_error(alpha: float, w_b: float, w_h: float, n: int = 4, n_points: int = 400,
                    inner_decades: float = 0.0) -> dict[str, Any]:
    """Largest magnitude (dB) and phase (deg) error of :func:`oustaloup` against ``(jw)^alpha``.

    Measured on ``[w_b 10^inner, w_h 10^-inner]`` (the approximation degrades near the band edges).
    """
    zeros, poles, gain = oustaloup_zpk(alpha, w_b, w_h, n)
    lo, hi = w_b * 10 ** inner_decades, w_h * 10 ** -inner_decades
    w = np.logspace(np.log10(lo), np.log10(hi), n_points)
    s = 1j * w
    resp = gain * np.prod([(s - z) / (s - p) for z, p in zip(zeros, poles)], axis=0)  # product form: well conditioned
    ideal = (1j * w) ** alpha
    mag_db = 20 * np.log10(np.abs(resp) / np.abs(ideal))
    phase = np.degrees(np.angle(resp / ideal))
    return {"max_mag_error_db": float(np.max(np.abs(mag_db))), "max_phase_error_deg": float(np.max(np.abs(phase))),
            "band_rad_s": [float(lo), float(hi)], "order": n}


def gl_weights(alpha: float, n: int) -> np.ndarray:
    """Grunwald-Letnikov binomial weights ``w_j = (-1)^j binom(alpha, j)``, j = 0..n-1."""
    w = np.empty(n)
    if n == 0:
        return w
    w[0] = 1.0
    for j in range(1, n):
        w[j] = w[j - 1] * (1.0 - (alpha + 1.0) / j)
    return w


def gl_operator(x: np.ndarray, alpha: float, h: float, memory: int | None = None) -> np.ndarray:
    """``D^alpha x`` (alpha < 0: fractional integral) sampled at step h, x[0] at t = 0, zero before.

    ``memory`` truncates the sum to the last ``memory`` samples (short-memory principle).
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    L = n if memory is None else min(n, int(memory))
    w = gl_weights(alpha, L)
    full = np.convolve(x, w)[:n]
    return full * h ** (-alpha)

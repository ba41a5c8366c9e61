"""The Lokomat's reference gait: hip and knee angle as smooth periodic functions of the gait phase.

Phase ``p`` in [0, 1) starts at heel strike.  The shapes follow normal walking (hip flexed ~22 deg at heel
strike, extended ~15 deg in late stance, most flexed in terminal swing; knee flexed ~15 deg in loading
response and ~64 deg in swing, toe-off at ~62 %) with the ranges the thesis reports for its data, 0.68 rad
at the hip and 1.07 rad at the knee (section 4.3.5).  Harmonic terms and von Mises bumps
``exp(k (cos 2 pi (p - mu) - 1))`` keep every derivative analytic and periodic.

The stride length sets the cadence: at 1.8 km/h (0.5 m/s) and a 1.0 m stride (0.57 of body height) a
cycle lasts about 2 s.
"""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi

# hip: c0 + a1 cos(2 pi (p - p1)) + a2 cos(4 pi (p - p2))
_HIP_C0 = 0.10
_HIP_A1, _HIP_P1 = 0.34, 0.92
_HIP_A2, _HIP_P2 = 0.03, 0.15
# knee: k0 + sum of von Mises bumps (amplitude, centre, concentration)
_KNEE_K0 = 0.05
_KNEE_BUMPS = ((0.22, 0.14, 12.0), (1.07, 0.72, 4.0))

#: fraction of the cycle the foot is on the treadmill
STANCE_FRACTION = 0.62


def hip_angle(p: float) -> tuple[float, float, float]:
    """Hip angle (rad, flexion +) and its first and second derivative with respect to phase."""
    x1 = TWO_PI * (p - _HIP_P1)
    x2 = 2.0 * TWO_PI * (p - _HIP_P2)
    th = _HIP_C0 + _HIP_A1 * math.cos(x1) + _HIP_A2 * math.cos(x2)
    d1 = -_HIP_A1 * TWO_PI * math.sin(x1) - _HIP_A2 * 2.0 * TWO_PI * math.sin(x2)
    d2 = -_HIP_A1 * TWO_PI**2 * math.cos(x1) - _HIP_A2 * (2.0 * TWO_PI) ** 2 * math.cos(x2)
    return th, d1, d2


def knee_angle(p: float) -> tuple[float, float, float]:
    """Knee angle (rad, flexion +) and its first and second derivative with respect to phase."""
    th = _KNEE_K0
    d1 = 0.0
    d2 = 0.0
    for amp, mu, kappa in _KNEE_BUMPS:
        x = TWO_PI * (p - mu)
        c, s = math.cos(x), math.sin(x)
        b = amp * math.exp(kappa * (c - 1.0))
        g1 = -kappa * TWO_PI * s
        g2 = -kappa * TWO_PI**2 * c
        th += b
        d1 += b * g1
        d2 += b * (g1 * g1 + g2)
    return th, d1, d2


def stance_weight(p: float) -> float:
    """Un-normalised share of vertical load on a leg at phase ``p``: ``sin^2`` over stance, 0 in swing."""
    q = p % 1.0
    if q >= STANCE_FRACTION:
        return 0.0
    s = math.sin(math.pi * q / STANCE_FRACTION)
    return s * s

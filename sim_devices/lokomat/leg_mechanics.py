"""Mechanics of one Lokomat leg: drive attachment points, two-link inverse dynamics, passive torques.

Each leg is a planar two-link chain (thigh + orthosis upper segment, shank-and-foot + orthosis lower
segment, thesis Fig. 4.3: "a limb segment [...] refers to a combination of the robotic and human limb")
hinged at a hip fixed to the Lokomat frame (the parallelogram keeps the pelvis in place; its small
vertical motion is ignored).  Angles are the thesis's segment angles ``theta_1, theta_2`` (anticlockwise
from the walking direction x, y up).

Drives: built from attachment points in the plane (layout in
:mod:`backend.domain.analysis.lokomat_geometry`).  Their lengths and ``dx/dtheta`` come from vector
arithmetic here, independently of the thesis's closed forms (eqs. 4.11-4.14), which the tests compare.

Inverse dynamics (Lagrange, absolute angles): ``M(theta) theta'' + h(theta, theta') + G(theta) = Q``
with ``M11 = I1 + m1 c1^2 + m2 L1^2``, ``M12 = m2 L1 c2 cos(theta_1 - theta_2)``, ``M22 = I2 + m2 c2^2``,
``h = m2 L1 c2 sin(theta_1 - theta_2) (theta_2'^2, -theta_1'^2)``, ``G = g ((m1 c1 + m2 L1) cos theta_1,
m2 c2 cos theta_2)``.  A hip torque ``tau_h`` enters as ``Q = (tau_h, 0)``, a knee torque ``tau_k``
(knee flexion positive, ``theta_k = theta_1 - theta_2``) as ``Q = (tau_k, -tau_k)``, a force ``f`` at the
ankle as ``Q = J_ankle^T f``.

Segment parameters: Winter's anthropometric tables (thigh 0.100 of body mass, centre of mass 0.433 of
its length from the hip, radius of gyration 0.323; leg and foot 0.061, 0.606, 0.416; thigh length 0.245
and leg length 0.246 of body height) plus orthosis segments (3.0 kg and 2.2 kg, centres 0.20 m from the
joint) -- plausible values, not the thesis's (it gives none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from backend.domain.analysis.lokomat_geometry import LokomatGeometry

G_M_S2 = 9.81
HALF_PI = 0.5 * math.pi


@dataclass(frozen=True, slots=True)
class SegmentParams:
    """Masses (kg), lengths and centre-of-mass distances (m), inertias about the centre of mass (kg m^2)."""

    m1_kg: float
    c1_m: float
    i1_kgm2: float
    l1_m: float
    m2_kg: float
    c2_m: float
    i2_kgm2: float
    l2_m: float


def segment_params(
    body_mass_kg: float,
    height_m: float,
    orthosis_thigh_kg: float = 3.0,
    orthosis_shank_kg: float = 2.2,
    orthosis_com_m: float = 0.20,
    mass_scale: float = 1.0,
) -> SegmentParams:
    """Human (Winter's tables) plus orthosis segment parameters; ``mass_scale`` models strap positioning."""
    lt, ls = 0.245 * height_m, 0.246 * height_m
    mt, ms = 0.100 * body_mass_kg * mass_scale, 0.061 * body_mass_kg * mass_scale
    ct, cs = 0.433 * lt, 0.606 * ls
    it, is_ = mt * (0.323 * lt) ** 2, ms * (0.416 * ls) ** 2
    mo1, mo2, co = orthosis_thigh_kg, orthosis_shank_kg, orthosis_com_m
    m1 = mt + mo1
    c1 = (mt * ct + mo1 * co) / m1
    i1 = it + mt * (ct - c1) ** 2 + mo1 * (co - c1) ** 2 + mo1 * (0.3 * lt) ** 2 / 12.0
    m2 = ms + mo2
    c2 = (ms * cs + mo2 * co) / m2
    i2 = is_ + ms * (cs - c2) ** 2 + mo2 * (co - c2) ** 2 + mo2 * (0.3 * ls) ** 2 / 12.0
    return SegmentParams(m1, c1, i1, lt, m2, c2, i2, ls)


class DrivePoints:
    """The two linear drives of a leg as attachment points (hip axis at the origin)."""

    __slots__ = ("g", "thigh_length_m")

    def __init__(self, geometry: LokomatGeometry, thigh_length_m: float) -> None:
        self.g = geometry
        self.thigh_length_m = thigh_length_m

    def points(self, theta1: float, theta2: float) -> tuple[tuple[float, float], ...]:
        """``(A, B, C, D)``: hip drive frame and thigh points, knee drive thigh and shank-lever points."""
        g = self.g
        a_dir = math.pi + g.beta1_rad
        b_dir = theta1 - g.beta2_rad
        kx, ky = self.thigh_length_m * math.cos(theta1), self.thigh_length_m * math.sin(theta1)
        c_dir = theta1 + math.pi - g.gamma1_rad
        d_dir = theta2 + HALF_PI + g.gamma2_rad
        return (
            (g.l1_m * math.cos(a_dir), g.l1_m * math.sin(a_dir)),
            (g.l2_m * math.cos(b_dir), g.l2_m * math.sin(b_dir)),
            (kx + g.d1_m * math.cos(c_dir), ky + g.d1_m * math.sin(c_dir)),
            (kx + g.d2_m * math.cos(d_dir), ky + g.d2_m * math.sin(d_dir)),
        )

    def lengths(self, theta1: float, theta2: float) -> tuple[float, float]:
        """Drive lengths ``(x1, x2)`` in m, as distances between attachment points."""
        a, b, c, d = self.points(theta1, theta2)
        return math.hypot(b[0] - a[0], b[1] - a[1]), math.hypot(d[0] - c[0], d[1] - c[1])

    def jacobian(self, theta1: float, theta2: float) -> tuple[float, float, float]:
        """``(dx1/dtheta1, dx2/dtheta1, dx2/dtheta2)``: unit drive vector dotted with attachment-point motion."""
        g = self.g
        a, b, c, d = self.points(theta1, theta2)
        ux, uy = b[0] - a[0], b[1] - a[1]
        n = math.hypot(ux, uy)
        b_dir = theta1 - g.beta2_rad
        # dB/dtheta1 = l2 (-sin, cos)(b_dir); A is fixed
        j11 = (ux * (-g.l2_m * math.sin(b_dir)) + uy * (g.l2_m * math.cos(b_dir))) / n
        vx, vy = d[0] - c[0], d[1] - c[1]
        m = math.hypot(vx, vy)
        c_dir = theta1 + math.pi - g.gamma1_rad
        d_dir = theta2 + HALF_PI + g.gamma2_rad
        # the knee point moves with theta1 for both C and D, so only the offsets' rotations remain
        j21 = (vx * (g.d1_m * math.sin(c_dir)) + vy * (-g.d1_m * math.cos(c_dir))) / m
        j22 = (vx * (-g.d2_m * math.sin(d_dir)) + vy * (g.d2_m * math.cos(d_dir))) / m
        return j11, j21, j22

    def forces_from_generalized(self, theta1: float, theta2: float, q1: float, q2: float) -> tuple[float, float]:
        """Drive forces ``(F1, F2)`` producing generalized forces ``Q = J^T F`` (eqs. 4.5-4.6's brackets)."""
        j11, j21, j22 = self.jacobian(theta1, theta2)
        f2 = q2 / j22
        return (q1 - f2 * j21) / j11, f2


def inverse_dynamics(
    p: SegmentParams,
    theta1: float,
    theta2: float,
    dtheta1: float,
    dtheta2: float,
    ddtheta1: float,
    ddtheta2: float,
) -> tuple[float, float]:
    """Generalized forces ``M theta'' + h + G`` the chain needs for the given motion (module docstring)."""
    s12 = math.sin(theta1 - theta2)
    c12 = math.cos(theta1 - theta2)
    k = p.m2_kg * p.l1_m * p.c2_m
    m11 = p.i1_kgm2 + p.m1_kg * p.c1_m**2 + p.m2_kg * p.l1_m**2
    m12 = k * c12
    m22 = p.i2_kgm2 + p.m2_kg * p.c2_m**2
    q1 = m11 * ddtheta1 + m12 * ddtheta2 + k * s12 * dtheta2 * dtheta2
    q2 = m12 * ddtheta1 + m22 * ddtheta2 - k * s12 * dtheta1 * dtheta1
    q1 += G_M_S2 * (p.m1_kg * p.c1_m + p.m2_kg * p.l1_m) * math.cos(theta1)
    q2 += G_M_S2 * p.m2_kg * p.c2_m * math.cos(theta2)
    return q1, q2


def ankle_position(p: SegmentParams, theta1: float, theta2: float) -> tuple[float, float]:
    return (
        p.l1_m * math.cos(theta1) + p.l2_m * math.cos(theta2),
        p.l1_m * math.sin(theta1) + p.l2_m * math.sin(theta2),
    )


def ankle_force_generalized(
    p: SegmentParams, theta1: float, theta2: float, fx: float, fy: float
) -> tuple[float, float]:
    """``J_ankle^T f``: generalized forces of a force ``(fx, fy)`` (N) acting at the ankle."""
    return (
        p.l1_m * (-math.sin(theta1) * fx + math.cos(theta1) * fy),
        p.l2_m * (-math.sin(theta2) * fx + math.cos(theta2) * fy),
    )


def ankle_velocity_x(p: SegmentParams, theta1: float, theta2: float, dtheta1: float, dtheta2: float) -> float:
    return -p.l1_m * math.sin(theta1) * dtheta1 - p.l2_m * math.sin(theta2) * dtheta2

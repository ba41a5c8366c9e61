"""Lokomat actuator geometry: actuator lengths, moment arms and angle conventions (thesis 4.3.3-4.3.4).

Angles (thesis Fig. 4.3): ``theta_1`` and ``theta_2`` are the anticlockwise angles from the x axis to the
upper (thigh) and lower (shank) limb segments; x points in the walking direction, y up, so a thigh
hanging straight down has ``theta_1 = 3 pi / 2``.  The Lokomat measures hip and knee joint angles
``theta_h`` (flexion positive) and ``theta_k`` (knee flexion positive), related by eqs. 4.15-4.18.

Actuator lengths.  The moment arms of eqs. 4.11, 4.13 and 4.14 are the derivatives of

    x1 = sqrt(l1^2 + l2^2 + 2 l1 l2 cos(theta_1 - beta_1 - beta_2))                      (hip drive)
    x2 = sqrt(d1^2 + d2^2 + 2 d1 d2 sin(theta_1 - theta_2 - gamma_1 - gamma_2))          (knee drive)

which is the law of cosines for the triangles of Fig. 4.4.  The thesis prints no numbers for the
constants, so **we chose plausible ones** (:data:`LOKOMAT_GEOMETRY`) and an attachment layout that
yields exactly these formulas:

* hip drive: from a frame point A at ``l1`` from the hip axis, in the direction ``pi + beta_1`` (behind
  and slightly below the hip), to a thigh point B at ``l2`` from the hip axis, ``beta_2`` behind the thigh
  axis (direction ``theta_1 - beta_2``).  The drive lengthens as the hip flexes.
* knee drive: from a thigh point C at ``d1`` above the knee axis, ``gamma_1`` in front of the thigh axis
  (direction ``theta_1 + pi - gamma_1``), to a lever point D at ``d2`` from the knee axis on the shank,
  pointing forward (direction ``theta_2 + pi/2 + gamma_2``).  The drive lengthens as the knee flexes.

With l1 = 0.28 m, l2 = 0.13 m, beta = 20 deg + 15 deg the hip moment arm is 0.119-0.130 m over the gait's
hip range (-0.24 to 0.44 rad), and with d1 = 0.22 m, d2 = 0.07 m, gamma = 6 deg + 26 deg the knee moment arm
is 0.049-0.070 m over the knee range (0.05 to 1.12 rad); neither changes sign, so forces map to torques
without a singularity.  Strokes over the gait are about 87 mm (hip) and 68 mm (knee).  The simulator
(``sim_devices.lokomat``) builds the drives from these
attachment points as plane vectors, independently of the closed forms here; the unit tests check one
against the other by finite differences.

Everything here has a plain-Python scalar form (for the per-sample estimator) and a numpy array form
(for offline calibration); the tests check they agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

THREE_HALVES_PI = 1.5 * math.pi


@dataclass(frozen=True, slots=True)
class LokomatGeometry:
    """Constants of thesis Fig. 4.4 (lengths in m, angles in rad).  See the module docstring."""

    l1_m: float = 0.28
    l2_m: float = 0.13
    beta1_rad: float = math.radians(20.0)
    beta2_rad: float = math.radians(15.0)
    d1_m: float = 0.22
    d2_m: float = 0.07
    gamma1_rad: float = math.radians(6.0)
    gamma2_rad: float = math.radians(26.0)

    # ---------------------------------------------------------------------- actuator lengths (scalar)
    def hip_actuator_length_m(self, theta1_rad: float) -> float:
        """``x1(theta_1)``, whose derivative is eq. 4.11."""
        l1, l2 = self.l1_m, self.l2_m
        return math.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * math.cos(theta1_rad - self.beta1_rad - self.beta2_rad))

    def knee_actuator_length_m(self, theta1_rad: float, theta2_rad: float) -> float:
        """``x2(theta_1, theta_2)``, whose partial derivatives are eqs. 4.13-4.14."""
        d1, d2 = self.d1_m, self.d2_m
        psi = theta1_rad - theta2_rad - self.gamma1_rad - self.gamma2_rad
        return math.sqrt(d1 * d1 + d2 * d2 + 2.0 * d1 * d2 * math.sin(psi))

    # ------------------------------------------------------------------------- moment arms (scalar)
    def moment_arms(self, theta1_rad: float, theta2_rad: float) -> tuple[float, float, float]:
        """``(dx1/dtheta1, dx2/dtheta1, dx2/dtheta2)`` in m/rad, eqs. 4.11, 4.13, 4.14 (dx1/dtheta2 = 0, 4.12)."""
        l1, l2, d1, d2 = self.l1_m, self.l2_m, self.d1_m, self.d2_m
        phi = theta1_rad - self.beta1_rad - self.beta2_rad
        a11 = -l1 * l2 * math.sin(phi) / math.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * math.cos(phi))
        psi = theta1_rad - theta2_rad - self.gamma1_rad - self.gamma2_rad
        a21 = d1 * d2 * math.cos(psi) / math.sqrt(d1 * d1 + d2 * d2 + 2.0 * d1 * d2 * math.sin(psi))
        return a11, a21, -a21

    # -------------------------------------------------------------------------- moment arms (array)
    def moment_arms_array(
        self, theta1_rad: ArrayLike, theta2_rad: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Array form of :meth:`moment_arms`."""
        t1 = np.asarray(theta1_rad, dtype=float)
        t2 = np.asarray(theta2_rad, dtype=float)
        l1, l2, d1, d2 = self.l1_m, self.l2_m, self.d1_m, self.d2_m
        phi = t1 - self.beta1_rad - self.beta2_rad
        a11 = -l1 * l2 * np.sin(phi) / np.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * np.cos(phi))
        psi = t1 - t2 - self.gamma1_rad - self.gamma2_rad
        a21 = d1 * d2 * np.cos(psi) / np.sqrt(d1 * d1 + d2 * d2 + 2.0 * d1 * d2 * np.sin(psi))
        return a11, a21, -a21

    def to_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


#: the geometry of the (simulated) Lokomat used throughout the project
LOKOMAT_GEOMETRY = LokomatGeometry()


def segment_angles(theta_h_rad: float, theta_k_rad: float) -> tuple[float, float]:
    """Joint angles to segment angles, eqs. 4.15-4.16.

    ``theta_1 = 3pi/2 + theta_h``, ``theta_2 = theta_1 - theta_k``."""
    t1 = THREE_HALVES_PI + theta_h_rad
    return t1, t1 - theta_k_rad


def segment_rates(dtheta_h_rad_s: float, dtheta_k_rad_s: float) -> tuple[float, float]:
    """Joint angular velocities to segment ones, eqs. 4.17-4.18."""
    return dtheta_h_rad_s, dtheta_h_rad_s - dtheta_k_rad_s


def segment_angles_array(
    theta_h_rad: ArrayLike, theta_k_rad: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Array form of :func:`segment_angles` (eqs. 4.15-4.16)."""
    t1 = THREE_HALVES_PI + np.asarray(theta_h_rad, dtype=float)
    return t1, t1 - np.asarray(theta_k_rad, dtype=float)

"""One fitting of the subject into the Lokomat: the passive properties that change from day to day.

Thesis 4.5: passive properties "are sensitive to the subject's exact positioning within the Lokomat which
can vary slightly from test to test as the harness and straps are fitted and refitted", which is why a
passive model from another day fits worse (Table 4.2).  Each simulated session draws a new fitting from
its seed: per leg, the straps' (and the subject's passive tissues') elastic joint torques with their
neutral angles and a two-joint (biarticular) coupling, cuff misalignment torques, joint friction, how the
segments sit (mass scale), how much of the stance load the machine carries, foot-belt shear, and the
force sensors' tare offsets.  All ranges are chosen to be plausible, not taken from the thesis.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class LegFitting:
    theta_h0_rad: float
    theta_k0_rad: float
    k_hip_nm_rad: float
    k_knee_nm_rad: float
    k_biarticular_nm_rad: float
    cuff_hip_nm: float
    cuff_knee_nm: float
    cuff_freq_per_rad: float
    cuff_phase_h_rad: float
    cuff_phase_k_rad: float
    viscous_hip_nms_rad: float
    viscous_knee_nms_rad: float
    coulomb_hip_nm: float
    coulomb_knee_nm: float
    mass_scale: float
    machine_stance_share: float
    shear_coefficient: float
    hip_force_offset_n: float
    knee_force_offset_n: float

    def passive_joint_torques(
        self, theta_h: float, theta_k: float, dtheta_h: float, dtheta_k: float
    ) -> tuple[float, float]:
        """Elastic, cuff and friction joint torques ``(tau_h, tau_k)`` (N m, flexion positive) on the leg.

        Elastic part from the potential ``k_h e_h^2/2 + k_k e_k^2/2 + k_bi (s^2/2 + 3 s^4/4)`` with
        ``e = theta - theta_0`` and the biarticular stretch ``s = e_h - 0.5 e_k`` (hamstrings: stretched by
        hip flexion and knee extension), so the hip-knee coupling is not additive.
        """
        eh = theta_h - self.theta_h0_rad
        ek = theta_k - self.theta_k0_rad
        s = eh - 0.5 * ek
        bi = self.k_biarticular_nm_rad * (s + 3.0 * s * s * s)
        w = self.cuff_freq_per_rad
        tau_h = -self.k_hip_nm_rad * eh - bi + self.cuff_hip_nm * math.sin(w * theta_h + self.cuff_phase_h_rad)
        tau_k = -self.k_knee_nm_rad * ek + 0.5 * bi + self.cuff_knee_nm * math.sin(w * theta_k + self.cuff_phase_k_rad)
        tau_h -= self.viscous_hip_nms_rad * dtheta_h + self.coulomb_hip_nm * math.tanh(dtheta_h / 0.05)
        tau_k -= self.viscous_knee_nms_rad * dtheta_k + self.coulomb_knee_nm * math.tanh(dtheta_k / 0.05)
        return tau_h, tau_k


@dataclass(frozen=True)
class StrapFitting:
    legs: tuple[LegFitting, LegFitting]

    def to_dict(self) -> dict:
        return {"left": asdict(self.legs[0]), "right": asdict(self.legs[1])}


def draw_fitting(rng: np.random.Generator, variability: float = 1.0) -> StrapFitting:
    """A random fitting; ``variability`` scales the day-to-day spread (0 = always the nominal fitting)."""

    def u(lo: float, hi: float) -> float:
        mid = 0.5 * (lo + hi)
        return mid + variability * (float(rng.uniform(lo, hi)) - mid)

    def n(mean: float, sd: float) -> float:
        return mean + variability * sd * float(rng.standard_normal())

    legs = []
    for _ in range(2):
        legs.append(
            LegFitting(
                theta_h0_rad=n(0.05, 0.12),
                theta_k0_rad=n(0.35, 0.15),
                k_hip_nm_rad=u(4.0, 20.0),
                k_knee_nm_rad=u(2.0, 10.0),
                k_biarticular_nm_rad=u(3.0, 12.0),
                cuff_hip_nm=u(0.0, 6.0),
                cuff_knee_nm=u(0.0, 4.0),
                cuff_freq_per_rad=u(4.0, 9.0),
                cuff_phase_h_rad=float(rng.uniform(0.0, 2.0 * math.pi)),
                cuff_phase_k_rad=float(rng.uniform(0.0, 2.0 * math.pi)),
                viscous_hip_nms_rad=u(0.6, 1.8),
                viscous_knee_nms_rad=u(0.15, 0.5),
                coulomb_hip_nm=u(0.8, 2.5),
                coulomb_knee_nm=u(0.2, 0.7),
                mass_scale=u(0.88, 1.12),
                machine_stance_share=u(0.10, 0.50),
                shear_coefficient=u(0.01, 0.05),
                hip_force_offset_n=n(0.0, 20.0),
                knee_force_offset_n=n(0.0, 20.0),
            )
        )
    return StrapFitting((legs[0], legs[1]))

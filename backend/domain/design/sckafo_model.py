"""SCKAFO knee actuator: DC motor + gearhead + orthosis link (SCKAFO paper, Table 3, Fig. 10, eq. 4).

State ``x = [i, dtheta_m, theta_m, dtheta_o, theta_o]`` (armature current, motor velocity and angle,
orthosis velocity and angle), input the armature voltage ``V_in``, output ``theta_o``::

    L i'        = -R i - Kb w_m + V
    J_m w_m'    = Kt i - (b_m + b) w_m - K th_m + b w_o + K th_o
    J_o w_o'    = b w_m + K th_m - (b + b_o) w_o - K th_o

(the A matrix printed in the paper).  Table 3 gives K as "100 N/m"; for a torsional link the unit is
N m/rad, which we use.  Kb = 27.9e-5 V s/rad is three orders below Kt = 0.0251 N m/A (in SI they would
be equal); we keep the printed values, they are what eq. 4 was reduced from.

Reduction to eq. 4, ``P(s) = G/(s (T s + 1))``: keep the integrator and the slowest stable pole, match
the velocity DC gain.  From Table 3: ``G = Kt / (R (b_m + b_o) + Kt Kb) = 3.584`` rad/(V s) (paper
3.58) and the slow pole at -114.2 rad/s, i.e. ``T = 8.76 ms``, not the paper's 0.01 s (the paper rounds;
the remaining poles are the electrical pole at -1282 rad/s and the link resonance at 2854 rad/s).
The published eq. 4 (G = 3.58, T = 0.01) is what the paper's tuning numbers use, so
:data:`EQ4_PUBLISHED` is the default plant of the fractional designs.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from backend.domain.runner.loop_guard import off_loop

__all__ = ["SckafoParameters", "TABLE3", "EQ4_PUBLISHED", "state_space", "transfer_function", "reduce_to_eq4"]


@dataclass(frozen=True)
class SckafoParameters:
    """SCKAFO paper Table 3, SI units."""

    L_m_h: float = 0.322e-3
    R_m_ohm: float = 0.413
    J_m_kg_m2: float = 1.35e-5
    b_m_nms_rad: float = 1.54e-3
    K_b_vs_rad: float = 27.9e-5
    K_t_nm_a: float = 0.0251
    J_o_kg_m2: float = 1.35e-4
    b_o_nms_rad: float = 0.0154
    K_nm_rad: float = 100.0
    b_nms_rad: float = 0.0001


TABLE3 = SckafoParameters()

#: Eq. 4 as printed: (G, T) of ``G / (s (T s + 1))``.
EQ4_PUBLISHED = (3.58, 0.01)


def state_space(p: SckafoParameters = TABLE3) -> control.StateSpace:
    """The 5-state model of the paper (A, B as printed, y = theta_o)."""
    A = np.array(
        [
            [-p.R_m_ohm / p.L_m_h, -p.K_b_vs_rad / p.L_m_h, 0.0, 0.0, 0.0],
            [p.K_t_nm_a / p.J_m_kg_m2, -(p.b_m_nms_rad + p.b_nms_rad) / p.J_m_kg_m2, -p.K_nm_rad / p.J_m_kg_m2,
             p.b_nms_rad / p.J_m_kg_m2, p.K_nm_rad / p.J_m_kg_m2],
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [0.0, p.b_nms_rad / p.J_o_kg_m2, p.K_nm_rad / p.J_o_kg_m2, -(p.b_nms_rad + p.b_o_nms_rad) / p.J_o_kg_m2,
             -p.K_nm_rad / p.J_o_kg_m2],
            [0.0, 0.0, 0.0, 1.0, 0.0],
        ]
    )
    B = np.array([[1.0 / p.L_m_h], [0.0], [0.0], [0.0], [0.0]])
    C = np.array([[0.0, 0.0, 0.0, 0.0, 1.0]])
    return control.ss(A, B, C, np.zeros((1, 1)))


def transfer_function(p: SckafoParameters = TABLE3) -> control.TransferFunction:
    return control.tf(state_space(p))


@off_loop
def reduce_to_eq4(p: SckafoParameters = TABLE3) -> tuple[float, float]:
    """``(G, T)`` of the dominant-pole reduction (module docstring)."""
    sys = state_space(p)
    eig = np.linalg.eigvals(sys.A)
    nonzero = eig[np.abs(eig) > 1e-6 * np.max(np.abs(eig))]
    slow = nonzero[np.argmin(np.abs(nonzero))]
    if abs(slow.imag) > 1e-9 * abs(slow):
        raise ValueError("the slowest non-zero mode is oscillatory: no first-order reduction")
    T = -1.0 / slow.real
    # velocity DC gain: output theta_o' = C A x; steady state of the velocity model
    vel = control.ss(sys.A, sys.B, sys.C @ sys.A, np.zeros((1, 1)))
    # the velocity model still has the integrator's (zero) eigenvalue, but it is unobservable from C A;
    # evaluate s*P(s) at a very low frequency instead of dcgain() to avoid the singular A.
    G = float(np.real(np.asarray(vel(1j * 1e-6)).ravel()[0]))
    return G, float(T)

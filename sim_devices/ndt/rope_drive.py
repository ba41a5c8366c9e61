"""The NDT rope drive: a stepper motor pulling a rope into a load cell (NDT paper section IV-A, Fig. 5).

The paper identifies (N4SID, ten closed-loop experiments with the load cell fixed to the ground) the map from the
stepper's pulse frequency ``u`` to the rope force ``y`` and picks, by the gap metric, the nominal plant

    G0(s) = (-21.39 s + 339.4) / (s^2 + 39.09 s + 64.89)          (section IV-A; max gap to the ten: 0.019427)

i.e. DC gain 5.2304 lb per unit of u, a right-half-plane zero at 15.867 rad/s and real poles at -1.7372 and
-37.353 rad/s.  The paper does not give the unit of ``u``; we take **kHz of step pulses** (so the drive's
+-10 kHz covers the 50 lb cell, and 1 kHz holds ~5.2 lb) and say so in the actuator's name.

Family: each simulated session draws a plant around G0 (``sample_plant``) by perturbing the DC gain, the zero and
the two poles by independent log-normal factors (SD 1.5 %, truncated at 2.5 SD).  With those numbers ten draws
have a largest chordal distance (the nu-gap for these stable, same-RHP-zero plants) to G0 of about 0.02, like the
paper's 0.019427; tests/unit/sim/test_ndt_rope_drive.py measures it.  ``corner_plants`` lists the 16 extreme
members for worst-case tests.

Integration (plain Python per step, exact for a piecewise-constant input): partial fractions
``G(s) = d0 + r1/(s + p1) + r2/(s + p2)`` (``d0`` = 0 here: strictly proper), each mode stepped as
``x <- e^{-p h} x + (1 - e^{-p h})/p * u``, exact for any step ``h`` (so the station can integrate to arbitrary
sample instants without a fixed grid).  Two ``math.exp`` and a few multiplications per step (~1 us).

A rope only pulls: the linear model's output is the rope's tension *if taut*; a negative value means slack rope
(the motor paid out more than the patient took up), and the force is then 0 (``RopeDrive.force_lb``); the
patient's fore-aft motion loads a taut rope (the station's disturbance), and a slack one not at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: NDT section IV-A nominal plant, descending powers of s
G0_NUM: tuple[float, ...] = (-21.39, 339.4)
G0_DEN: tuple[float, ...] = (1.0, 39.09, 64.89)
PAPER_MAX_GAP = 0.019427
_exp = math.exp
FAMILY_SD = 0.015
FAMILY_TRUNCATE_SD = 2.5


def _poles_zero_gain(num: tuple[float, ...], den: tuple[float, ...]) -> tuple[float, float, float, float]:
    b1, b0 = num
    a2, a1, a0 = den
    disc = a1 * a1 - 4.0 * a2 * a0
    if disc <= 0:
        raise ValueError("the rope-drive model needs two distinct real poles")
    r = math.sqrt(disc)
    p_slow = (a1 - r) / (2.0 * a2)  # magnitudes of the poles (poles are -p)
    p_fast = (a1 + r) / (2.0 * a2)
    zero = -b0 / b1  # RHP zero (positive)
    gain = b0 / a0
    return gain, zero, p_slow, p_fast


G0_GAIN, G0_ZERO, G0_POLE_SLOW, G0_POLE_FAST = _poles_zero_gain(G0_NUM, G0_DEN)


@dataclass(frozen=True)
class RopePlant:
    """``G(s) = gain (1 - s/zero) / ((1 + s/p_slow)(1 + s/p_fast))`` (lb per kHz)."""

    gain: float
    zero: float
    p_slow: float
    p_fast: float

    @classmethod
    def nominal(cls) -> "RopePlant":
        return cls(G0_GAIN, G0_ZERO, G0_POLE_SLOW, G0_POLE_FAST)

    def tf(self) -> dict[str, list[float]]:
        """``{"num", "den"}`` in descending powers of s (the API's transfer-function form)."""
        k = self.gain * self.p_slow * self.p_fast
        num = [-k / self.zero, k]
        den = [1.0, self.p_slow + self.p_fast, self.p_slow * self.p_fast]
        return {"num": num, "den": den}

    def freq_response(self, w_rad_s: np.ndarray) -> np.ndarray:
        s = 1j * np.asarray(w_rad_s, dtype=float)
        return self.gain * (1 - s / self.zero) / ((1 + s / self.p_slow) * (1 + s / self.p_fast))

    def residues(self) -> tuple[float, float]:
        """``r1, r2`` of ``G(s) = r1/(s + p_slow) + r2/(s + p_fast)``."""
        k = self.gain * self.p_slow * self.p_fast
        b1, b0 = -k / self.zero, k
        r1 = (b1 * (-self.p_slow) + b0) / (self.p_fast - self.p_slow)
        r2 = (b1 * (-self.p_fast) + b0) / (self.p_slow - self.p_fast)
        return r1, r2


def sample_plant(rng: np.random.Generator, sd: float = FAMILY_SD) -> RopePlant:
    """One member of the family around G0 (log-normal factors on gain, zero and poles, truncated)."""
    e = np.clip(rng.normal(0.0, sd, size=4), -FAMILY_TRUNCATE_SD * sd, FAMILY_TRUNCATE_SD * sd)
    return RopePlant(
        G0_GAIN * math.exp(e[0]), G0_ZERO * math.exp(e[1]), G0_POLE_SLOW * math.exp(e[2]),
        G0_POLE_FAST * math.exp(e[3]),
    )


def corner_plants(sd: float = FAMILY_SD) -> list[RopePlant]:
    """The 16 extreme members of the family (every factor at +-2.5 SD)."""
    f = math.exp(FAMILY_TRUNCATE_SD * sd)
    out = []
    for i in range(16):
        s = [f if (i >> b) & 1 else 1.0 / f for b in range(4)]
        out.append(RopePlant(G0_GAIN * s[0], G0_ZERO * s[1], G0_POLE_SLOW * s[2], G0_POLE_FAST * s[3]))
    return out


class RopeDrive:
    """One rope drive's state: the plant's two modes, stepped exactly for a held input (plain Python)."""

    __slots__ = ("plant", "r1", "r2", "p1", "p2", "x1", "x2", "u_khz")

    def __init__(self, plant: RopePlant) -> None:
        self.plant = plant
        self.r1, self.r2 = plant.residues()
        self.p1, self.p2 = plant.p_slow, plant.p_fast
        self.x1 = 0.0
        self.x2 = 0.0
        self.u_khz = 0.0

    def reset(self) -> None:
        self.x1 = self.x2 = 0.0

    def advance(self, h_s: float) -> None:
        """Integrate ``h_s`` seconds with the held command ``u_khz`` (exact ZOH)."""
        if h_s <= 0.0:
            return
        u = self.u_khz
        e1 = math.exp(-self.p1 * h_s)
        e2 = math.exp(-self.p2 * h_s)
        self.x1 = e1 * self.x1 + (1.0 - e1) / self.p1 * u
        self.x2 = e2 * self.x2 + (1.0 - e2) / self.p2 * u

    def step(self, h_s: float, disturbance_lb: float = 0.0) -> float:
        """:meth:`advance` by ``h_s`` then :meth:`force_lb` with ``disturbance_lb``, in one call (the station's
        integration step: the same operations in the same order as the two calls)."""
        if h_s > 0.0:
            u = self.u_khz
            p1, p2 = self.p1, self.p2
            e1 = _exp(-p1 * h_s)
            e2 = _exp(-p2 * h_s)
            x1 = self.x1 = e1 * self.x1 + (1.0 - e1) / p1 * u
            x2 = self.x2 = e2 * self.x2 + (1.0 - e2) / p2 * u
        else:
            x1, x2 = self.x1, self.x2
        y = self.r1 * x1 + self.r2 * x2
        if y <= 0.0:
            return 0.0  # slack: the patient's motion only takes up slack
        f = y + disturbance_lb * (y if y < 1.0 else 1.0)
        return f if f > 0.0 else 0.0

    def linear_output_lb(self) -> float:
        """The linear model's output (tension if taut, negative = slack)."""
        return self.r1 * self.x1 + self.r2 * self.x2

    def force_lb(self, disturbance_lb: float = 0.0) -> float:
        """Rope tension: the linear output plus the patient's disturbance, never below 0 (a rope only pulls)."""
        y = self.r1 * self.x1 + self.r2 * self.x2
        if y <= 0.0:
            return 0.0  # slack: the patient's motion only takes up slack
        # a barely tensioned rope is partly slack: the patient's motion loads it in proportion (up to 1 lb)
        f = y + disturbance_lb * (y if y < 1.0 else 1.0)
        return f if f > 0.0 else 0.0

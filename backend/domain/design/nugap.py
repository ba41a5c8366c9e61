"""Vinnicombe nu-gap metric, the nominal model of a plant family, and a family generator.

NDT paper section IV-A: the nominal ``G0`` is the identified model that minimises the largest gap to
the others, ``G0 = argmin_{G0} max_i delta(G0, G_i)`` (the paper finds 0.019427 for its ten models).
The paper cites the gap of Georgiou & Smith; we compute the *nu*-gap (Vinnicombe), which is the gap
used in practice with loop shaping (MATLAB ``gapmetric``/``nugap``) and bounds the same robustness
statement ``b(G0, K) > delta``.

For SISO ``G1 = n1/d1``, ``G2 = n2/d2`` (Vinnicombe 1993; Zhou & Doyle, Essentials, ch. 17):

    delta_nu(G1, G2) = sup_w kappa(G1(jw), G2(jw))   if the winding-number condition holds, else 1
    kappa = |G1 - G2| / sqrt((1 + |G1|^2)(1 + |G2|^2))   (chordal distance on the Riemann sphere)

Winding-number condition: ``1 + G2~ G1`` has no zero on the extended imaginary axis and
``wno(1 + G2~ G1) + eta(G1) - eta(G2) - eta0(G2) = 0``, with ``G~(s) = G(-s)``, eta = number of open
right-half-plane poles, eta0 = number of imaginary-axis poles, and ``wno`` the winding number along
the Nyquist D-contour indented to the right of imaginary-axis poles.  Writing
``1 + G2~ G1 = p(s) / (d2(-s) d1(s))`` with ``p(s) = d2(-s) d1(s) + n2(-s) n1(s)``, counting
enclosed zeros minus enclosed poles shows the condition is equivalent to: **p has no root on the
imaginary axis, does not drop degree (no root at infinity), and has exactly deg(d2) roots in the open
right half plane** (coprime n_i, d_i).  We test it that way (polynomial roots), and the tests check it
against a numerically unwrapped winding number.  kappa is evaluated in homogeneous form
``|n1 d2 - n2 d1| / sqrt((|n1|^2 + |d1|^2)(|n2|^2 + |d2|^2))`` so imaginary-axis poles are harmless.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence, TypeAlias

import control
import numpy as np
from scipy.optimize import brentq, minimize_scalar

from backend.domain.design.transfer_functions import TF, parse_tf
from backend.domain.runner.loop_guard import off_loop

__all__ = [
    "chordal_distance",
    "winding_condition",
    "nu_gap",
    "FamilyNominal",
    "nominal_of_family",
    "PlantFamily",
    "perturbed_family",
]

TFLike: TypeAlias = TF | Mapping[str, Any] | control.TransferFunction


def _minimal(tf: TFLike) -> TF:
    t = parse_tf(tf)
    if len(t.den) == 1:
        return t
    sys = control.minreal(control.tf(list(t.num), list(t.den)), tol=1e-9 * max(1.0, max(abs(c) for c in t.den)),
                          verbose=False)
    num = np.atleast_1d(np.squeeze(sys.num[0][0]))
    den = np.atleast_1d(np.squeeze(sys.den[0][0]))
    return parse_tf({"num": num, "den": den})


def _homogeneous(t: TF, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.polyval(t.num, s), np.polyval(t.den, s)


def _at_infinity(t: TF) -> tuple[float, float]:
    nd = len(t.den) - 1
    nn = len(t.num) - 1
    return (t.num[0] if nn == nd else 0.0), 1.0  # monic denominator (parse_tf)


def chordal_distance(g1: TFLike, g2: TFLike, omega_rad_s: np.ndarray | float) -> np.ndarray:
    """kappa(G1(jw), G2(jw)) on a frequency grid (``np.inf`` allowed: evaluates the limit)."""
    t1, t2 = parse_tf(g1), parse_tf(g2)
    w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
    out = np.empty(w.size)
    fin = np.isfinite(w)
    s = 1j * w[fin]
    n1, d1 = _homogeneous(t1, s)
    n2, d2 = _homogeneous(t2, s)
    out[fin] = np.abs(n1 * d2 - n2 * d1) / np.sqrt(
        (np.abs(n1) ** 2 + np.abs(d1) ** 2) * (np.abs(n2) ** 2 + np.abs(d2) ** 2)
    )
    if (~fin).any():
        a1, b1 = _at_infinity(t1)
        a2, b2 = _at_infinity(t2)
        out[~fin] = abs(a1 * b2 - a2 * b1) / np.sqrt((a1 ** 2 + b1 ** 2) * (a2 ** 2 + b2 ** 2))
    return out


def _mirror(coefs: Sequence[float] | np.ndarray) -> np.ndarray:
    """Coefficients (descending) of p(-s) from those of p(s)."""
    c = np.asarray(coefs, dtype=float)
    n = c.size - 1
    return c * np.array([(-1.0) ** (n - i) for i in range(c.size)])


def winding_condition(g1: TFLike, g2: TFLike, tol: float = 1e-9) -> dict[str, Any]:
    """Evaluate the nu-gap winding-number condition (module docstring); returns details and ``ok``."""
    t1, t2 = _minimal(g1), _minimal(g2)
    p = np.polyadd(np.polymul(_mirror(t2.den), t1.den), np.polymul(_mirror(t2.num), t1.num))
    generic_degree = (len(t1.den) - 1) + (len(t2.den) - 1)
    scale = max(1.0, float(np.max(np.abs(p))))
    nz = np.flatnonzero(np.abs(p) > 1e-12 * scale)
    if nz.size == 0:
        return {"ok": False, "reason": "1 + G2~ G1 is identically zero", "rhp_roots": None, "required": None}
    p = p[nz[0]:]
    degree = p.size - 1
    if degree < generic_degree:
        return {"ok": False, "reason": "1 + G2~ G1 vanishes at infinite frequency", "rhp_roots": None,
                "required": len(t2.den) - 1}
    roots = np.roots(p) if degree > 0 else np.array([])
    on_axis = np.abs(np.real(roots)) <= tol * np.maximum(1.0, np.abs(roots))
    if on_axis.any():
        return {"ok": False, "reason": "1 + G2~ G1 has a zero on the imaginary axis", "rhp_roots": None,
                "required": len(t2.den) - 1}
    n_rhp = int(np.sum(np.real(roots) > 0))
    required = len(t2.den) - 1
    return {"ok": n_rhp == required, "reason": "" if n_rhp == required else "winding number mismatch",
            "rhp_roots": n_rhp, "required": required}


def _frequency_grid(t1: TF, t2: TF, n: int) -> np.ndarray:
    mags = [abs(r) for t in (t1, t2) for poly in (t.num, t.den) if len(poly) > 1 for r in np.roots(poly)]
    mags = [m for m in mags if m > 0]
    lo = min(mags) / 1e3 if mags else 1e-3
    hi = max(mags) * 1e3 if mags else 1e3
    return np.logspace(np.log10(lo), np.log10(hi), n)


@off_loop
def nu_gap(g1: TFLike, g2: TFLike, n_grid: int = 2000) -> float:
    """Vinnicombe nu-gap between two SISO continuous plants, in [0, 1] (module docstring)."""
    t1, t2 = _minimal(g1), _minimal(g2)
    if not winding_condition(t1, t2)["ok"]:
        return 1.0
    grid = _frequency_grid(t1, t2, n_grid)
    vals = chordal_distance(t1, t2, grid)
    best = float(max(vals.max(), chordal_distance(t1, t2, np.array([0.0, np.inf])).max()))
    i = int(np.argmax(vals))
    if 0 < i < grid.size - 1:
        lo, hi = np.log(grid[i - 1]), np.log(grid[i + 1])
        res = minimize_scalar(lambda lw: -float(chordal_distance(t1, t2, np.exp(lw))[0]), bounds=(lo, hi),
                              method="bounded", options={"xatol": 1e-10})
        best = max(best, -float(res.fun))
    return float(min(1.0, max(0.0, best)))


@dataclass(frozen=True)
class FamilyNominal:
    nominal_index: int
    max_gap: float
    gaps: np.ndarray  # symmetric matrix of pairwise nu-gaps

    def to_dict(self) -> dict[str, Any]:
        return {"nominal_index": self.nominal_index, "max_gap": self.max_gap, "gaps": self.gaps.tolist()}


@off_loop
def nominal_of_family(family: Sequence[TFLike]) -> FamilyNominal:
    """``argmin_i max_j delta_nu(G_i, G_j)`` over the family (NDT paper section IV-A)."""
    plants = [_minimal(g) for g in family]
    n = len(plants)
    if n < 2:
        raise ValueError("a family needs at least two plants")
    gaps = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            gaps[i, j] = gaps[j, i] = nu_gap(plants[i], plants[j])
    worst = gaps.max(axis=1)
    idx = int(np.argmin(worst))
    return FamilyNominal(idx, float(worst[idx]), gaps)


@dataclass(frozen=True)
class PlantFamily:
    plants: tuple[TF, ...]
    nominal_index: int
    gaps_to_nominal: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "plants": [p.to_dict() for p in self.plants],
            "nominal_index": self.nominal_index,
            "gaps_to_nominal": list(self.gaps_to_nominal),
        }


def _perturb(t0: TF, direction: np.ndarray, scale: float) -> TF:
    """Multiply every free coefficient c by exp(scale * d_c) (signs and structure kept)."""
    num = np.array(t0.num, dtype=float)
    den = np.array(t0.den, dtype=float)
    free = [("n", i) for i in range(num.size) if num[i] != 0.0]
    free += [("d", i) for i in range(1, den.size) if den[i] != 0.0]
    for (kind, i), d in zip(free, direction):
        if kind == "n":
            num[i] *= np.exp(scale * d)
        else:
            den[i] *= np.exp(scale * d)
    return parse_tf({"num": num, "den": den})


def _n_free(t0: TF) -> int:
    return sum(1 for c in t0.num if c != 0.0) + sum(1 for c in t0.den[1:] if c != 0.0)


@off_loop
def perturbed_family(
    g0: TFLike,
    n_plants: int = 10,
    max_gap: float = 0.02,
    *,
    seed: int = 0,
    min_fraction: float = 0.5,
    include_nominal: bool = True,
) -> PlantFamily:
    """A seeded family of plants whose nu-gap to ``g0`` is in ``[min_fraction, 1] * max_gap``.

    Each perturbed plant multiplies the coefficients of ``g0`` by ``exp(scale * d)`` for a random unit
    direction d (same structure and signs), with the scale found by root-finding so the gap equals a
    target drawn uniformly in the band.  Directions come in antithetic pairs (+d, -d), so ``g0`` sits
    in the middle of the family (what the argmin-max nominal of the NDT paper presumes).  With
    ``include_nominal`` ``g0`` itself is one of the ``n_plants``, at a seeded random position.
    """
    t0 = _minimal(g0)
    if not 0 < max_gap < 1 or not 0 < min_fraction <= 1:
        raise ValueError("need 0 < max_gap < 1 and 0 < min_fraction <= 1")
    rng = np.random.default_rng(seed)
    n_pert = n_plants - 1 if include_nominal else n_plants
    if n_pert < 1:
        raise ValueError("n_plants too small")
    dim = _n_free(t0)
    dirs: list[np.ndarray] = []
    while len(dirs) < n_pert:
        d = rng.standard_normal(dim)
        d /= np.linalg.norm(d)
        dirs.append(d)
        if len(dirs) < n_pert:
            dirs.append(-d)
    plants: list[TF] = []
    gaps: list[float] = []
    for d in dirs:
        target = float(rng.uniform(min_fraction, 1.0) * max_gap)

        def f(sc: float, d: np.ndarray = d, target: float = target) -> float:
            return nu_gap(t0, _perturb(t0, d, sc)) - target

        hi = 1e-3
        while f(hi) < 0:
            hi *= 2.0
            if hi > 50:
                raise ValueError("could not reach the requested gap by coefficient scaling")
        sc = brentq(f, 0.0, hi, xtol=1e-10)
        p = _perturb(t0, d, sc)
        plants.append(p)
        gaps.append(nu_gap(t0, p))
    nominal_index = -1
    if include_nominal:
        nominal_index = int(rng.integers(0, n_plants))
        plants.insert(nominal_index, t0)
        gaps.insert(nominal_index, 0.0)
    return PlantFamily(tuple(plants), nominal_index, tuple(gaps))

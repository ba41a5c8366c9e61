"""RST pole-placement design with integral action, anti-windup and pre-filter (thesis section 2.3).

Structure (thesis Fig. 2.6, negative feedback through S)::

    R(q^-1) u(t) = T(q^-1) r(t) - S(q^-1) y(t),    plant  A y = q^-k B u + d

* Characteristic equation ``A R + q^-k B S = Ao Am`` (2.19).  ``B = B+ B-`` (2.20): B+ (monic) holds
  the *stable, well-damped* zeros only, which are cancelled by making B+ a factor of R.  A zero is
  cancelled when its z-plane radius is <= ``cancel_radius`` and the damping of its continuous
  equivalent ``s = ln(z)/Ts`` is >= ``cancel_damping`` (zeros near z = -1 ring and are kept in B-).
* Integral action (2.38): R = B+ (1 - q^-1) R', so the equation solved is
  ``A (1 - q^-1) R' + q^-k B- S = Am Ao``.  Degrees: deg S = deg A_aug - 1 and
  deg R' = max(deg(q^-k B-) - 1, deg(Am Ao) - deg A_aug), the smallest square Sylvester system; this is
  the choice that gives the thesis's third-order R of eqs. 3.4 and 5.5.
* ``T = lambda Ao`` with ``lambda = Am(1) / B-(1)`` (2.23), so ``y/r = q^-k B- lambda / Am`` (2.22).
* Anti-windup (2.41-2.42): ``Ro = Ao - Ri`` where ``Ri`` is the full R (with integrator); the realisation
  ``Ao v = T r - S y + Ro sat(v)`` behaves as ``Ri v = T r - S y`` when not saturated.
* Pre-filter (2.45-2.46): ``F = lambda_f Am / Af`` with ``lambda_f = Af(1)/Am(1)`` in series with T.
* Vector margin (2.3.11): the minimum distance of the loop's Nyquist curve ``L = q^-k B S / (A R)`` to
  -1, i.e. ``min |1 + L(e^jwTs)|`` over 0 < w <= pi/Ts.

Am/Ao from a rise time and damping (2.3.9): the continuous ``wn^2 / (s^2 + 2 zeta wn s + wn^2)`` is
sampled with a zero-order hold; its ZOH poles are ``exp(p Ts)``, so Am is the monic polynomial with
those roots.  **Rise-time definition used by default: 10 %-90 % of the step response**, with wn found
by root-finding on the exact step response.  Thesis eq. 2.44, ``wn = atan(sqrt(1-zeta^2)/zeta) /
(tr sqrt(1-zeta^2))``, does not reproduce the thesis's own printed polynomials (3.2-3.3, 5.3-5.4): for
tr = 2 s, zeta = 0.99 it gives wn = 0.50 rad/s while (3.2) implies wn = 1.60 rad/s; it is offered as
``definition="eq2.44"`` for comparison and both are reported.  The printed polynomials themselves imply
wn*tr = 3.20 with zeta = 0.999 rather than 0.99 (cadence: a 10-90 % rise time of 2.10 s, not 2 s) and
wn*tr = 2.90 with zeta = 0.900 (VO2: 10-90 % rise times 199.1 s and 49.7 s for the stated 200 s and
50 s): consistent with 10-90 % only approximately for the cadence loop, to 0.5 % for VO2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from backend.domain.design import polynomials as qp
from backend.domain.runner.loop_guard import off_loop

__all__ = [
    "RiseTimeSpec",
    "RSTDesign",
    "normalized_rise_time",
    "natural_frequency",
    "second_order_polynomial",
    "implied_second_order",
    "factor_b",
    "vector_margin",
    "nyquist_data",
    "design_rst",
]

RiseTimeDefinition = Literal["10-90", "eq2.44"]


@dataclass(frozen=True)
class RiseTimeSpec:
    """A desired continuous second-order response: rise time (s) and damping factor."""

    rise_time_s: float
    damping: float

    def __post_init__(self) -> None:
        if not (self.rise_time_s > 0 and math.isfinite(self.rise_time_s)):
            raise ValueError("rise_time_s must be a positive number")
        if not (self.damping > 0 and math.isfinite(self.damping)):
            raise ValueError("damping must be a positive number")


def _step_second_order(t: float, zeta: float) -> float:
    """Unit-step response of 1/(s^2 + 2 zeta s + 1) (wn = 1) at time t."""
    if zeta < 1.0:
        wd = math.sqrt(1.0 - zeta * zeta)
        return 1.0 - math.exp(-zeta * t) * (math.cos(wd * t) + zeta / wd * math.sin(wd * t))
    if zeta == 1.0:
        return 1.0 - math.exp(-t) * (1.0 + t)
    r = math.sqrt(zeta * zeta - 1.0)
    p1, p2 = -zeta + r, -zeta - r
    return 1.0 + (p2 * math.exp(p1 * t) - p1 * math.exp(p2 * t)) / (p1 - p2)


def normalized_rise_time(damping: float, low: float = 0.1, high: float = 0.9) -> float:
    """``wn * t_r`` for the ``low``-``high`` rise time of a second-order step response (exact root-finding)."""
    if damping <= 0:
        raise ValueError("damping must be > 0")
    if damping < 1.0:
        t_max = math.pi / math.sqrt(1.0 - damping * damping)  # first peak: response monotone before it
    else:
        t_max = 60.0 * (damping + 1.0)
    t_lo = brentq(lambda t: _step_second_order(t, damping) - low, 0.0, t_max, xtol=1e-13)
    t_hi = brentq(lambda t: _step_second_order(t, damping) - high, 0.0, t_max, xtol=1e-13)
    return t_hi - t_lo


def natural_frequency(spec: RiseTimeSpec, definition: RiseTimeDefinition = "10-90") -> float:
    """wn (rad/s) for a rise time and damping: 10-90 % definition, or thesis eq. 2.44 (zeta < 1 only)."""
    if definition == "10-90":
        return normalized_rise_time(spec.damping) / spec.rise_time_s
    if definition == "eq2.44":
        z = spec.damping
        if z >= 1.0:
            raise ValueError("thesis eq. 2.44 needs damping < 1")
        w = math.sqrt(1.0 - z * z)
        return math.atan(w / z) / (spec.rise_time_s * w)
    raise ValueError(f"unknown rise-time definition {definition!r}")


def second_order_polynomial(
    spec: RiseTimeSpec, sample_time_s: float, definition: RiseTimeDefinition = "10-90"
) -> np.ndarray:
    """Denominator in q^-1 of the ZOH discretisation of ``wn^2/(s^2+2 zeta wn s+wn^2)`` (thesis 2.3.9)."""
    if not sample_time_s > 0:
        raise ValueError("sample_time_s must be > 0")
    wn = natural_frequency(spec, definition)
    z = spec.damping
    if z < 1.0:
        p = complex(-z * wn, wn * math.sqrt(1.0 - z * z))
        roots = [np.exp(p * sample_time_s), np.exp(p.conjugate() * sample_time_s)]
    else:
        r = wn * math.sqrt(z * z - 1.0)
        roots = [math.exp((-z * wn + r) * sample_time_s), math.exp((-z * wn - r) * sample_time_s)]
    return qp.from_roots_z(roots)


def implied_second_order(poly: qp.Poly, sample_time_s: float) -> dict[str, float]:
    """wn, zeta and the 10-90 % rise time implied by a 2nd-order q^-1 polynomial (inverse of the above)."""
    p = qp.trim(poly)
    if p.size != 3:
        raise ValueError("need a second-order polynomial")
    roots = qp.roots_z(p / p[0])
    s = np.log(roots.astype(complex)) / sample_time_s
    wn = float(np.sqrt(np.real(s[0] * s[1])))
    zeta = float(-np.real(s[0] + s[1]) / (2.0 * wn))
    return {"omega_n_rad_s": wn, "damping": zeta, "rise_time_10_90_s": normalized_rise_time(zeta) / wn}


def factor_b(
    B: qp.Poly, sample_time_s: float, cancel_radius: float = 0.9, cancel_damping: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """``B = B+ B-`` (thesis 2.3.4): B+ monic with the stable, well-damped zeros; B- the rest (and the gain)."""
    b = qp.trim(qp.as_poly(B))
    if np.allclose(b, 0.0):
        raise ValueError("B is identically zero: the plant has no input")
    # leading zeros of B are extra delay: keep them in B- (they are not zeros of the dynamics)
    lead = 0
    while b[lead] == 0.0:
        lead += 1
    core = b[lead:]
    zeros = qp.roots_z(core)
    keep_plus: list[complex] = []
    keep_minus: list[complex] = []
    for zz in zeros:
        r = abs(zz)
        if r < 1e-12:
            keep_minus.append(zz)
            continue
        s = np.log(complex(zz)) / sample_time_s
        damping = -s.real / abs(s) if abs(s) > 0 else 1.0
        if r <= cancel_radius and damping >= cancel_damping:
            keep_plus.append(zz)
        else:
            keep_minus.append(zz)
    # keep complex pairs together
    b_plus = qp.from_roots_z(_pairs(keep_plus))
    b_minus_monic = qp.from_roots_z(_pairs(keep_minus))
    b_minus = qp.delay(core[0] * b_minus_monic, lead)
    return b_plus, b_minus


def _pairs(roots: list[complex]) -> list[complex]:
    """Return roots with complex ones only when their conjugate is present (else move none: both kept)."""
    out: list[complex] = []
    pool = list(roots)
    while pool:
        r = pool.pop()
        if abs(np.imag(r)) < 1e-10:
            out.append(complex(np.real(r)))
            continue
        j = int(np.argmin([abs(x - np.conj(r)) for x in pool])) if pool else -1
        if j >= 0 and abs(pool[j] - np.conj(r)) < 1e-8 * max(1.0, abs(r)):
            out.extend([r, pool.pop(j)])
        # an unpaired complex root cannot occur for a real polynomial; ignore defensively
    return out


def _loop(A: np.ndarray, B: np.ndarray, k: int, R: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return qp.pmul(qp.delay(B, k), S), qp.pmul(A, R)


def _one_plus_loop_abs(
    A: np.ndarray, B: np.ndarray, k: int, R: np.ndarray, S: np.ndarray, w_ts: np.ndarray
) -> np.ndarray:
    num, den = _loop(A, B, k, R, S)
    z = np.exp(1j * w_ts)
    return np.abs(1.0 + qp.evaluate(num, z) / qp.evaluate(den, z))


@off_loop
def vector_margin(
    A: qp.Poly, B: qp.Poly, delay: int, R: qp.Poly, S: qp.Poly,
    sample_time_s: float = 1.0, n_grid: int = 20000,
) -> tuple[float, float]:
    """``(min |1 + L(e^jwTs)|, w at the minimum in rad/s)`` for ``L = q^-k B S/(A R)`` (thesis 2.3.11).

    Evaluated on a dense grid of normalised frequency (log-spaced near 0, linear to pi) then refined by
    bounded scalar minimisation around the grid minimum.
    """
    a, b, r, s = (qp.as_poly(p) for p in (A, B, R, S))
    grid = np.unique(np.concatenate([np.logspace(-6, np.log10(np.pi), n_grid // 2),
                                     np.linspace(1e-6, np.pi, n_grid // 2)]))
    vals = _one_plus_loop_abs(a, b, delay, r, s, grid)
    vals = np.where(np.isfinite(vals), vals, np.inf)
    i = int(np.argmin(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    best_w, best_v = grid[i], vals[i]
    if hi > lo:
        res = minimize_scalar(lambda w: float(_one_plus_loop_abs(a, b, delay, r, s, np.array([w]))[0]),
                              bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
        if res.fun < best_v:
            best_w, best_v = float(res.x), float(res.fun)
    return float(best_v), float(best_w / sample_time_s)


def nyquist_data(
    A: qp.Poly, B: qp.Poly, delay: int, R: qp.Poly, S: qp.Poly,
    sample_time_s: float, n_points: int = 400,
) -> dict[str, list[float]]:
    """Points of the loop's Nyquist curve ``L(e^jwTs)`` for 0 < w <= pi/Ts (log-spaced, JSON-ready)."""
    a, b, r, s = (qp.as_poly(p) for p in (A, B, R, S))
    w_ts = np.logspace(-3, np.log10(np.pi), n_points)
    num, den = _loop(a, b, delay, r, s)
    z = np.exp(1j * w_ts)
    L = np.asarray(qp.evaluate(num, z) / qp.evaluate(den, z))
    return {
        "omega_rad_s": (w_ts / sample_time_s).tolist(),
        "re": np.real(L).tolist(),
        "im": np.imag(L).tolist(),
    }


@dataclass(frozen=True)
class RSTDesign:
    """Result of :func:`design_rst`; polynomials in ascending powers of q^-1."""

    A: tuple[float, ...]
    B: tuple[float, ...]
    delay: int
    sample_time_s: float
    R: tuple[float, ...]          # full R = B+ (1 - q^-1)^integral R'  (the thesis's printed R)
    S: tuple[float, ...]
    T: tuple[float, ...]
    Am: tuple[float, ...]
    Ao: tuple[float, ...]
    Ro: tuple[float, ...]         # anti-windup polynomial Ao - R (2.41)
    B_plus: tuple[float, ...]
    B_minus: tuple[float, ...]
    lam: float
    integral: bool
    vector_margin: float
    vector_margin_omega_rad_s: float
    closed_loop_poles: tuple[complex, ...]
    nyquist: dict[str, list[float]]
    prefilter_num: tuple[float, ...] | None = None   # lambda_f Am   (2.45)
    prefilter_den: tuple[float, ...] | None = None   # Af
    rise_time_report: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "R": list(self.R),
            "S": list(self.S),
            "T": list(self.T),
            "Am": list(self.Am),
            "Ao": list(self.Ao),
            "Ro": list(self.Ro),
            "B_plus": list(self.B_plus),
            "B_minus": list(self.B_minus),
            "lambda": self.lam,
            "integral": self.integral,
            "delay": self.delay,
            "sample_time_s": self.sample_time_s,
            "vector_margin": self.vector_margin,
            "vector_margin_omega_rad_s": self.vector_margin_omega_rad_s,
            "closed_loop_poles": [{"re": float(p.real), "im": float(p.imag)} for p in self.closed_loop_poles],
            "nyquist": self.nyquist,
            "rise_time": self.rise_time_report,
        }
        if self.prefilter_num is not None:
            out["prefilter"] = {"num": list(self.prefilter_num), "den": list(self.prefilter_den or ())}
        return out


def _poly_or_spec(name: str, value: Any, sample_time_s: float, definition: RiseTimeDefinition,
                  report: dict[str, Any]) -> np.ndarray:
    if isinstance(value, RiseTimeSpec) or isinstance(value, Mapping):
        spec = value if isinstance(value, RiseTimeSpec) else RiseTimeSpec(
            float(_require(value, "rise_time_s", name)), float(_require(value, "damping", name)))
        poly = second_order_polynomial(spec, sample_time_s, definition)
        entry: dict[str, Any] = {
            "rise_time_s": spec.rise_time_s,
            "damping": spec.damping,
            "definition": definition,
            "omega_n_rad_s": natural_frequency(spec, definition),
            "poly": poly.tolist(),
        }
        other: RiseTimeDefinition = "eq2.44" if definition == "10-90" else "10-90"
        try:
            entry[f"poly_{other}"] = second_order_polynomial(spec, sample_time_s, other).tolist()
            entry[f"omega_n_rad_s_{other}"] = natural_frequency(spec, other)
        except ValueError as exc:  # eq. 2.44 undefined for damping >= 1
            entry[f"poly_{other}"] = None
            entry[f"note_{other}"] = str(exc)
        report[name] = entry
        return poly
    poly = qp.trim(qp.as_poly(value))
    if abs(poly[0] - 1.0) > 1e-9:
        raise ValueError(f"{name} must be monic (first coefficient 1), got {poly[0]}")
    if poly.size > 1 and np.any(np.abs(qp.roots_z(poly)) >= 1.0):
        raise ValueError(f"{name} has roots on or outside the unit circle: the requested closed loop is unstable")
    report[name] = {"given": True, "poly": poly.tolist()}
    return poly


def _require(d: Mapping[str, Any], key: str, name: str) -> Any:
    if key not in d:
        raise ValueError(f"{name} needs either a coefficient list or {{'rise_time_s', 'damping'}}")
    return d[key]


@off_loop
def design_rst(
    A: qp.Poly,
    B: qp.Poly,
    delay: int,
    Am: qp.Poly | RiseTimeSpec | Mapping[str, float],
    Ao: qp.Poly | RiseTimeSpec | Mapping[str, float],
    sample_time_s: float,
    integral: bool = True,
    *,
    cancel_zeros: bool = True,
    cancel_radius: float = 0.9,
    cancel_damping: float = 0.5,
    Af: qp.Poly | RiseTimeSpec | Mapping[str, float] | None = None,
    rise_time_definition: RiseTimeDefinition = "10-90",
) -> RSTDesign:
    """Pole-placement RST design (thesis 2.3.4-2.3.11); see the module docstring for every step.

    ``A`` (monic) and ``B`` are the plant polynomials in q^-1, ``delay`` = k >= 1 samples (as ARX
    ``(na, nb+1, k)``).  ``Am``/``Ao``/``Af`` are monic stable polynomials or rise-time specs.
    Raises ValueError for an invalid request (non-monic or unstable A_m/A_o, zero B, delay < 1, a
    common factor of A(1-q^-1) and q^-k B making the Diophantine equation singular).
    """
    if not (sample_time_s > 0 and math.isfinite(sample_time_s)):
        raise ValueError("sample_time_s must be a positive number")
    k = int(delay)
    if k != delay or k < 1:
        raise ValueError("delay must be an integer >= 1 sample (a sampled plant has at least one delay)")
    a = qp.trim(qp.as_poly(A))
    if abs(a[0] - 1.0) > 1e-9:
        raise ValueError("A must be monic (first coefficient 1)")
    report: dict[str, Any] = {"definition": rise_time_definition}
    am = _poly_or_spec("Am", Am, sample_time_s, rise_time_definition, report)
    ao = _poly_or_spec("Ao", Ao, sample_time_s, rise_time_definition, report)
    if cancel_zeros:
        b_plus, b_minus = factor_b(B, sample_time_s, cancel_radius, cancel_damping)
    else:
        b_plus, b_minus = np.array([1.0]), qp.trim(qp.as_poly(B))
    if np.allclose(b_minus, 0.0):
        raise ValueError("B is identically zero")
    a_aug = qp.pmul(a, [1.0, -1.0]) if integral else a
    bk = qp.delay(b_minus, k)
    p = qp.pmul(am, ao)
    deg_s = a_aug.size - 2
    deg_r = max(bk.size - 2, p.size - a_aug.size)
    r_prime, s = qp.solve_diophantine(a_aug, bk, p, deg_r, deg_s)
    R = qp.pmul(b_plus, [1.0, -1.0], r_prime) if integral else qp.pmul(b_plus, r_prime)
    S = s
    lam = qp.value_at_one(am) / qp.value_at_one(b_minus)
    T = lam * ao
    Ro = qp.psub(ao, R)
    # closed-loop poles = roots of A R + q^-k B S = B+ Am Ao
    char = qp.padd(qp.pmul(a, R), qp.pmul(qp.delay(qp.as_poly(B), k), S))
    cl_poles = tuple(complex(x) for x in qp.roots_z(char))
    vm, vm_w = vector_margin(a, qp.as_poly(B), k, R, S, sample_time_s)
    nyq = nyquist_data(a, qp.as_poly(B), k, R, S, sample_time_s)
    f_num = f_den = None
    if Af is not None:
        af = _poly_or_spec("Af", Af, sample_time_s, rise_time_definition, report)
        lam_f = qp.value_at_one(af) / qp.value_at_one(am)
        f_num, f_den = tuple(float(c) for c in lam_f * am), tuple(float(c) for c in af)
    return RSTDesign(
        A=tuple(float(c) for c in a),
        B=tuple(float(c) for c in qp.as_poly(B)),
        delay=k,
        sample_time_s=float(sample_time_s),
        R=tuple(float(c) for c in R),
        S=tuple(float(c) for c in S),
        T=tuple(float(c) for c in T),
        Am=tuple(float(c) for c in am),
        Ao=tuple(float(c) for c in ao),
        Ro=tuple(float(c) for c in Ro),
        B_plus=tuple(float(c) for c in b_plus),
        B_minus=tuple(float(c) for c in b_minus),
        lam=float(lam),
        integral=bool(integral),
        vector_margin=vm,
        vector_margin_omega_rad_s=vm_w,
        closed_loop_poles=cl_poles,
        nyquist=nyq,
        prefilter_num=f_num,
        prefilter_den=f_den,
        rise_time_report=report,
    )

"""H-infinity loop shaping (McFarlane-Glover) and the NDT phase-lead pre-compensator (NDT section IV-B/C).

**Sign convention (stated once, used everywhere in this module and in the runtime controllers):**
controllers are returned for *negative* feedback, ``u = K (r - y)`` i.e. ``u = -K y`` in the
regulator loop.  The stability margin is

    b(P, K) = || [K; I] (I + P K)^-1 [I, P] ||_inf^-1     (0 if the loop is not internally stable)

which is NDT eq. 7 with K replaced by -K: eq. 7 is written for positive feedback, ``(I - G0 K)^-1``.
Eq. 7 as printed also carries a trailing ``M~^-1`` inside ``[..][I G0]``; since ``[M~ N~]`` is
co-inner, ``||X M~^-1|| = ||X [I G0]||`` and the trailing factor is a typo, dropped here.  Under this
convention the paper's second-order controller ``K_inf = (3.746 s^2 + 171.8 s + 1131)/(s^2 + 84.06 s
+ 5588)`` gives b(W G0, K_inf) = 0.2506 (close to b_opt = 0.2579); read literally with eq. 7's positive
feedback it gives 0.035 and an unstable loop (closed-loop pole at s = +3.95), so the paper's K is a
negative-feedback controller.

Synthesis for the shaped plant ``Ps = W2 G W1 = (A, B, C, D)`` (Skogestad & Postlethwaite, Multivariable
Feedback Control, 2nd ed., eqs. 9.66-9.88; McFarlane & Glover 1992): with ``R = I + D D'``,
``S = I + D' D`` and ``Ar = A - B S^-1 D' C``, solve the two Riccati equations (scipy
``solve_continuous_are``)

    Ar' X + X Ar - X B S^-1 B' X + C' R^-1 C = 0,      Ar Z + Z Ar' - Z C' R^-1 C Z + B S^-1 B' = 0

then ``gamma_min = sqrt(1 + rho(X Z))`` and ``b_opt = 1/gamma_min``.  The central controller at
``gamma = factor * gamma_min`` (S&P eq. 9.86, positive feedback; negated here) is

    F = -S^-1 (D' C + B' X),  L = (1 - gamma^2) I + X Z
    K = [ A + B F + gamma^2 (L')^-1 Z C' (C + D F) | gamma^2 (L')^-1 Z C' ;  B' X | -D' ]

and it guarantees ``b(Ps, K) >= 1/gamma``.  Optional order reduction by balanced truncation
(``control.balred``, or of the controller's normalised coprime factors; the best by b is kept).  The
controller applied to the real plant G is ``W1 K W2`` (SISO: ``W K``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, TypeAlias

import control
import numpy as np
import scipy.linalg
from scipy.optimize import minimize_scalar

from backend.domain.design.transfer_functions import TF, from_control, parse_tf, to_control
from backend.domain.runner.loop_guard import off_loop

__all__ = [
    "NcfSynthesis",
    "LoopShapingDesign",
    "ncf_synthesis",
    "stability_margin_b",
    "closed_loop_stable",
    "reduce_controller",
    "design_loopshaping",
    "phase_lead",
    "phase_lead_for",
    "precompensator_for",
]

TFLike: TypeAlias = TF | Mapping[str, Any] | control.TransferFunction


@dataclass(frozen=True)
class NcfSynthesis:
    b_opt: float
    gamma_min: float
    gamma: float
    controller: control.StateSpace  # negative-feedback convention
    X: np.ndarray
    Z: np.ndarray


@off_loop
def ncf_synthesis(shaped_plant: TFLike | control.StateSpace, gamma_factor: float = 1.1) -> NcfSynthesis:
    """McFarlane-Glover normalised-coprime-factor synthesis (module docstring), SISO or MIMO state space."""
    if not gamma_factor >= 1.0:
        raise ValueError("gamma_factor must be >= 1 (gamma = factor * gamma_min)")
    if gamma_factor == 1.0:
        raise ValueError("gamma_factor = 1 is the optimal (singular) case; use a factor slightly above 1")
    sys = shaped_plant if isinstance(shaped_plant, control.StateSpace) else control.ss(to_control(shaped_plant))
    A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        raise ValueError("the shaped plant has no dynamics")
    Rm = np.eye(C.shape[0]) + D @ D.T
    Sm = np.eye(B.shape[1]) + D.T @ D
    Ar = A - B @ np.linalg.solve(Sm, D.T @ C)
    try:
        X = scipy.linalg.solve_continuous_are(Ar, B, C.T @ np.linalg.solve(Rm, C), Sm)
        Z = scipy.linalg.solve_continuous_are(Ar.T, C.T, B @ np.linalg.solve(Sm, B.T), Rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(
            f"Riccati equations have no stabilising solution (plant not stabilisable/detectable): {exc}"
        ) from exc
    rho = float(np.max(np.real(np.linalg.eigvals(X @ Z))))
    gamma_min = float(np.sqrt(1.0 + rho))
    gamma = gamma_factor * gamma_min
    F = -np.linalg.solve(Sm, D.T @ C + B.T @ X)
    L = (1.0 - gamma ** 2) * np.eye(n) + X @ Z
    LtinvZCt = np.linalg.solve(L.T, Z @ C.T)
    Ak = A + B @ F + gamma ** 2 * LtinvZCt @ (C + D @ F)
    Bk = gamma ** 2 * LtinvZCt
    Ck = B.T @ X
    Dk = -D.T
    k_pos = control.ss(Ak, Bk, Ck, Dk)
    return NcfSynthesis(1.0 / gamma_min, gamma_min, gamma, -k_pos, X, Z)


def closed_loop_stable(plant: TFLike, controller: TFLike, feedback: str = "negative") -> bool:
    """Internal stability of the SISO loop: roots of ``dP dK + nP nK`` (negative) / ``dP dK - nP nK``."""
    p, k = parse_tf(plant), parse_tf(controller)
    sign = 1.0 if feedback == "negative" else -1.0
    char = np.polyadd(np.polymul(p.den, k.den), sign * np.polymul(p.num, k.num))
    nz = np.flatnonzero(np.abs(char) > 1e-14 * np.max(np.abs(char)))
    char = char[nz[0]:]
    return bool(char.size == 1 or np.all(np.real(np.roots(char)) < 0))


def _b_integrand(p: TF, k: TF, w: np.ndarray, sign: float) -> np.ndarray:
    s = 1j * np.atleast_1d(w)
    pv = np.polyval(p.num, s) / np.polyval(p.den, s)
    kv = sign * np.polyval(k.num, s) / np.polyval(k.den, s)
    return np.abs(1.0 - pv * kv) / np.sqrt((1.0 + np.abs(kv) ** 2) * (1.0 + np.abs(pv) ** 2))


@off_loop
def stability_margin_b(plant: TFLike, controller: TFLike, feedback: str = "negative", n_grid: int = 4000) -> float:
    """``b(P, K)`` (NDT eq. 7; sign in the module docstring): ``inf_w |1 + P K| / sqrt((1+|P|^2)(1+|K|^2))``.

    For SISO loops the 2x2 matrix in eq. 7 has rank one, so its largest singular value is
    ``sqrt(1+|K|^2) sqrt(1+|P|^2) / |1 + P K|``.  ``feedback="positive"`` evaluates eq. 7 literally.
    Returns 0 for a loop that is not internally stable.
    """
    if feedback not in ("negative", "positive"):
        raise ValueError("feedback must be 'negative' or 'positive'")
    p, k = parse_tf(plant), parse_tf(controller)
    if not closed_loop_stable(p, k, feedback):
        return 0.0
    sign = -1.0 if feedback == "negative" else 1.0  # eq. 7 uses (1 - P K_eq7) with K_eq7 = -K for negative fb
    mags = [abs(r) for t in (p, k) for poly in (t.num, t.den) if len(poly) > 1 for r in np.roots(poly)]
    mags = [m for m in mags if m > 0] or [1.0]
    grid = np.logspace(np.log10(min(mags) / 1e3), np.log10(max(mags) * 1e3), n_grid)
    vals = _b_integrand(p, k, grid, sign)
    ends = _b_integrand(p, k, np.array([0.0, grid[-1] * 1e6]), sign)
    best = float(min(vals.min(), ends.min()))
    i = int(np.argmin(vals))
    if 0 < i < grid.size - 1:
        res = minimize_scalar(lambda lw: float(_b_integrand(p, k, np.exp(lw), sign)[0]),
                              bounds=(np.log(grid[i - 1]), np.log(grid[i + 1])), method="bounded",
                              options={"xatol": 1e-10})
        best = min(best, float(res.fun))
    return best


def _ncf_truncate(sys: control.StateSpace, order: int) -> control.StateSpace:
    """Balanced truncation of the normalised left coprime factors ``[N~ M~]`` of a controller.

    K = M~^-1 N~ with ``[N~ M~] = (A + H C, [B + H D, H], R^-1/2 C, R^-1/2 [D, I])``,
    ``H = -(B D' + Z C') R^-1`` (Z from the filter Riccati equation); the factors are stable even
    when K is not, so this also reduces unstable controllers (McFarlane & Glover's suggestion).
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (sys.A, sys.B, sys.C, sys.D))
    Rm = np.eye(C.shape[0]) + D @ D.T
    Sm = np.eye(B.shape[1]) + D.T @ D
    Ar = A - B @ np.linalg.solve(Sm, D.T @ C)
    Z = scipy.linalg.solve_continuous_are(Ar.T, C.T, B @ np.linalg.solve(Sm, B.T), Rm)
    H = -(B @ D.T + Z @ C.T) @ np.linalg.inv(Rm)
    r_inv_half = np.real(np.linalg.inv(scipy.linalg.sqrtm(Rm)))
    nm = control.ss(A + H @ C, np.hstack([B + H @ D, H]), r_inv_half @ C,
                    r_inv_half @ np.hstack([D, np.eye(C.shape[0])]))
    red = control.balred(nm, order, method="truncate")
    m = B.shape[1]
    Bn, Bm = red.B[:, :m], red.B[:, m:]
    Dn, Dm = red.D[:, :m], red.D[:, m:]
    dmi = np.linalg.inv(Dm)
    return control.ss(red.A - Bm @ dmi @ red.C, Bn - Bm @ dmi @ Dn, dmi @ red.C, dmi @ Dn)


@off_loop
def reduce_controller(
    controller: control.StateSpace | TFLike,
    order: int,
    method: str = "best",
    shaped_plant: TFLike | None = None,
) -> control.StateSpace:
    """Reduce a controller to ``order`` states.

    ``method``: ``"truncate"`` / ``"matchdc"`` (``control.balred`` balanced truncation / residualisation,
    stable controllers only), ``"ncf"`` (balanced truncation of its normalised coprime factors), or
    ``"best"``: try all three and keep the one with the largest ``b(shaped_plant, K_r)``.
    """
    sys = controller if isinstance(controller, control.StateSpace) else control.ss(to_control(controller))
    if order < 1:
        raise ValueError("order must be >= 1")
    if order >= sys.nstates:
        return sys
    stable = bool(np.all(np.real(np.linalg.eigvals(sys.A)) < 0))
    if method in ("truncate", "matchdc"):
        if not stable:
            raise ValueError("balanced truncation needs a stable controller; use method='ncf'")
        return control.balred(sys, order, method=method)
    if method == "ncf":
        return _ncf_truncate(sys, order)
    if method != "best":
        raise ValueError(f"unknown reduction method {method!r}")
    if shaped_plant is None:
        raise ValueError("method='best' needs the shaped plant to compare margins")
    candidates = [_ncf_truncate(sys, order)]
    if stable:
        candidates += [control.balred(sys, order, method="truncate"), control.balred(sys, order, method="matchdc")]
    scored = [(stability_margin_b(shaped_plant, from_control(control.tf(c))), i) for i, c in enumerate(candidates)]
    return candidates[max(scored)[1]]


@dataclass(frozen=True)
class LoopShapingDesign:
    b_opt: float
    b_achieved: float           # b(W G, K) of the (possibly reduced) controller, negative feedback
    gamma: float
    controller: TF              # K for the shaped plant W G
    final_controller: TF        # W K, applied to the plant G
    shaped_plant: TF
    order: int
    feedback: str = "negative"

    def to_dict(self) -> dict[str, Any]:
        return {
            "b_opt": self.b_opt,
            "b_achieved": self.b_achieved,
            "gamma": self.gamma,
            "controller": self.controller.to_dict(),
            "final_controller": self.final_controller.to_dict(),
            "shaped_plant": self.shaped_plant.to_dict(),
            "order": self.order,
            "feedback": self.feedback,
        }


@off_loop
def design_loopshaping(
    plant: TFLike, weight: TFLike, gamma_factor: float = 1.1, order: int | None = None
) -> LoopShapingDesign:
    """Shaped plant ``W G`` -> NCF synthesis -> optional reduction -> ``(b_opt, b_achieved, K, W K)``.

    Matches the ``/design/loopshaping`` shapes of API_CONTRACT.md (``plant``, ``weight``,
    ``gamma_factor``, ``order``).  ValueError for an improper plant/weight or failed synthesis.
    """
    g = parse_tf(plant, name="plant")
    w = parse_tf(weight, name="weight")
    shaped = to_control(g) * to_control(w)
    syn = ncf_synthesis(control.ss(shaped), gamma_factor)
    k_ss = syn.controller
    if order is not None:
        k_ss = reduce_controller(k_ss, int(order), "best", from_control(shaped))
    k_tf = from_control(control.tf(k_ss))
    shaped_tf = from_control(shaped)
    b = stability_margin_b(shaped_tf, k_tf, "negative")
    final = from_control(control.minreal(to_control(w) * to_control(k_tf), verbose=False))
    return LoopShapingDesign(syn.b_opt, b, syn.gamma, k_tf, final, shaped_tf, int(k_ss.nstates))


def phase_lead(gain: float, zero_rad_s: float, pole_rad_s: float) -> TF:
    """``C(s) = gain (s/z + 1)/(s/p + 1)`` (NDT section IV-C: ``C_pre = 0.737 (s/6.5+1)/(s/40+1)``)."""
    if not (zero_rad_s > 0 and pole_rad_s > 0):
        raise ValueError("zero and pole must be positive frequencies (rad/s)")
    return parse_tf({"num": [gain / zero_rad_s, gain], "den": [1.0 / pole_rad_s, 1.0]})


def phase_lead_for(max_phase_deg: float, center_rad_s: float, gain: float = 1.0) -> TF:
    """Lead network with its maximum phase ``max_phase_deg`` at ``center_rad_s``.

    ``alpha = (1 + sin phi)/(1 - sin phi)``, zero ``w/sqrt(alpha)``, pole ``w sqrt(alpha)``.  The NDT
    pre-compensator (zero 6.5, pole 40 rad/s) is the case phi = 46.1 deg at w = 16.1 rad/s.
    """
    if not 0 < max_phase_deg < 90:
        raise ValueError("max_phase_deg must be in (0, 90)")
    s = np.sin(np.deg2rad(max_phase_deg))
    alpha = (1 + s) / (1 - s)
    return phase_lead(gain, center_rad_s / np.sqrt(alpha), center_rad_s * np.sqrt(alpha))


def precompensator_for(
    plant: TFLike,
    controller: TFLike,
    frequency_rad_s: float,
    pole_zero_ratio: float | None = None,
) -> TF:
    """Phase-lead ``C_pre`` making the reference response exactly 1 at ``frequency_rad_s`` (NDT IV-C).

    With ``T = P K/(1 + P K)`` (negative feedback), solve ``C_pre(j w0) T(j w0) = 1``: the lead supplies
    the phase lag of T at w0 and the gain fixes the magnitude.  With ``pole_zero_ratio`` None the lead's
    maximum phase is put at w0; otherwise the ratio is fixed and the zero is found on the branch above
    ``w0/sqrt(ratio)`` (lead centred above w0), which is how the paper's ``0.737 (s/6.5+1)/(s/40+1)``
    comes out for its G0, W, K_inf at 1 Hz (tested).
    """
    from scipy.optimize import brentq as _brentq

    p, k = parse_tf(plant), parse_tf(controller)
    w0 = float(frequency_rad_s)
    if not w0 > 0:
        raise ValueError("frequency_rad_s must be > 0")
    s = 1j * w0
    loop = complex(p(s) * k(s))
    t = loop / (1 + loop)
    lag = -np.angle(t)
    if not 0 < lag < np.deg2rad(85):
        raise ValueError(f"T has phase {np.degrees(-lag):.1f} deg at w0: a single lead cannot make it zero")
    if pole_zero_ratio is None:
        sn = np.sin(lag)
        ratio = (1 + sn) / (1 - sn)
        z = w0 / np.sqrt(ratio)
    else:
        ratio = float(pole_zero_ratio)
        if not ratio > 1:
            raise ValueError("pole_zero_ratio must be > 1 for a lead")
        phase = lambda zz: np.arctan(w0 / zz) - np.arctan(w0 / (ratio * zz)) - lag  # noqa: E731
        z_peak = w0 / np.sqrt(ratio)
        if phase(z_peak) < 0:
            raise ValueError("this pole/zero ratio cannot supply the needed phase lead")
        z = _brentq(phase, z_peak, z_peak * 1e6)
    lead = phase_lead(1.0, z, ratio * z)
    gain = 1.0 / abs(complex(lead(s)) * t)
    return phase_lead(gain, z, ratio * z)

"""Runtime RST controller with integral action, anti-windup and optional pre-filter (thesis 2.3.7-2.3.10).

Control law (Fig. 2.6): ``R u = T r - S y``.  With anti-windup (thesis Fig. 2.10, eqs. 2.41-2.42) the
R block (which contains the integrator ``1 - q^-1``) is realised as::

    Ao(q^-1) v(t) = T r(t) - S y(t) + Ro(q^-1) u(t),   Ro = Ao - R,   u(t) = sat(v(t))

i.e. ``v(t) = sum T_i r(t-i) - sum S_i y(t-i) + sum_{i>=1} Ro_i u(t-i) - sum_{i>=1} Ao_i v(t-i)``
(Ro_0 = 0 because R and Ao are both monic).  Without saturation this is exactly ``R v = T r - S y``
(2.42); in saturation v follows a filter in Ao and Ro, neither of which integrates, so v settles instead
of winding up.  ``anti_windup=False`` gives the naive ``R v = T r - S y, u = sat(v)`` (for comparison).

Optional pre-filter ``F = lambda_f Am / Af`` (2.45) on the reference, before T.

Bumpless enable: on the first step after ``enable(u0)`` the past r and y (and pre-filtered r) are set to
the current measurement and the past u, v to u0; then the first output is ``u0 + T_0 (r - y)``
(exactly u0 when r = y, because ``T(1) = S(1)`` and ``R(1) = 0`` with integral action).
A newly built or ``reset()`` controller starts from the zero state (all histories 0), like a filter at
rest, so it matches ``scipy.signal.lfilter`` with zero initial conditions.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from backend.domain.control.base import ControllerBase, clamp

__all__ = ["RSTController"]


def _floats(name: str, p: Sequence[float]) -> list[float]:
    out = [float(c) for c in p]
    if not out or not all(math.isfinite(c) for c in out):
        raise ValueError(f"{name} must be a non-empty list of finite coefficients")
    return out


class RSTController(ControllerBase):
    """``R u = T r - S y`` step by step; polynomials in ascending powers of q^-1 (R, Ao monic)."""

    def __init__(
        self,
        R: Sequence[float],
        S: Sequence[float],
        T: Sequence[float],
        sample_time_s: float,
        *,
        Ao: Sequence[float] | None = None,
        anti_windup: bool = True,
        output_low: float = -math.inf,
        output_high: float = math.inf,
        prefilter_num: Sequence[float] | None = None,
        prefilter_den: Sequence[float] | None = None,
    ) -> None:
        super().__init__(sample_time_s, output_low, output_high)
        self.R = _floats("R", R)
        self.S = _floats("S", S)
        self.T = _floats("T", T)
        if abs(self.R[0] - 1.0) > 1e-12:
            raise ValueError("R must be monic (R[0] = 1)")
        self.anti_windup = bool(anti_windup)
        if self.anti_windup:
            if Ao is None:
                raise ValueError("anti-windup (thesis 2.41) needs the observer polynomial Ao")
            self.Ao: list[float] | None = _floats("Ao", Ao)
            if abs(self.Ao[0] - 1.0) > 1e-12:
                raise ValueError("Ao must be monic")
            n = max(len(self.Ao), len(self.R))
            ao = self.Ao + [0.0] * (n - len(self.Ao))
            r = self.R + [0.0] * (n - len(self.R))
            self.Ro = [a - b for a, b in zip(ao, r)]  # Ro[0] == 0
            self._den = ao  # filter 1/Ao acting on v
        else:
            self.Ao = list(Ao) if Ao is not None else None
            self.Ro = [0.0]
            self._den = self.R
        self._fnum = _floats("prefilter_num", prefilter_num) if prefilter_num is not None else None
        self._fden = _floats("prefilter_den", prefilter_den) if prefilter_den is not None else None
        if (self._fnum is None) != (self._fden is None):
            raise ValueError("give both prefilter_num and prefilter_den, or neither")
        if self._fden is not None and self._fden[0] == 0.0:
            raise ValueError("prefilter_den[0] must be non-zero")
        nt, ns = len(self.T), len(self.S)
        nd = len(self._den)
        nro = len(self.Ro)
        self._r = [0.0] * nt         # r_f(t), r_f(t-1), ... (pre-filtered reference)
        self._y = [0.0] * ns
        self._v = [0.0] * nd         # v(t), v(t-1), ...
        self._u = [0.0] * max(nro, 1)  # u(t), u(t-1), ...
        nf = len(self._fnum) if self._fnum else 0
        nfd = len(self._fden) if self._fden else 0
        self._fr = [0.0] * nf        # raw r history
        self._fo = [0.0] * nfd       # prefilter output history
        self._terms: dict[str, float] = {}
        self._pending_init = None    # zero state (a filter at rest) until enable() asks for bumpless start

    @classmethod
    def from_design(cls, design: Any, *, output_low: float = -math.inf, output_high: float = math.inf,
                    anti_windup: bool = True, use_prefilter: bool = False) -> "RSTController":
        """Build from :class:`backend.domain.design.rst_design.RSTDesign`."""
        return cls(
            design.R, design.S, design.T, design.sample_time_s, Ao=design.Ao, anti_windup=anti_windup,
            output_low=output_low, output_high=output_high,
            prefilter_num=design.prefilter_num if use_prefilter else None,
            prefilter_den=design.prefilter_den if use_prefilter else None,
        )

    def reset(self) -> None:
        for buf in (self._r, self._y, self._v, self._u, self._fr, self._fo):
            for i in range(len(buf)):
                buf[i] = 0.0
        self._terms = {}
        self._pending_init = None

    def _initialise(self, u0: float, y: float) -> None:
        for buf in (self._r, self._y, self._fr, self._fo):
            for i in range(len(buf)):
                buf[i] = y
        for buf in (self._v, self._u):
            for i in range(len(buf)):
                buf[i] = u0

    def _prefilter(self, r: float) -> float:
        fnum, fden, fr, fo = self._fnum, self._fden, self._fr, self._fo
        assert fnum is not None and fden is not None
        for i in range(len(fr) - 1, 0, -1):
            fr[i] = fr[i - 1]
        fr[0] = r
        acc = 0.0
        for i in range(len(fnum)):
            acc += fnum[i] * fr[i]
        for i in range(len(fo) - 1, 0, -1):
            fo[i] = fo[i - 1]
        for i in range(1, len(fden)):
            acc -= fden[i] * fo[i]
        out = acc / fden[0]
        fo[0] = out
        return out

    def step(self, reference: float, measurement: float) -> float:
        if not self._enabled:
            return self._held()
        if self._pending_init is not None:
            self._initialise(self._pending_init, float(measurement))
            self._pending_init = None
        r = self._prefilter(float(reference)) if self._fnum is not None else float(reference)
        rb, yb, vb, ub = self._r, self._y, self._v, self._u
        for i in range(len(rb) - 1, 0, -1):
            rb[i] = rb[i - 1]
        rb[0] = r
        for i in range(len(yb) - 1, 0, -1):
            yb[i] = yb[i - 1]
        yb[0] = float(measurement)
        tr = 0.0
        T = self.T
        for i in range(len(T)):
            tr += T[i] * rb[i]
        sy = 0.0
        S = self.S
        for i in range(len(S)):
            sy += S[i] * yb[i]
        # shift past v and u (index 0 becomes the new sample)
        for i in range(len(vb) - 1, 0, -1):
            vb[i] = vb[i - 1]
        for i in range(len(ub) - 1, 0, -1):
            ub[i] = ub[i - 1]
        acc = tr - sy
        den = self._den
        for i in range(1, len(den)):
            acc -= den[i] * vb[i]
        if self.anti_windup:
            Ro = self.Ro
            for i in range(1, len(Ro)):
                acc += Ro[i] * ub[i]
        v = acc  # den[0] == 1 (monic)
        u = clamp(v, self._low, self._high)
        vb[0] = v
        ub[0] = u
        self._last_u = u
        self._terms = {"tr": tr, "sy": sy, "v": v, "u": u, "saturated": 1.0 if u != v else 0.0}
        return u

    def terms(self) -> dict[str, float]:
        return dict(self._terms)

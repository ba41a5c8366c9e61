"""Discrete state-space runtime controller (H-infinity loop-shaping controller, pre-compensator).

Offline, a continuous controller ``K(s)`` (negative-feedback convention of
``backend.domain.design.loopshaping``) is discretised with Tustin's method, prewarped at a stated
frequency (default: the loop's crossover or any frequency the caller names; ``control.c2d(...,
'tustin', prewarp_frequency=w)``), giving ``x[k+1] = A x + B e``, ``u = C x + D e`` with
``e = r - y``.  Online the step is plain Python on lists.

Anti-windup, stated:

* ``"hanus"`` (conditioning technique, Hanus et al. 1987) when ``D != 0`` and ``A - B D^-1 C`` is
  stable: the state is driven by the command actually applied,
  ``x[k+1] = (A - B D^-1 C) x + B D^-1 u_sat``; without saturation ``u_sat = C x + D e`` and this is
  exactly ``x[k+1] = A x + B e``; in saturation the state is what the controller would have if it had
  produced ``u_sat``.
* ``"clamp"`` otherwise (or on request): conditional integration (Astrom & Hagglund 2006, "Advanced PID
  Control", sec. 3.5: integration stops while the controller saturates *and* the error would drive it further
  in).  While the output is saturated the state is frozen (``x[k+1] = x[k]``) unless the update moves the
  unsaturated output back towards the limits (``C x[k+1] + D e`` below ``C x[k] + D e`` at the upper limit,
  above it at the lower one), which is then taken.  Freezing in every saturated step can latch: a state left
  past the limit by the last unsaturated step stays there while ``|D e|`` is too small to undo it (``D``
  shrinks with the sample time under Tustin).
* ``"none"``: no anti-windup (for comparison).

A reference pre-compensator ``C_pre`` (NDT section IV-C) is a :class:`DiscreteFilter` applied to r.
Bumpless enable solves for a state giving ``C x + D e = u0`` (least-norm, starting from the
steady state for a constant error when that exists).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Literal, Sequence

import numpy as np

from backend.domain.control.base import ControllerBase

__all__ = ["DiscreteFilter", "StateSpaceController", "discretise"]


def discretise(sys_c: Any, sample_time_s: float, prewarp_rad_s: float | None = None) -> Any:
    """Tustin discretisation with optional prewarp (python-control ``c2d``), returns a discrete ``ss``."""
    import control

    from backend.domain.design.transfer_functions import TF, to_control

    if isinstance(sys_c, (dict, TF)):
        sys_c = to_control(sys_c)
    if prewarp_rad_s is not None and not 0 < prewarp_rad_s < math.pi / sample_time_s:
        raise ValueError("the prewarp frequency must be between 0 and the Nyquist frequency")
    sys_d = control.c2d(control.ss(sys_c), sample_time_s, "tustin", prewarp_frequency=prewarp_rad_s)
    return sys_d


def _mat(m: Any) -> list[list[float]]:
    a = np.atleast_2d(np.asarray(m, dtype=float))
    return [[float(v) for v in row] for row in a]


def _state_update(A: list[list[float]], x: list[float], b: list[float], w: float) -> list[float]:
    """``A x + b w`` in plain Python (small systems: cheaper than numpy per step, see ARCHITECTURE.md); each row
    summed as ``b_i w + a_i0 x_0 + a_i1 x_1 + ...``, left to right."""
    out = []
    for row, bi in zip(A, b):
        acc = bi * w
        for a, xj in zip(row, x):
            acc += a * xj
        out.append(acc)
    return out


#: largest state dimension whose update and output are written out (:func:`_affine`); larger ones loop
UNROLL_MAX_N = 16
#: the attributes holding written-out functions (made again after unpickling: functions made by exec do not pickle)
_COMPILED = frozenset({"_output", "_update", "_update_hanus"})


def _affine(A: list[list[float]], b: list[float], c: list[float] | None = None
            ) -> Callable[[list[float], float], Any]:
    """``(x, w) -> A x + b w`` (``c`` given: ``(x, w) -> b[0] w + c . x``, a scalar) as a function with this
    ``A``, ``b`` and ``c`` written out in its code, each sum in :func:`_state_update`'s order (``b_i w + a_i0 x_0 +
    a_i1 x_1 + ...``, Python adds left to right): the same floating-point operations on the same values, the same
    bits, without a loop per element (a control tick runs it twice per controller).  The constants are the
    function's default arguments (the float objects themselves: nothing is printed and parsed)."""
    n = len(c) if c is not None else len(b)
    consts: dict[str, float] = {}

    def const(name: str, value: float) -> str:
        consts[name] = value
        return name

    xs = [f"x{j}" for j in range(n)]
    if c is not None:
        body = " + ".join([f"{const('d', b[0])} * w"] + [f"{const(f'c{j}', c[j])} * {xs[j]}" for j in range(n)])
    else:
        rows = [" + ".join([f"{const(f'b{i}', b[i])} * w"]
                           + [f"{const(f'a{i}_{j}', A[i][j])} * {xs[j]}" for j in range(n)]) for i in range(n)]
        body = "[" + ", ".join(rows) + "]"
    unpack = f"    {', '.join(xs)}, = x\n" if n else ""
    src = (f"def affine(x, w, {', '.join(f'{k}={k}' for k in consts)}):\n" if consts else "def affine(x, w):\n") + \
        unpack + f"    return {body}\n"
    ns: dict[str, Any] = dict(consts)
    exec(compile(src, f"<statespace affine n={n}>", "exec"), ns)  # our own source; the constants are not in it
    fn: Callable[[list[float], float], Any] = ns["affine"]
    return fn


def _update_fn(A: list[list[float]], b: list[float]) -> Callable[[list[float], float], list[float]]:
    """``(x, w) -> A x + b w``: :func:`_affine` for a square ``A`` of up to UNROLL_MAX_N states, else the loop."""
    n = len(b)
    if n <= UNROLL_MAX_N and len(A) == n and all(len(row) == n for row in A):
        return _affine(A, b)
    return lambda x, w: _state_update(A, x, b, w)


def _output_fn(c: list[float], d: float) -> Callable[[list[float], float], float]:
    """``(x, w) -> d w + c . x`` (summed in that order, as the steps' loops do)."""
    if len(c) <= UNROLL_MAX_N:
        return _affine([], [d], c)

    def out(x: list[float], w: float) -> float:
        z = d * w
        for ci, xi in zip(c, x):
            z += ci * xi
        return z
    return out


class DiscreteFilter:
    """A SISO discrete state-space filter ``x+ = A x + B w``, ``z = C x + D w`` (plain Python)."""

    def __init__(self, A: Sequence[Sequence[float]], B: Sequence[Sequence[float]],
                 C: Sequence[Sequence[float]], D: Sequence[Sequence[float]]) -> None:
        self.A, self.B, self.C, self.D = _mat(A), _mat(B), _mat(C), _mat(D)
        self.n = len(self.A) if self.A and self.A[0] else 0
        self._b = [row[0] for row in self.B] if self.n else []
        self._c = self.C[0] if self.n else []
        self._d = self.D[0][0]
        self.x = [0.0] * self.n
        self._compile()

    def _compile(self) -> None:
        self._output = _output_fn(self._c, self._d)
        self._update = _update_fn(self.A, self._b)

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (a design made in the session's design process comes back pickled): the written-out
        functions are left out and made again by :meth:`__setstate__`."""
        return {k: v for k, v in self.__dict__.items() if k not in _COMPILED}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._compile()

    @classmethod
    def from_continuous(cls, sys_c: Any, sample_time_s: float, prewarp_rad_s: float | None = None) -> "DiscreteFilter":
        d = discretise(sys_c, sample_time_s, prewarp_rad_s)
        return cls(d.A, d.B, d.C, d.D)

    def reset(self, w_steady: float = 0.0) -> None:
        """State for a constant input ``w_steady`` held forever (zero state for 0)."""
        if self.n == 0:
            return
        if w_steady == 0.0:
            self.x = [0.0] * self.n
            return
        a = np.asarray(self.A)
        b = np.asarray(self.B)
        xs = np.linalg.solve(np.eye(self.n) - a, b[:, 0] * w_steady)
        self.x = [float(v) for v in xs]

    def step(self, w: float) -> float:
        x = self.x
        z = self._output(x, w)  # d w + c . x
        self.x = self._update(x, w)  # A x + b w
        return z


class StateSpaceController(ControllerBase):
    """``u = K(q)(r_f - y)`` with K a discrete state-space system; see the module docstring."""

    def __init__(
        self,
        A: Sequence[Sequence[float]],
        B: Sequence[Sequence[float]],
        C: Sequence[Sequence[float]],
        D: Sequence[Sequence[float]],
        sample_time_s: float,
        *,
        output_low: float = -math.inf,
        output_high: float = math.inf,
        anti_windup: Literal["auto", "hanus", "clamp", "none"] = "auto",
        reference_filter: DiscreteFilter | None = None,
    ) -> None:
        super().__init__(sample_time_s, output_low, output_high)
        self.A, self.B, self.C, self.D = _mat(A), _mat(B), _mat(C), _mat(D)
        self.n = len(self.A) if self.A and self.A[0] else 0
        if len(self.D) != 1 or len(self.D[0]) != 1:
            raise ValueError("only SISO controllers are supported")
        self._b = [row[0] for row in self.B] if self.n else []
        self._c = self.C[0] if self.n else []
        self._d = self.D[0][0]
        self.reference_filter = reference_filter
        mode = anti_windup
        a = np.asarray(self.A, dtype=float).reshape(self.n, self.n)
        self._ah: list[list[float]] = []
        self._bh: list[float] = []
        if mode in ("auto", "hanus"):
            ok = False
            if self.n and abs(self._d) > 1e-12:
                ah = a - np.outer(np.asarray(self._b), np.asarray(self._c)) / self._d
                ok = bool(np.all(np.abs(np.linalg.eigvals(ah)) < 1.0 - 1e-9))
                if ok:
                    self._ah = [[float(v) for v in row] for row in ah]
                    self._bh = [bi / self._d for bi in self._b]
                    mode = "hanus"
            if not ok:
                if mode == "hanus":
                    raise ValueError("Hanus anti-windup needs D != 0 and a stable A - B D^-1 C; use 'clamp'")
                mode = "clamp"
        elif mode not in ("clamp", "none"):
            raise ValueError(f"unknown anti_windup mode {anti_windup!r}")
        self.anti_windup = mode
        self.x = [0.0] * self.n
        self._compile()
        #: the newest step's (r_filtered, e, v, u, saturated): a tuple per step, the dict only when asked
        self._terms: tuple[float, float, float, float, float] | None = None
        self._pending_init = None

    def _compile(self) -> None:
        self._output = _output_fn(self._c, self._d)  # d e + c . x
        self._update = _update_fn(self.A, self._b)  # A x + b e
        self._update_hanus = _update_fn(self._ah, self._bh) if self.anti_windup == "hanus" else self._update

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (see :meth:`DiscreteFilter.__getstate__`)."""
        return {k: v for k, v in self.__dict__.items() if k not in _COMPILED}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._compile()

    @classmethod
    def from_continuous(
        cls,
        controller: Any,
        sample_time_s: float,
        *,
        prewarp_rad_s: float | None = None,
        reference_filter: Any | None = None,
        **kwargs: Any,
    ) -> "StateSpaceController":
        """Tustin/prewarp discretisation of a continuous controller (tf dict, TF or python-control)."""
        d = discretise(controller, sample_time_s, prewarp_rad_s)
        rf = None
        if reference_filter is not None:
            rf = reference_filter if isinstance(reference_filter, DiscreteFilter) else \
                DiscreteFilter.from_continuous(reference_filter, sample_time_s, prewarp_rad_s)
        return cls(d.A, d.B, d.C, d.D, sample_time_s, reference_filter=rf, **kwargs)

    def reset(self) -> None:
        self.x = [0.0] * self.n
        if self.reference_filter is not None:
            self.reference_filter.reset()
        self._terms = None
        self._pending_init = None

    def _initialise(self, u0: float, e: float) -> None:
        n = self.n
        if n == 0:
            return
        a = np.asarray(self.A)
        b = np.asarray(self.B)[:, 0]
        c = np.asarray(self._c)
        x = np.zeros(n)
        try:  # steady state for a constant error e_bar with output u0, if the DC gain is usable
            xs_unit = np.linalg.solve(np.eye(n) - a, b)
            g1 = float(c @ xs_unit + self._d)
            if abs(g1) > 1e-9 and math.isfinite(g1):
                x = xs_unit * (u0 / g1)
        except np.linalg.LinAlgError:
            pass
        resid = u0 - float(c @ x) - self._d * e
        cc = float(c @ c)
        if cc > 0:
            x = x + c * (resid / cc)
        self.x = [float(v) for v in x]

    def step(self, reference: float, measurement: float) -> float:
        if not self._enabled:
            return self._held()
        r = float(reference)
        init = self._pending_init
        rfilt = self.reference_filter
        if init is not None and rfilt is not None:
            rfilt.reset(r)  # as if r had been applied forever
        rf = rfilt.step(r) if rfilt is not None else r
        e = rf - float(measurement)
        if init is not None:
            self._initialise(init, e)
            self._pending_init = None
        x = self.x
        v = self._output(x, e)
        u = v  # clamp(v, low, high) written out
        if v > self._high:
            u = self._high
        elif v < self._low:
            u = self._low
        sat = u != v
        if self.n:
            if self.anti_windup == "hanus":
                self.x = self._update_hanus(x, u)  # (A - B D^-1 C) x + B D^-1 u
            elif self.anti_windup == "clamp" and sat:
                # conditional integration: frozen only while the update would drive the output further past the
                # limit; an update that brings it back is taken (a state frozen past the limit otherwise stays
                # there for as long as D e cannot undo it: the force loop latched at +cap with the rope 8 lb
                # above its reference at 500 Hz, where Tustin's D is half the 250 Hz one)
                nx = self._update(x, e)
                nv = self._output(nx, e)
                back = (nv < v) if u == self._high else (nv > v)
                if back:
                    self.x = nx
            else:
                self.x = self._update(x, e)
        self._last_u = u
        self._terms = (rf, e, v, u, 1.0 if sat else 0.0)
        return u

    def terms(self) -> dict[str, float]:
        t = self._terms
        if t is None:
            return {}
        return {"r_filtered": t[0], "e": t[1], "v": t[2], "u": t[3], "saturated": t[4]}

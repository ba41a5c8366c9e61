"""Runtime fractional-order controllers: PI^lambda and I^alpha(PD) (SCKAFO paper eqs. 7-8).

Both are realised as a fractional *derivative* of order ``beta = 1 - lambda`` (resp. ``1 - alpha``)
followed by an ordinary integrator, because ``s^-lambda = s^-1 s^(1-lambda)``:

    PI^lambda:   C = Kp + Ki s^-lambda          ->  x = D^beta e,  I = int x,  u = Kp e + Ki I
    I^alpha(PD): C = s^-alpha (Kp + Kd s)       ->  x = D^beta e,  I = int x,  u = Kd x + Kp I

Splitting the integrator off keeps true integral action (infinite DC gain, zero steady-state error to a
step) even though every finite approximation of ``s^beta`` is flat below its band, and gives one place
for anti-windup: the integral is not updated while the output is saturated and the update would push
it further into the limit (conditional integration).

``D^beta`` is either

* ``method="oustaloup"``: Oustaloup's recursive filter on ``[w_b, w_h]`` (order n, see
  ``backend.domain.design.fractional``), each pole-zero pair discretised with Tustin (prewarped at
  ``prewarp_rad_s`` when given) and run as a cascade of biquads (direct form II transposed); with
  ``analog_band=True`` the band is the analog prototype's and may reach past Nyquist (Tustin maps all of
  it below Nyquist): at 1 kHz a band of (0.01, 3e4) rad/s keeps the digital controller within 0.4 dB and
  0.5 deg of its ideal fractional response from 1 to 1000 rad/s, where a band ending below Nyquist
  (3000 rad/s) leaves a phase error growing to 8 deg at 1000 rad/s
  (``tests/unit/control/test_sckafo_frequency_response.py``); or
* ``method="gl"``: the Grunwald-Letnikov sum over the last ``memory`` samples (short memory).

The integrator is trapezoidal (Tustin), matching the discretisation of the filter.
"""

from __future__ import annotations

import math
from typing import Literal

from backend.domain.control.base import ControllerBase, clamp
from backend.domain.design.fractional import gl_weights, oustaloup_zpk

__all__ = ["BiquadCascade", "OustaloupDerivative", "GLDerivative", "FractionalPIController", "FractionalIPDController"]


class BiquadCascade:
    """Cascade of second-order sections ``(b0, b1, b2, a1, a2)`` (a0 = 1), direct form II transposed."""

    def __init__(self, sections: list[tuple[float, float, float, float, float]], gain: float = 1.0) -> None:
        self.sections = [tuple(float(c) for c in sec) for sec in sections]
        self.gain = float(gain)
        self._s1 = [0.0] * len(self.sections)
        self._s2 = [0.0] * len(self.sections)

    def reset(self, x_steady: float = 0.0) -> None:
        """State of each section for a constant input ``x_steady`` held forever."""
        x = x_steady * self.gain
        for k, (b0, b1, b2, a1, a2) in enumerate(self.sections):
            dc = (b0 + b1 + b2) / (1.0 + a1 + a2)
            y = dc * x
            # DF2T steady state: s2 = b2 x - a2 y ; s1 = b1 x - a1 y + s2
            s2 = b2 * x - a2 * y
            self._s2[k] = s2
            self._s1[k] = b1 * x - a1 * y + s2
            x = y

    def step(self, x: float) -> float:
        x = x * self.gain
        s1, s2 = self._s1, self._s2
        for k, (b0, b1, b2, a1, a2) in enumerate(self.sections):
            y = b0 * x + s1[k]
            s1[k] = b1 * x - a1 * y + s2[k]
            s2[k] = b2 * x - a2 * y
            x = y
        return x

    def dc_gain(self) -> float:
        g = self.gain
        for b0, b1, b2, a1, a2 in self.sections:
            g *= (b0 + b1 + b2) / (1.0 + a1 + a2)
        return g


class OustaloupDerivative:
    """``D^beta`` by a Tustin-discretised Oustaloup filter (``-1 < beta < 1``)."""

    def __init__(self, beta: float, sample_time_s: float, w_b: float, w_h: float, order: int = 4,
                 prewarp_rad_s: float | None = None, analog_band: bool = False) -> None:
        nyquist = math.pi / sample_time_s
        if w_h >= nyquist and not analog_band:
            raise ValueError(f"w_h = {w_h:g} rad/s must be below the Nyquist frequency {nyquist:g} rad/s")
        zeros, poles, gain = oustaloup_zpk(beta, w_b, w_h, order)
        if prewarp_rad_s is None:
            c = 2.0 / sample_time_s
        else:
            if not 0 < prewarp_rad_s < nyquist:
                raise ValueError("prewarp frequency must be in (0, Nyquist)")
            c = prewarp_rad_s / math.tan(prewarp_rad_s * sample_time_s / 2.0)
        firsts: list[tuple[float, float, float, float]] = []
        for z, p in zip(zeros, poles):
            wz, wp = -float(z), -float(p)  # section (s + wz)/(s + wp)
            a0 = c + wp
            firsts.append(((c + wz) / a0, (wz - c) / a0, 1.0, (wp - c) / a0))
        sections: list[tuple[float, float, float, float, float]] = []
        for i in range(0, len(firsts), 2):
            b0, b1, _, a1 = firsts[i]
            if i + 1 < len(firsts):
                d0, d1, _, e1 = firsts[i + 1]
                sections.append((b0 * d0, b0 * d1 + b1 * d0, b1 * d1, a1 + e1, a1 * e1))
            else:
                sections.append((b0, b1, 0.0, a1, 0.0))
        self.beta = float(beta)
        self.band = (float(w_b), float(w_h))
        self.order = int(order)
        self.filter = BiquadCascade(sections, gain)

    def reset(self, x_steady: float = 0.0) -> None:
        self.filter.reset(x_steady)

    def step(self, x: float) -> float:
        return self.filter.step(x)


class GLDerivative:
    """``D^beta`` by the Grunwald-Letnikov sum over the last ``memory`` samples (ring buffer)."""

    def __init__(self, beta: float, sample_time_s: float, memory: int = 100) -> None:
        if memory < 2:
            raise ValueError("memory must be >= 2 samples")
        self.beta = float(beta)
        self.memory = int(memory)
        self._w = [float(v) for v in gl_weights(beta, self.memory)]
        self._scale = sample_time_s ** (-beta)
        self._buf = [0.0] * self.memory
        self._pos = 0

    def reset(self, x_steady: float = 0.0) -> None:
        for i in range(self.memory):
            self._buf[i] = x_steady
        self._pos = 0

    def step(self, x: float) -> float:
        m = self.memory
        pos = self._pos - 1
        if pos < 0:
            pos = m - 1
        buf = self._buf
        buf[pos] = x
        self._pos = pos
        w = self._w
        acc = 0.0
        # newest sample at pos, then pos+1, ... (older), wrapping
        j = 0
        for i in range(pos, m):
            acc += w[j] * buf[i]
            j += 1
        for i in range(0, pos):
            acc += w[j] * buf[i]
            j += 1
        return acc * self._scale


class _FractionalCore(ControllerBase):
    """``x = D^beta e``, ``I = int x`` (trapezoid), ``u = c0 e + c1 x + c2 I``."""

    def __init__(self, beta: float, c0: float, c1: float, c2: float, sample_time_s: float, *,
                 method: Literal["oustaloup", "gl"], band_rad_s: tuple[float, float] | None, order: int,
                 memory: int, prewarp_rad_s: float | None, output_low: float, output_high: float,
                 analog_band: bool = False) -> None:
        super().__init__(sample_time_s, output_low, output_high)
        if method == "oustaloup":
            if band_rad_s is None:
                raise ValueError("the Oustaloup method needs band_rad_s = (w_b, w_h)")
            self.derivative: OustaloupDerivative | GLDerivative = OustaloupDerivative(
                beta, sample_time_s, band_rad_s[0], band_rad_s[1], order, prewarp_rad_s, analog_band)
        elif method == "gl":
            self.derivative = GLDerivative(beta, sample_time_s, memory)
        else:
            raise ValueError(f"unknown method {method!r} (use 'oustaloup' or 'gl')")
        self.method = method
        self.c0, self.c1, self.c2 = float(c0), float(c1), float(c2)
        self._i = 0.0
        self._x_prev = 0.0
        self._last_terms: tuple[float, float, float, float, float] | None = None

    def reset(self) -> None:
        self.derivative.reset()
        self._i = 0.0
        self._x_prev = 0.0
        self._last_terms = None
        self._pending_init = None

    def step(self, reference: float, measurement: float) -> float:
        if not self._enabled:
            return self._held()
        e = float(reference) - float(measurement)
        init = self._pending_init
        if init is not None:
            self.derivative.reset(e)
        x = self.derivative.step(e)
        h = self.sample_time_s
        if init is not None:
            self._x_prev = x
            inc0 = h * x
            self._i = ((init - self.c0 * e - self.c1 * x) / self.c2 - inc0) if self.c2 != 0 else 0.0
            self._pending_init = None
        inc = 0.5 * h * (x + self._x_prev)
        i_new = self._i + inc
        v = self.c0 * e + self.c1 * x + self.c2 * i_new
        u = clamp(v, self._low, self._high)
        if u != v and ((v > self._high and self.c2 * inc > 0) or (v < self._low and self.c2 * inc < 0)):
            i_new = self._i  # conditional integration: do not wind further into the limit
            v = self.c0 * e + self.c1 * x + self.c2 * i_new
            u = clamp(v, self._low, self._high)
        self._i = i_new
        self._x_prev = x
        self._last_u = u
        self._last_terms = (e, x, i_new, v, u)   # terms() builds the dict when asked (not every 1 ms step)
        return u

    def terms(self) -> dict[str, float]:
        if self._last_terms is None:
            return {}
        e, x, i_new, v, u = self._last_terms
        return {"e": e, "frac_derivative": x, "integral": i_new, "v": v, "u": u,
                "saturated": 1.0 if u != v else 0.0}


class FractionalPIController(_FractionalCore):
    """PI^lambda, ``C(s) = Kp + Ki s^-lambda`` (SCKAFO eq. 8), ``0 < lambda <= 1``."""

    def __init__(self, kp: float, ki: float, lam: float, sample_time_s: float, *,
                 method: Literal["oustaloup", "gl"] = "oustaloup", band_rad_s: tuple[float, float] | None = None,
                 order: int = 4, memory: int = 100, prewarp_rad_s: float | None = None,
                 output_low: float = -math.inf, output_high: float = math.inf, analog_band: bool = False) -> None:
        if not 0 < lam <= 1:
            raise ValueError("lambda must be in (0, 1]")
        self.kp, self.ki, self.lam = float(kp), float(ki), float(lam)
        super().__init__(1.0 - lam, kp, 0.0, ki, sample_time_s, method=method, band_rad_s=band_rad_s,
                         order=order, memory=memory, prewarp_rad_s=prewarp_rad_s,
                         output_low=output_low, output_high=output_high, analog_band=analog_band)

    def terms(self) -> dict[str, float]:
        t = super().terms()
        if t:
            t["p"] = self.kp * t["e"]
            t["i"] = self.ki * t["integral"]
        return t


class FractionalIPDController(_FractionalCore):
    """I^alpha(PD), ``C(s) = s^-alpha (Kp + Kd s)`` (SCKAFO eq. 7), ``0 < alpha < 1``."""

    def __init__(self, kp: float, kd: float, alpha: float, sample_time_s: float, *,
                 method: Literal["oustaloup", "gl"] = "oustaloup", band_rad_s: tuple[float, float] | None = None,
                 order: int = 4, memory: int = 100, prewarp_rad_s: float | None = None,
                 output_low: float = -math.inf, output_high: float = math.inf, analog_band: bool = False) -> None:
        if not 0 < alpha < 1:
            raise ValueError("alpha must be in (0, 1)")
        self.kp, self.kd, self.alpha = float(kp), float(kd), float(alpha)
        super().__init__(1.0 - alpha, 0.0, kd, kp, sample_time_s, method=method, band_rad_s=band_rad_s,
                         order=order, memory=memory, prewarp_rad_s=prewarp_rad_s,
                         output_low=output_low, output_high=output_high, analog_band=analog_band)

    def terms(self) -> dict[str, float]:
        t = super().terms()
        if t:
            t["pd_p"] = self.kp * t["integral"]
            t["pd_d"] = self.kd * t["frac_derivative"]
        return t

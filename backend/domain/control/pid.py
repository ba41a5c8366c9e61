"""PID step controller with output limits, anti-windup and bumpless transfer (after simple-pid).

Discrete parallel form at sample time h (Astrom & Hagglund, Advanced PID Control, ch. 3 and 13)::

    P = Kp (b r - y)                              (set-point weight b, default 1)
    D = Td/(Td + N h) D_prev - Kp Td N/(Td + N h) (y - y_prev)   (backward Euler, derivative of -y
                                                   filtered by Td/N, so set-point steps do not kick)
    v = P + I + D,  u = sat(v)
    I += Ki h e + (h / Tt)(u - v)                 (back-calculation anti-windup, tracking time Tt)

``anti_windup="backcalc"`` (default, ``Tt = sqrt(Ti Td)`` or ``Ti`` without D, the usual rule) or
``"clamp"`` (conditional integration: the integral is not updated while the output is saturated and
the error would push it further into the limit), or ``"none"``.
Bumpless enable: on the next step ``I = u0 - P - D`` so the output starts at u0.
"""

from __future__ import annotations

import math
from typing import Literal

from backend.domain.control.base import ControllerBase, clamp

__all__ = ["PIDController"]


class PIDController(ControllerBase):
    def __init__(
        self,
        kp: float,
        ki: float = 0.0,
        kd: float = 0.0,
        sample_time_s: float = 0.01,
        *,
        output_low: float = -math.inf,
        output_high: float = math.inf,
        derivative_filter_n: float = 10.0,
        setpoint_weight: float = 1.0,
        anti_windup: Literal["backcalc", "clamp", "none"] = "backcalc",
        tracking_time_s: float | None = None,
    ) -> None:
        super().__init__(sample_time_s, output_low, output_high)
        for name, v in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite")
        signs = {math.copysign(1.0, g) for g in (kp, ki, kd) if g != 0.0}
        if len(signs) > 1:
            raise ValueError("kp, ki and kd must share one sign (a reverse-acting loop has all three negative)")
        if anti_windup not in ("backcalc", "clamp", "none"):
            raise ValueError(f"unknown anti_windup mode {anti_windup!r}")
        if derivative_filter_n <= 0:
            raise ValueError("derivative_filter_n must be > 0")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.b = float(setpoint_weight)
        self.anti_windup = anti_windup
        h = self.sample_time_s
        td = self.kd / self.kp if self.kp != 0 else 0.0
        ti = self.kp / self.ki if self.ki != 0 and self.kp != 0 else math.inf
        if tracking_time_s is None:
            tt = math.sqrt(ti * td) if (td > 0 and math.isfinite(ti)) else (ti if math.isfinite(ti) else h)
        else:
            tt = float(tracking_time_s)
        if not tt > 0:
            raise ValueError("tracking_time_s must be > 0")
        self._tt = max(tt, h)
        if self.kd > 0:
            tf = td / derivative_filter_n if td > 0 else self.kd / derivative_filter_n
            self._ad = tf / (tf + h)
            self._bd = self.kd / (tf + h)
        else:
            self._ad = self._bd = 0.0
        self._i = 0.0
        self._d = 0.0
        self._y_prev: float | None = None
        self._terms: dict[str, float] = {}

    def reset(self) -> None:
        self._i = 0.0
        self._d = 0.0
        self._y_prev = None
        self._terms = {}
        self._pending_init = None

    def step(self, reference: float, measurement: float) -> float:
        if not self._enabled:
            return self._held()
        r, y = float(reference), float(measurement)
        e = r - y
        p = self.kp * (self.b * r - y)
        if self._y_prev is None or self._pending_init is not None:
            self._y_prev = y
            self._d = 0.0
        d = self._ad * self._d - self._bd * (y - self._y_prev)
        if self._pending_init is not None:
            self._i = self._pending_init - p - d
            self._pending_init = None
        v = p + self._i + d
        u = clamp(v, self._low, self._high)
        h = self.sample_time_s
        i_term = self._i
        if self.anti_windup == "backcalc":
            self._i += self.ki * h * e + (h / self._tt) * (u - v)
        elif self.anti_windup == "clamp":
            pushing = (v > self._high and self.ki * e > 0) or (v < self._low and self.ki * e < 0)
            if not pushing:
                self._i += self.ki * h * e
        else:
            self._i += self.ki * h * e
        self._d = d
        self._y_prev = y
        self._last_u = u
        self._terms = {"p": p, "i": i_term, "d": d, "v": v, "u": u, "saturated": 1.0 if u != v else 0.0}
        return u

    def terms(self) -> dict[str, float]:
        return dict(self._terms)

"""The runtime controller interface used by the protocols' loops (ARCHITECTURE: domain/control).

A controller is a small step object (after simple-pid): ``u = c.step(reference, measurement)`` once per
sample period; it owns no clock and does no I/O (its sample time is fixed at construction, as the
discrete designs are).  Conventions shared by every implementation in this package:

* negative feedback on the error ``e = reference - measurement``;
* the returned command is limited to ``[output_low, output_high]``; each controller has its own
  anti-windup (stated in its module) so that its internal state stays consistent with the limited
  command;
* ``enable(u_current)`` switches manual -> automatic *bumplessly*: on the next ``step`` the internal
  state is initialised so that the output continues from ``u_current`` (for a measurement equal to the
  reference the first output is exactly ``u_current``); while disabled, ``step`` returns the held
  manual value and does not update the state;
* ``terms()`` returns the internal contributions of the last step for display (names end in the
  controller's own vocabulary, values are plain floats).

Runtime steps are plain Python float arithmetic (no numpy): a few microseconds per step
(``bench/bench_controllers.py``).
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

__all__ = ["Controller", "ControllerBase", "clamp"]


def clamp(value: float, low: float, high: float) -> float:
    """``value`` limited to ``[low, high]``."""
    if value > high:
        return high
    if value < low:
        return low
    return value


@runtime_checkable
class Controller(Protocol):
    """What the runner needs from a feedback controller."""

    sample_time_s: float

    @property
    def enabled(self) -> bool: ...

    @property
    def output_limits(self) -> tuple[float, float]: ...

    def set_output_limits(self, low: float, high: float) -> None: ...

    def step(self, reference: float, measurement: float) -> float: ...

    def reset(self) -> None: ...

    def enable(self, u_current: float) -> None: ...

    def disable(self, u_hold: float | None = None) -> None: ...

    def terms(self) -> dict[str, float]: ...


class ControllerBase:
    """Shared limits / enable / manual-hold bookkeeping for the concrete controllers."""

    def __init__(self, sample_time_s: float, output_low: float = -math.inf, output_high: float = math.inf) -> None:
        if not (sample_time_s > 0 and math.isfinite(sample_time_s)):
            raise ValueError("sample_time_s must be a positive number")
        self.sample_time_s = float(sample_time_s)
        self._low = -math.inf
        self._high = math.inf
        self.set_output_limits(output_low, output_high)
        self._enabled = True
        self._pending_init: float | None = None  # bumpless initialisation due on the next step
        self._u_hold = clamp(0.0, self._low, self._high)
        self._last_u = self._u_hold

    # -- limits -----------------------------------------------------------------------------------
    @property
    def output_limits(self) -> tuple[float, float]:
        return (self._low, self._high)

    def set_output_limits(self, low: float, high: float) -> None:
        low_f, high_f = float(low), float(high)
        if math.isnan(low_f) or math.isnan(high_f) or not low_f < high_f:
            raise ValueError("output limits need low < high")
        self._low, self._high = low_f, high_f

    # -- enable / disable ---------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self._enabled

    def enable(self, u_current: float) -> None:
        """Switch to automatic; the next step starts bumplessly from ``u_current``."""
        u0 = clamp(float(u_current), self._low, self._high)
        self._pending_init = u0
        self._enabled = True

    def disable(self, u_hold: float | None = None) -> None:
        """Switch to manual; ``step`` then returns ``u_hold`` (default: the last output)."""
        self._enabled = False
        self._u_hold = clamp(float(self._last_u if u_hold is None else u_hold), self._low, self._high)

    def _held(self) -> float:
        self._last_u = self._u_hold
        return self._u_hold

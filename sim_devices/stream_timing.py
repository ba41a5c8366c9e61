"""Sample timing of a simulated sensor stream: nominal rate, clock drift, jitter, isolated dropouts, faults.

Shared by the simulated stations so that every stream misbehaves in the same realistic ways:
- the device's crystal runs ``drift_ppm`` fast or slow;
- each sample's timestamp jitters by ``jitter_s`` (SD);
- a sample is lost with probability ``dropout_p``, never two in a row (a USB/serial glitch; longer silences are
  faults the watchdog must catch, injected with :meth:`inject_fault`);
- faults: ``"silent"`` (stops streaming), ``"stuck"`` (repeats its last values), ``"out_of_range"`` (a value far
  outside the channel's physical range).
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

FAULT_KINDS = ("silent", "stuck", "out_of_range")


class StreamTiming:
    def __init__(
        self,
        rate_hz: float,
        rng: np.random.Generator,
        *,
        drift_ppm: float = 0.0,
        jitter_s: float = 0.0,
        dropout_p: float = 0.0,
    ) -> None:
        self.period_s = 1.0 / (rate_hz * (1.0 + drift_ppm * 1e-6))
        self.rng = rng
        self.jitter_s = jitter_s
        self.dropout_p = dropout_p
        self.fault: str | None = None
        self._next_i = 0
        self._t0 = 0.0
        self._dropped_last = False
        self.emitted = 0
        self.dropped = 0

    def start(self, t_s: float) -> None:
        # the first sample arrives somewhere in the first period (devices are not phase-locked to us)
        self._t0 = t_s + float(self.rng.uniform(0.0, self.period_s))
        self._next_i = 0

    def inject_fault(self, kind: str | None) -> None:
        if kind is not None and kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; one of {FAULT_KINDS}")
        self.fault = kind

    def due(self, t_s: float) -> Iterator[float]:
        """Timestamps of the samples taken up to ``t_s`` and not yet delivered (dropouts skipped)."""
        while True:
            nominal = self._t0 + self._next_i * self.period_s
            if nominal > t_s:
                return
            self._next_i += 1
            if self.fault == "silent":
                continue
            if not self._dropped_last and self.dropout_p > 0 and self.rng.random() < self.dropout_p:
                self._dropped_last = True
                self.dropped += 1
                continue
            self._dropped_last = False
            self.emitted += 1
            jitter = float(self.rng.normal(0.0, self.jitter_s)) if self.jitter_s > 0 else 0.0
            yield min(nominal + jitter, t_s)

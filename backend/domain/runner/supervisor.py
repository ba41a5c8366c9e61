"""Safety supervisor: command limits, sensor watchdogs, range checks and the latched fault.

The supervisor sits between the controllers and the station: every command goes through :meth:`limit` (clamp
to the actuator's range, then the force governor for actuators that act on the patient, then the maximal rate
of change); every batch of samples goes through :meth:`observe` (values outside a channel's physical range,
NaN, and streams silent for more than ``watchdog_periods`` of their periods raise a fault).  A fault
*latches*: from then on :meth:`limit` returns only safe values until a person calls :meth:`rearm` (the runner
ends the session as ``faulted``; the latch lives on the station's supervisor so the next session on that
station cannot start before re-arming).

The force governor (:mod:`backend.domain.runner.force_governor`) keeps what an actuator exerts on the patient
below the patient's limit *before* it happens; the protocols' own over-limit checks (fault after the fact)
stay as the second line.  Its limits are reset to the devices' ceilings by :meth:`start` and declared by the
runner from the protocol (:meth:`declare_patient_limits`).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Iterable, Mapping

from backend.domain.devices.base import WATCHDOG_JITTER_SDS, PatientLimit, Sample, StationInfo
from backend.domain.runner.force_governor import ForceGovernor


@dataclass(frozen=True, slots=True)
class Fault:
    code: str  # "watchdog", "out_of_range", "device_error", "estop", "protocol"
    message: str
    stream: str | None = None
    t_s: float | None = None


class SafetySupervisor:
    def __init__(self, info: StationInfo, control_period_s: float) -> None:
        self.info = info
        self.control_period_s = control_period_s
        self._lock = threading.Lock()
        self._fault: Fault | None = None
        self._last_cmd: dict[str, float] = {a.name: a.safe_value for a in info.actuators}
        self._last_sample_t: dict[str, float] = {}
        self._start_t: float = 0.0
        self.governor = ForceGovernor(info)
        #: stream -> channel -> (low, high)
        self._ranges: dict[str, dict[str, tuple[float, float]]] = {
            s.name: {c.name: (c.low, c.high) for c in s.channels} for s in info.streams
        }
        #: stream -> (its channel names in order, (low, high)) for a stream whose channels share one range (motion
        #: capture: 48 channels of -5 to 5 m): a sample with every channel in order is checked by min/max in C
        self._uniform: dict[str, tuple[tuple[str, ...], tuple[float, float]]] = {
            s.name: (tuple(c.name for c in s.channels), (s.channels[0].low, s.channels[0].high))
            for s in info.streams
            if s.channels and len({(c.low, c.high) for c in s.channels}) == 1
        }
        # silence allowed per stream: watchdog_periods of its own period, plus one control period because
        # samples are only seen at control ticks, plus the time stamps' jitter (a silence is measured between two)
        self._silence_s = {
            s.name: s.watchdog_periods * s.period_s + control_period_s + WATCHDOG_JITTER_SDS * s.timestamp_jitter_s
            for s in info.streams
        }
        #: per actuator, in the station's order, what :meth:`limit` checks: (name, low, high, safe value,
        #: governed, max rate per s or None), read once here instead of from the spec's attributes every tick
        self._plan: tuple[tuple[str, float, float, float, bool, float | None], ...] = tuple(
            (a.name, a.low, a.high, a.safe_value, bool(a.patient_channels), a.max_rate_per_s)
            for a in info.actuators)

    # -- fault latch ---------------------------------------------------------------------------------
    @property
    def fault(self) -> Fault | None:
        return self._fault

    def trip(self, fault: Fault) -> Fault:
        """Latch a fault (the first one wins; later ones are reported by the caller but do not replace it)."""
        with self._lock:
            if self._fault is None:
                self._fault = fault
            return self._fault

    def rearm(self) -> None:
        with self._lock:
            self._fault = None
            self._last_sample_t.clear()

    # -- commands ------------------------------------------------------------------------------------
    def safe_commands(self) -> dict[str, float]:
        return {a.name: a.safe_value for a in self.info.actuators}

    def declare_patient_limits(self, limits: Iterable[PatientLimit]) -> None:
        """The protocol's patient limits for the force governor (ValueError for an actuator it cannot
        govern)."""
        self.governor.declare(limits)

    def limit(self, commands: Mapping[str, float], period_s: float) -> dict[str, float]:
        """Clamp every command to its actuator's range, the patient's limit (force governor) and its rate;
        unknown names are rejected (ValueError).

        Actuators the caller leaves out hold their last command.  While a fault is latched the answer is the
        safe values, whatever was asked.
        """
        if self._fault is not None:
            out = self.safe_commands()
            self._last_cmd.update(out)
            return out
        out = {}
        last = self._last_cmd
        get = commands.get
        govern = self.governor.govern
        isfinite = math.isfinite
        for name, low, high, safe, governed, rate in self._plan:
            prev = last[name]
            value = get(name, prev)
            if not isfinite(value):
                value = safe
            # min(max(value, low), high) written out: the same value (max keeps its first argument unless the
            # second is larger, min unless the second is smaller), without two calls per actuator
            if low > value:
                value = low
            if high < value:
                value = high
            if governed:
                value = govern(name, value, period_s)
            if rate is not None:
                step = rate * period_s
                lo = prev - step
                if lo > value:
                    value = lo
                hi = prev + step
                if hi < value:
                    value = hi
            out[name] = value
        if not commands.keys() <= out.keys():  # a set comparison of the views, no set built on the usual tick
            unknown = set(commands) - set(out)
            raise ValueError(f"unknown actuator(s) {sorted(unknown)} for station {self.info.name}")
        last.update(out)
        return out

    # -- sensors -------------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        self._start_t = t_s
        self._last_sample_t = {s.name: t_s for s in self.info.streams}
        self.governor.reset()

    def observe(self, samples: Iterable[Sample], t_s: float) -> Fault | None:
        """Check a batch of new samples and every stream's silence at session time ``t_s``; the force governor
        takes its readings from them."""
        if not isinstance(samples, (list, tuple)):
            samples = list(samples)
        last_t = self._last_sample_t
        if samples:
            self.governor.observe(samples)
            ranges_of = self._ranges
            uniform_of = self._uniform
            for smp in samples:
                last_t[smp.stream] = smp.t_s
                ranges = ranges_of.get(smp.stream)
                if ranges is None:
                    continue
                values = smp.values
                uniform = uniform_of.get(smp.stream)
                if uniform is not None and tuple(values) == uniform[0]:
                    lo, hi = uniform[1]
                    vals = tuple(values.values())
                    # every value in [lo, hi] (NaN apart) iff min >= lo and max <= hi: a NaN never replaces the
                    # running extreme (both comparisons fail); a NaN first makes both NaN, and the loop below
                    # decides (a gap passes there, as here).  No argument tuple built, as max(lo, *vals) did
                    if min(vals) >= lo and max(vals) <= hi:
                        continue  # else the loop below finds the first value outside and names it
                for name, value in values.items():
                    lo_hi = ranges.get(name)
                    # NaN fails both comparisons: a gap (an occluded marker) is not a fault, so test it last
                    if lo_hi is None or lo_hi[0] <= value <= lo_hi[1] or value != value:
                        continue
                    return self.trip(
                        Fault("out_of_range", f"{smp.stream}.{name} = {value:g} outside "
                              f"[{lo_hi[0]:g}, {lo_hi[1]:g}]", smp.stream, t_s)
                    )
        silence_of = self._silence_s
        for stream, last in last_t.items():
            silent = t_s - last
            if silent > silence_of[stream]:
                return self.trip(
                    Fault("watchdog", f"stream {stream} silent for {silent * 1000:.0f} ms "
                          f"(limit {silence_of[stream] * 1000:.0f} ms)", stream, t_s)
                )
        return None

"""The force governor: no command may drive what an actuator exerts on the patient past the patient's limit.

Why: the supervisor's range and rate limits protect the motors, not the patient.  A trainer B phase started
before the gait detector had calibrated drove the NDT ropes to 23.5-29 lb against a 20 lb limit; the
protocol's after-the-fact check (limit + margin for 0.25 s -> fault) only released the ropes once the patient
had been pulled too hard.  The governor acts *before* the command reaches the station, on every tick, for
every actuator whose :class:`~backend.domain.devices.base.ActuatorSpec` names ``patient_channels`` (rope
force, orthosis drive force, stimulation-evoked force): it is owned by the safety supervisor, so a protocol
cannot forget it; the protocol only declares the patient's limit
(:class:`~backend.domain.devices.base.PatientLimit`), and the device's own ``patient_limit`` applies when it
declares none.  The after-the-fact fault stays as the second line.

For one actuator with safe value ``u0``, requested command ``u``, latest reading ``y`` (minus the declared
offset; the largest of its channels: its magnitude for a ``one_sided`` actuator, whose commands above ``u0``
raise the magnitude, the signed value in the command's direction otherwise) and limit ``L`` with margin band
``b``:

1. **hard cap** of the command's contribution: ``|u - u0| <= L / gain_per_unit`` when the spec gives the gain,
   so that even a plant stiff enough to follow the command at once cannot be driven past ``L`` by the command
   alone;
2. **margin band**: the part of ``u - u0`` that raises the reading is scaled by ``s``, which follows ``clip((L
   - y) / b, 0, 1)`` (1 up to ``L - b``, shrinking linearly to 0, the safe value, at the limit) at once when
   it falls and at most ``ADMIT_RISE_PER_S`` when it rises.  The rise limit is what keeps a stiff plant from
   chattering: with ``y = g u`` the band alone is a loop of gain ``g cap / b`` (5 for a rope on a rigid
   anchor), which would swing between 0 and the limit at every tick; rising slowly it settles just under the
   limit. Commands that lower the reading pass unchanged (a rope paying out, a torque back towards zero).

Before an actuator's channels have given a first reading the admissible contribution is 0 (nothing is known
about the patient yet).  A gap (NaN) keeps the previous reading; a silent stream is the watchdog's (a fault).
The supervisor's rate limit applies to the governed value afterwards, so the governor never makes a motor
jump.

What it did is exposed per tick as ``admitted``: the fraction of the requested contribution let through (1: no
effect), which the runner records as the ``governor`` stream and reports as events and in the results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from backend.domain.devices.base import ActuatorSpec, PatientLimit, Sample, StationInfo

#: margin band as a fraction of the limit when the protocol gives none
DEFAULT_BAND_FRACTION = 0.2
#: the band's scale rises at most this much per second (0 to 1 in 0.5 s); it falls at once
ADMIT_RISE_PER_S = 2.0


@dataclass(frozen=True, slots=True)
class GovernorRule:
    """The limit in force for one actuator (from the protocol's declaration or the device's ceiling)."""

    actuator: str
    safe_value: float
    channels: tuple[tuple[str, str], ...]  # (stream, channel)
    limit: float
    band: float
    offset: float
    cap: float | None  # largest |command - safe value| (limit / gain_per_unit)
    one_sided: bool
    source: str  # "protocol" or "device"

    def describe(self) -> dict[str, Any]:
        return {"limit": self.limit, "band": self.band, "offset": round(self.offset, 6), "cap": self.cap,
                "channels": [f"{s}.{c}" for s, c in self.channels], "source": self.source}


def _split(name: str, info: StationInfo, actuator: str) -> tuple[str, str]:
    stream, _, channel = name.partition(".")
    try:
        spec = info.stream(stream)
    except KeyError:
        raise ValueError(f"actuator {actuator}: patient channel {name!r} is not a stream of station "
                         f"{info.name}") from None
    if channel not in {c.name for c in spec.channels}:
        raise ValueError(f"actuator {actuator}: stream {stream} has no channel {channel!r}")
    return stream, channel


class ForceGovernor:
    """Applies the patient limits of one station's actuators (see the module docstring).  Not thread-safe: the
    supervisor calls it from the control loop only."""

    def __init__(self, info: StationInfo) -> None:
        self.info = info
        self._specs: dict[str, ActuatorSpec] = {a.name: a for a in info.actuators if a.patient_channels}
        self.rules: dict[str, GovernorRule] = {}
        #: actuator -> fraction of its requested contribution let through at the latest tick (1: no effect)
        self.admitted: dict[str, float] = {}
        #: actuator -> reading (minus offset) the latest decision used (None before the first reading)
        self.reading: dict[str, float | None] = {}
        self._latest: dict[tuple[str, str], float] = {}
        self._watch: dict[str, tuple[str, ...]] = {}
        self._scale: dict[str, float] = {}
        self.reset()

    @property
    def governed(self) -> tuple[str, ...]:
        """Actuators acting on the patient (each has a rule once a limit is known)."""
        return tuple(self._specs)

    def reset(self) -> None:
        """Back to the devices' own ceilings, no readings (a new session)."""
        self._latest.clear()
        self._scale = {name: -1.0 for name in self._specs}  # < 0: no reading yet (nothing admitted)
        self.rules = {}
        for spec in self._specs.values():
            if spec.patient_limit is not None:
                self.rules[spec.name] = self._rule(spec, spec.patient_limit, None, 0.0, (), "device")
        self._rebuild()

    def declare(self, limits: Iterable[PatientLimit]) -> None:
        """Set the protocol's limits (replacing earlier declarations of the same actuators)."""
        for lim in limits:
            spec = self._specs.get(lim.actuator)
            if spec is None:
                raise ValueError(f"actuator {lim.actuator!r} of station {self.info.name} declares no patient "
                                 "channels: it cannot be governed")
            if not (math.isfinite(lim.limit) and lim.limit > 0):
                raise ValueError(f"patient limit of {lim.actuator} must be a positive number, "
                                 f"got {lim.limit!r}")
            limit = lim.limit if spec.patient_limit is None else min(lim.limit, spec.patient_limit)
            self.rules[spec.name] = self._rule(spec, limit, lim.band, lim.offset, lim.channels, "protocol")
        self._rebuild()

    def _rule(self, spec: ActuatorSpec, limit: float, band: float | None, offset: float,
              channels: tuple[str, ...], source: str) -> GovernorRule:
        if band is None:
            band = DEFAULT_BAND_FRACTION * limit
        if not (math.isfinite(band) and 0.0 < band <= limit):
            raise ValueError(f"margin band of {spec.name} must be in (0, limit], got {band!r}")
        names = channels or spec.patient_channels
        cap = limit / spec.gain_per_unit if spec.gain_per_unit else None
        return GovernorRule(spec.name, spec.safe_value, tuple(_split(n, self.info, spec.name) for n in names),
                            limit, band, float(offset), cap, spec.one_sided, source)

    def _rebuild(self) -> None:
        watch: dict[str, set[str]] = {}
        for rule in self.rules.values():
            for stream, channel in rule.channels:
                watch.setdefault(stream, set()).add(channel)
        self._watch = {s: tuple(sorted(c)) for s, c in watch.items()}
        self.admitted = {name: 1.0 for name in self._specs}
        self.reading = {name: None for name in self._specs}

    # -- the loop --------------------------------------------------------------------------------------------
    def observe(self, samples: Iterable[Sample]) -> None:
        """Keep the newest reading of every governed channel (a NaN gap keeps the previous one)."""
        watch = self._watch
        if not watch:
            return
        latest = self._latest
        for smp in samples:
            names = watch.get(smp.stream)
            if names is None:
                continue
            values = smp.values
            for name in names:
                v = values.get(name)
                if v is not None and v == v:
                    latest[(smp.stream, name)] = v

    def govern(self, name: str, value: float, period_s: float) -> float:
        """The admissible command for actuator ``name`` given the requested ``value`` (see the module
        docstring), called once per control period ``period_s``; actuators without a rule pass unchanged.

        The reading is the largest of the rule's channels (minus its offset): the magnitude (one-sided) or the
        value in the command's direction (two-sided); none before a first reading.  (Written out in one loop: this
        runs for every governed actuator at every tick.)"""
        rule = self.rules.get(name)
        if rule is None:
            return value
        safe = rule.safe_value
        one_sided = rule.one_sided
        d = value - safe
        direction = -1.0 if d < 0.0 and not one_sided else 1.0
        y: float | None = None
        latest = self._latest
        offset = rule.offset
        for key in rule.channels:
            v = latest.get(key)
            if v is None:
                continue
            v = abs(v - offset) if one_sided else (v - offset) * direction
            if y is None or v > y:
                y = v
        if y is None:
            self.reading[name] = None
            s = 0.0
        else:
            self.reading[name] = y * direction
            limit, band = rule.limit, rule.band
            if y > limit - band:
                target = (limit - y) / band
                if not target > 0.0:  # max(0.0, target): 0.0 (not -0.0) unless above it
                    target = 0.0
            else:
                target = 1.0
            s = self._scale[name]
            # the first reading sets the scale at once; then it falls at once and rises at a bounded rate
            if target <= s or s < 0.0:
                s = target
            else:
                risen = s + ADMIT_RISE_PER_S * period_s
                s = risen if risen < target else target  # min(target, risen)
            self._scale[name] = s
        if d == 0.0 or (one_sided and d < 0.0):
            self.admitted[name] = 1.0
            return value  # at the safe value, or lowering the reading
        requested = d
        cap = rule.cap
        if cap is not None and abs(d) > cap:
            d = direction * cap
        d *= s
        self.admitted[name] = d / requested
        return safe + d

    def describe(self) -> dict[str, dict[str, Any]]:
        return {name: rule.describe() for name, rule in self.rules.items()}


_CHANNEL_NAMES: dict[str, str] = {}


def admitted_channels(admitted: Mapping[str, float]) -> dict[str, float]:
    """Channel values of the ``governor`` stream: ``<actuator>_admitted`` per governed actuator."""
    names = _CHANNEL_NAMES
    out = {}
    for name, v in admitted.items():
        ch = names.get(name)
        if ch is None:
            ch = names[name] = f"{name}_admitted"
        out[ch] = v
    return out

"""Runner-owned components a protocol declares (issue 12, item 1): controllers, estimators, suspenders.

A protocol says *what* it needs (``ProtocolRun.components()``); the runner owns the stepping, the timing and the
recording:

* :class:`ControllerSlot` - a feedback controller and the actuators it claims.  Two claims on one actuator, or a
  claim on an actuator the station lacks, are refused when the session is created (:func:`check_claims`).  The
  protocol *engages* a control law in its slot when it has one (after its design: ``ctx.engage``); the runner
  steps it at the slot's rate (zero-order hold in between), writes its commands, and records its terms in the
  stream ``ctrl_<name>``.  While no law is engaged the claimed actuators get their safe value; the protocol's own
  ``step`` may not write them (a protocol bug, faulted loudly).
* :class:`EstimatorSlot` - a derived stream computed from each tick's samples before any controller runs
  (``ctx.estimate(name)`` is its newest output), recorded as its own stream.
* :class:`Suspender` - after Bluesky's suspenders (``SuspendCeil``/``SuspendFloor``/``SuspendOutBand``): a signal
  (``stream.channel``) with a suspend level and a resume level (hysteresis).  When the signal crosses the suspend
  level the runner pauses the session (actuators safe) and raises an alarm; when it has been back on the resume
  side for ``resume_after_s`` the runner resumes by itself (``auto_resume``), unless a person paused the session or
  another suspender still holds it.

Design and fit steps are not components but calls: ``ctx.design(name, fn, *args, needed_by=phase)`` offloads
``fn`` (never on the loop thread) and holds the end of the phase before ``needed_by`` until it is done.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Mapping, Protocol, Sequence

from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec


@dataclass(frozen=True)
class ControlOutput:
    """One step of a control law: the commands of its claimed actuators, and its terms (for the record)."""

    commands: Mapping[str, float]
    terms: Mapping[str, float] = field(default_factory=dict)


class ControlLaw(Protocol):
    """A pure step object (``backend.domain.control``): no clock, no I/O; ``step`` once per slot period."""

    def step(self, t_s: float) -> ControlOutput: ...


@dataclass(frozen=True)
class ControllerSlot:
    """A controller the runner steps: ``actuators`` it claims, its ``rate_hz`` (``None``: the control rate; it
    must divide it), and the ``terms`` it records (channels of the stream ``ctrl_<name>``)."""

    name: str
    actuators: tuple[str, ...]
    rate_hz: float | None = None
    terms: tuple[ChannelSpec, ...] = ()
    description: str = ""

    @property
    def stream(self) -> str:
        return f"ctrl_{self.name}"


class Estimate(Protocol):
    def update(self, t_s: float, samples: Sequence[Sample]) -> Mapping[str, float] | None:
        """This tick's estimate from its samples (``None``: nothing new)."""
        ...


@dataclass(frozen=True)
class EstimatorSlot:
    """A derived stream the runner computes each tick (before the controllers) and records."""

    name: str
    stream: StreamSpec
    estimator: Estimate


@dataclass
class Suspender:
    """Pause the session while ``signal`` (``"stream.channel"``) is beyond ``suspend_at``; resume by itself once
    it has stayed on the other side of ``resume_at`` for ``resume_after_s`` (Bluesky's ``SuspendCeil``: ``kind =
    "ceil"``; ``SuspendFloor``: ``"floor"``).  ``resume_at`` must leave a hysteresis band (below ``suspend_at``
    for a ceiling).  ``auto_resume = False``: a person resumes."""

    name: str
    signal: str
    kind: Literal["ceil", "floor"]
    suspend_at: float
    resume_at: float
    resume_after_s: float = 5.0
    auto_resume: bool = True
    #: after this many automatic resumes in one session a person resumes (a physiological signal that keeps
    #: crossing its ceiling is a patient to look at, not a pause to cycle through); None: no limit (a device
    #: limit such as an overspeed, whose pauses a protocol may cut out of its data)
    max_auto_resumes: int | None = None
    unit: str = ""
    message: str = ""
    #: runtime state (the runner's): tripped, when the signal came back, the newest value
    tripped: bool = False
    back_since_s: float | None = None
    value: float | None = None
    auto_resumes: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.suspend_at) and math.isfinite(self.resume_at)):
            raise ValueError(f"suspender {self.name}: levels must be finite")
        band_ok = self.resume_at < self.suspend_at if self.kind == "ceil" else self.resume_at > self.suspend_at
        if not band_ok:
            raise ValueError(f"suspender {self.name}: resume level {self.resume_at:g} must be on the safe side "
                             f"of the suspend level {self.suspend_at:g} (hysteresis)")
        if self.resume_after_s < 0:
            raise ValueError(f"suspender {self.name}: resume_after_s must be >= 0")
        if self.max_auto_resumes is not None and self.max_auto_resumes < 0:
            raise ValueError(f"suspender {self.name}: max_auto_resumes must be >= 0")

    def may_auto_resume(self) -> bool:
        """Whether this clearing may resume the session by itself (``auto_resume`` and the limit not reached)."""
        return self.auto_resume and (self.max_auto_resumes is None or self.auto_resumes < self.max_auto_resumes)

    def beyond(self, x: float) -> bool:
        return x > self.suspend_at if self.kind == "ceil" else x < self.suspend_at

    def back(self, x: float) -> bool:
        return x <= self.resume_at if self.kind == "ceil" else x >= self.resume_at

    def observe(self, t_s: float, x: float) -> Literal["trip", "clear", None]:
        """Feed one value; ``"trip"`` when it starts holding, ``"clear"`` when it may let go (for
        ``auto_resume``: after ``resume_after_s`` back on the safe side), else ``None``."""
        if math.isnan(x):
            return None
        self.value = x
        if not self.tripped:
            if self.beyond(x):
                self.tripped, self.back_since_s = True, None
                return "trip"
            return None
        if not self.back(x):
            self.back_since_s = None
            return None
        if self.back_since_s is None:
            self.back_since_s = t_s
        if t_s - self.back_since_s >= self.resume_after_s - 1e-9:
            self.tripped, self.back_since_s = False, None
            return "clear"
        return None

    def describe(self) -> str:
        side = ">" if self.kind == "ceil" else "<"
        back = "<=" if self.kind == "ceil" else ">="
        return (f"{self.signal} {side} {self.suspend_at:g} {self.unit} suspends; {back} {self.resume_at:g} "
                f"{self.unit} for {self.resume_after_s:g} s resumes" + ("" if self.auto_resume else " (by a person)"))


@dataclass(frozen=True)
class Components:
    """What a protocol run declares (``ProtocolRun.components()``)."""

    controllers: tuple[ControllerSlot, ...] = ()
    estimators: tuple[EstimatorSlot, ...] = ()
    suspenders: tuple[Suspender, ...] = ()

    def streams(self, control_rate_hz: float) -> list[StreamSpec]:
        """The streams the runner records for these components (estimates, controller terms)."""
        out = [e.stream for e in self.estimators]
        out += [StreamSpec(c.stream, c.rate_hz or control_rate_hz, c.terms) for c in self.controllers if c.terms]
        return out


def check_claims(components: Components, station: StationInfo) -> None:
    """Refuse (ValueError) two claims on one actuator, or a claim on an actuator the station lacks."""
    owner: dict[str, str] = {}
    known = {a.name for a in station.actuators}
    for slot in components.controllers:
        for act in slot.actuators:
            if act not in known:
                raise ValueError(f"controller {slot.name} claims actuator {act!r}, which station {station.name} "
                                 f"lacks (it has {sorted(known)})")
            if act in owner:
                raise ValueError(f"actuator {act!r} claimed twice: by controller {owner[act]} and {slot.name}")
            owner[act] = slot.name
    names = [s.name for s in components.suspenders]
    if len(set(names)) != len(names):
        raise ValueError(f"suspender names repeat: {names}")

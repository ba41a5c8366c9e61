"""Device layer: the structural Protocols every station (simulated or real) implements.

Modelled on ros2_control's hardware interface: the runner calls ``read(t, period)`` then, after the
controllers have run, ``write(t, period, commands)``.  A *station* is one physical set-up (the NDT rope
trainer, the gait orthosis, the gas analyser, ...).  It owns several sensor *streams* (each with its own
nominal rate and channels) and several *actuators* (each with limits and a safe value).

Simulated stations integrate their physics up to ``t_s`` inside ``read``; real stations drain the
samples their drivers received since the previous call.  Either way ``read`` returns only *new*
samples, each stamped with the time it was taken, so a silent stream is visible to the watchdog as
the absence of samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Mapping, Protocol, Sequence, runtime_checkable

Side = Literal["left", "right"]
Axis = Literal["x", "y", "z"]
#: a marker's three coordinates, in channel order (typed, unlike iterating over ``"xyz"``)
AXES: tuple[Axis, ...] = ("x", "y", "z")

#: what a channel is, for every viewer (dashboard, patient display, 3D view), so that none parses names:
#: ``measured`` a plain sensor reading; ``force`` a load cell's force; ``tared_force`` the same after its
#: tare is subtracted; ``marker`` one coordinate (``axis``) of a motion-capture marker (``part``: its Helen
#: Hayes name); ``joint_angle`` a joint's angle (``part``: ``hip`` / ``knee``); ``reference`` a set point;
#: ``command`` what was written to an actuator; ``estimate`` a value computed from the measurements;
#: ``flag`` a 0/1 status; ``status`` another bookkeeping value.
ROLES = ("measured", "force", "tared_force", "marker", "joint_angle", "reference", "command", "estimate",
         "flag", "status")


def marker_side(marker: str) -> Side | None:
    """The side of a Helen Hayes marker by its name's first letter (LASI left, RHEE right, SACR neither):
    for the producers declaring their markers' channels, the only place a marker name is read."""
    return "left" if marker[:1] == "L" else "right" if marker[:1] == "R" else None


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """One scalar channel of a stream.

    ``name`` carries its unit as a suffix (``left_force_lb``, ``LHEE_z_mm``) for people reading a CSV;
    ``unit`` is the unit for programs.  ``low``/``high`` is the physically valid range (values outside are a
    device fault), ``noise_sd_max`` the largest standard deviation ``device_check`` accepts at rest
    (``None``: not checked),
    ``offset_max`` the largest absolute mean at rest after tare (``None``: not checked), and ``tareable``
    whether the channel's zero is set by taring at rest.

    ``side``, ``role``, ``part`` and ``axis`` describe what the channel is (see :data:`ROLES`): they travel to
    every viewer in the channel descriptors (``backend.domain.runner.documents.ChannelInfo``), which is how
    the dashboard colours a left channel and the 3D view finds the rope forces and markers, never from the name.
    ``part`` is the body part or device part measured (``"LASI"``, ``"hip"``, ``"rope"``), ``axis`` the
    coordinate of a marker (``"x"``/``"y"``/``"z"``, the tracker's own axes).
    """

    name: str
    unit: str
    low: float
    high: float
    noise_sd_max: float | None = None
    offset_max: float | None = None
    #: a force-like channel whose zero is set by taring at rest (device_check tares it first)
    tareable: bool = False
    side: Side | None = None
    role: str = "measured"
    part: str | None = None
    axis: Axis | None = None

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"channel {self.name}: unknown role {self.role!r} (one of {', '.join(ROLES)})")
        if self.side not in (None, "left", "right"):
            raise ValueError(f"channel {self.name}: side must be 'left', 'right' or None, not {self.side!r}")


#: the watchdog's allowance for time-stamp jitter, in SDs of it (``StreamSpec.timestamp_jitter_s``): a gap between
#: two Gaussian stamps jitters by sqrt(2) SD, so 8 SD (5.7 SD of the gap) is exceeded by chance about once in 10^8
#: dropped samples
WATCHDOG_JITTER_SDS = 8.0


@dataclass(frozen=True, slots=True)
class StreamSpec:
    """A sensor stream: channels sampled together at a nominal rate."""

    name: str
    rate_hz: float
    channels: tuple[ChannelSpec, ...]
    #: fraction of expected samples that may be missing before device_check fails the stream
    max_dropout_fraction: float = 0.02
    #: the watchdog faults the session when the stream is silent for more than this many of its periods
    #: (2 for regular streams; irregular ones such as breath-by-breath gas analysis set more)
    watchdog_periods: float = 2.0
    #: SD of the stream's time stamps about its sample instants (s).  The watchdog measures a silence between two
    #: stamps, so it allows ``WATCHDOG_JITTER_SDS`` of it on top of its periods: without it, one dropped sample
    #: whose neighbours' stamps jitter apart trips a 1 kHz loop's watchdog (2 periods + 1 ms)
    timestamp_jitter_s: float = 0.0
    #: device_check passes the stream when its achieved rate is within this fraction of ``rate_hz``: 2 % for a
    #: clocked sensor; a stream of events paced by physiology (breath-by-breath gas analysis: the breathing rate
    #: of the person, CV ~20 % per breath) sets a plausibility band instead
    rate_tolerance_fraction: float = 0.02

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class ActuatorSpec:
    """An actuator command and its limits.

    Every command the runner writes is clamped to ``[low, high]`` and its change per second to
    ``max_rate_per_s`` (``None``: unlimited) by the safety supervisor before it reaches the station.
    ``safe_value`` is what the actuator is set to on e-stop, fault or end of session.

    An actuator that acts on the patient (a rope's tension, an orthosis drive's force, a stimulator's evoked
    force) names the channels that measure that action in ``patient_channels`` (``"stream.channel"``); the
    supervisor's force governor (``backend.domain.runner.force_governor``) then shrinks its commands as the
    reading approaches the patient's limit, so that the limit is not overrun (the protocol declares the limit,
    a :class:`PatientLimit`; ``patient_limit`` is the device's own ceiling, used when it declares none).
    ``gain_per_unit`` is the largest steady-state change of that reading per unit of command over the devices
    of this kind (an upper bound: lb per kHz of a rope drive): the governor caps the command's contribution to
    ``limit / gain_per_unit`` (``None``: the reading is not proportional to the command, no cap).
    ``one_sided``: only commands above ``safe_value`` raise the reading's magnitude (a rope only pulls, a
    treadmill only walks forwards); ``False``: both signs do (a torque), and the governor acts on the reading
    in the command's direction.
    """

    name: str
    unit: str
    low: float
    high: float
    safe_value: float = 0.0
    max_rate_per_s: float | None = None
    patient_channels: tuple[str, ...] = ()
    patient_limit: float | None = None
    gain_per_unit: float | None = None
    one_sided: bool = True
    #: the side of the body it acts on (its command channel's descriptor carries it to the viewers)
    side: Side | None = None


@dataclass(frozen=True, slots=True)
class PatientLimit:
    """A protocol's limit of what one actuator may exert on this patient, in the unit of its patient channels.

    ``band``: the margin below ``limit`` in which the governor shrinks the admissible command linearly to the
    safe value (``None``: a fifth of the limit).  ``offset`` is subtracted from every reading first (the
    channel's tare, known to the protocol after its tare phase).  ``channels`` overrides the actuator's
    ``patient_channels``. A limit above the device's ``patient_limit`` is taken at the device's.
    """

    actuator: str
    limit: float
    band: float | None = None
    offset: float = 0.0
    channels: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Sample:
    """One sample of one stream: time it was taken and a value per channel (missing channel = gap)."""

    stream: str
    t_s: float
    values: Mapping[str, float]


@dataclass(frozen=True, slots=True)
class StationInfo:
    """What a station offers: its streams and actuators."""

    name: str
    title: str
    streams: tuple[StreamSpec, ...]
    actuators: tuple[ActuatorSpec, ...] = field(default=())

    def stream(self, name: str) -> StreamSpec:
        for s in self.streams:
            if s.name == name:
                return s
        raise KeyError(name)

    def actuator(self, name: str) -> ActuatorSpec:
        for a in self.actuators:
            if a.name == name:
                return a
        raise KeyError(name)


@runtime_checkable
class Station(Protocol):
    """A station the runner drives: ``read -> (estimate, control) -> write``.

    ``start`` is called once with the session's start time before the first ``read``; ``stop`` once at
    the end (after ``safe``).  ``safe`` must put every actuator into its safe state immediately and must
    be callable from any state, repeatedly, and from another thread than the loop's.
    """

    info: StationInfo

    def start(self, t_s: float) -> None: ...

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]: ...

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None: ...

    def safe(self) -> None: ...

    def stop(self) -> None: ...


class DeviceError(RuntimeError):
    """A device reported a fault (disconnected, overload, driver error)."""

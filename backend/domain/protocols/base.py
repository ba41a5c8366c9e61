"""Protocol definitions: typed parameters, a sequence of phases, and what runs in each phase.

Modelled on pymeasure's Procedure: a protocol declares its parameters (a pydantic model with bounds and
units in field names) and its phases, and provides a :class:`ProtocolRun` whose hooks the runner calls.  The
protocol never touches threads, clocks, files or the database: it sees samples and a :class:`RunContext`, and
returns actuator commands.  ``on_stop`` is always called, whatever the reason the session ends.

Results are a pure function of what was recorded: ``ProtocolDefinition.compute(record)`` (a
:class:`~backend.domain.runner.record.RunRecord`) returns the protocol's :class:`ProtocolResults` model; the
same function serves live completion and re-analysis of a stored session (``docs/adding_a_protocol.md``).
Simulator-only hooks (a virtual therapist, a simulated person's true work rate) are reached through
``RunContext.sim``, typed, and ``None`` on a real station.
"""

from __future__ import annotations

import math
import sys
import typing
from abc import ABC, abstractmethod
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Generic, Mapping, Protocol, Sequence, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from backend.domain.devices.base import PatientLimit, Sample, StationInfo, StreamSpec
from backend.domain.devices.sim_hooks import SimHooks

if TYPE_CHECKING:
    from backend.domain.runner.components import Components, ControlLaw
    from backend.domain.runner.record import RunRecord

T = TypeVar("T")

#: the results key of the simulator's truth block (API_CONTRACT.md: "every protocol on a simulated station")
SIM_TRUTH_KEY = "simulator_truth"

#: ``json_schema_extra`` of a safety-relevant parameter (a force limit, a margin, an override, a work-rate
#: cap, a suspender's ceiling): only a clinician or an admin may set it to anything but its default.  The
#: marker is also in the parameters' JSON Schema (``"safety": true``), so that the dashboard can show it.
SAFETY: dict[str, Any] = {"safety": True}


def _is_safety(extra: object) -> bool:
    return isinstance(extra, dict) and extra.get("safety") is True


def safety_fields(model: type[BaseModel]) -> tuple[str, ...]:
    """The names of a params model's safety-relevant fields (marked :data:`SAFETY`, inherited ones included).

    Derived from the model, not listed by hand, so that the role check cannot forget a new safety field."""
    return tuple(name for name, f in model.model_fields.items() if _is_safety(f.json_schema_extra))


def safety_overrides(params: BaseModel) -> list[str]:
    """The safety fields of validated ``params`` whose value differs from the field's default (sorted).

    Compared after validation, so that a value equal to the default (``0.5`` for ``0.50``, a blank reason that
    the model turns into ``None``) is not an override."""
    model = type(params)
    out = []
    for name in safety_fields(model):
        default = model.model_fields[name].get_default(call_default_factory=True, validated_data={})
        if getattr(params, name) != default:
            out.append(name)
    return sorted(out)


def _reject_subnormal(value: Any) -> Any:
    """Raise for a subnormal float (``5e-324`` passes ``gt=0`` but is no physical quantity), also in lists."""
    if isinstance(value, float) and value != 0.0 and abs(value) < sys.float_info.min:
        raise ValueError(f"{value!r} is a subnormal number: not a physical quantity")
    if isinstance(value, (list, tuple)):
        for v in value:
            _reject_subnormal(v)
    return value


def _mentions(annotation: Any, kinds: tuple[type, ...]) -> bool:
    """Whether a type annotation is, or contains (unions, lists, tuples), one of ``kinds``."""
    if annotation in kinds:
        return True
    return any(_mentions(a, kinds) for a in typing.get_args(annotation))


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    return isinstance(value, (list, tuple)) and any(_has_bool(v) for v in value)


class FiniteModel(BaseModel):
    """Floats are finite (no NaN or Infinity, ``allow_inf_nan=False``) and never subnormal, in every field;
    and a boolean is not a number (pydantic's lax mode reads ``true`` as 1.0: a 1 W maximal work rate)."""

    model_config = ConfigDict(allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_as_number(cls, v: Any, info: ValidationInfo) -> Any:
        if _has_bool(v) and info.field_name is not None:
            annotation = cls.model_fields[info.field_name].annotation
            if _mentions(annotation, (int, float)) and not _mentions(annotation, (bool,)):
                raise ValueError("a boolean is not a number")
        return v

    @field_validator("*", mode="after")
    @classmethod
    def _no_subnormal(cls, v: Any) -> Any:
        return _reject_subnormal(v)


class ProtocolParams(FiniteModel):
    """Base of every protocol's parameter model: unknown fields are rejected, values validated on assignment,
    floats finite and normal (:class:`FiniteModel`)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


P = TypeVar("P", bound=ProtocolParams)


class ProtocolResults(BaseModel):
    """Base of every protocol's results model (what ``ProtocolDefinition.compute`` returns).

    Stored as its JSON (``model_dump(mode="json")``); NaN and infinities are not JSON, so a value that cannot be
    computed is ``None``.  ``sim_truth`` is the clearly labelled block computed from what a simulated station
    exposed (``None`` on a real station), in the JSON under the name the API contract gives it,
    ``simulator_truth`` (``../shared/API_CONTRACT.md``, "Results"); ``partial`` marks a session that did not
    complete."""

    model_config = ConfigDict(extra="forbid", serialize_by_alias=True, validate_by_name=True,
                              validate_by_alias=True)

    partial: bool = False
    sim_truth: dict[str, Any] | None = Field(None, alias=SIM_TRUTH_KEY)


@dataclass(frozen=True, slots=True)
class Phase:
    """One phase.  ``duration_s = None`` means it ends only by a manual advance (or the protocol ending it).

    ``patient_view`` tells the patient display what to show: ``"target"`` (target and estimate),
    ``"phase"`` (phase name and guidance only), ``"relax"`` (hidden: the patient must not see feedback).
    ``kind`` is what the phase does (``"tare"``, ``"rest"``, ``"walk"``, ``"passive"``, ``"active"``,
    ``"prbs"``, ``"control"``, ...), ``role`` its place in the design (``"A1"``, ``"B"``, ``"A2"`` of an A-B-A
    trial; ``None`` when it has none) and ``guide`` who or what guides it (``"therapist"``, ``"trainer"``,
    ``"none"``; ``None``: not applicable).  They are stored with the start document, so that results read the
    phases that ran from the record rather than from today's code.
    """

    name: str
    title: str
    duration_s: float | None
    patient_view: str = "phase"
    manual_advance: bool = True
    kind: str = "work"
    role: str | None = None
    guide: str | None = None


class SetpointRejected(ValueError):
    """A live set point the protocol does not accept: an unknown name, or a value outside its bounds (the API's
    422, located at ``field``: ``"name"`` or ``"value"``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


@dataclass(frozen=True, slots=True)
class SetPoint:
    """A value a person may change while the protocol runs (a clinician's live "throttle": the FES trike's
    cadence reference, thesis 3.3.3), with its unit, bounds and the value it starts at.

    Declared by the definition for given parameters (``ProtocolDefinition.setpoints``), so the web process can
    check a request without the run (a realtime session's run lives in its own process); the runner checks
    again and hands an accepted value to the run's ``on_setpoint`` at its next tick."""

    name: str
    title: str
    unit: str
    low: float
    high: float
    initial: float

    def describe(self, value: float | None = None) -> dict[str, Any]:
        """The JSON of the declaration (live frames, ``GET /protocols``), with the current ``value``."""
        return {"name": self.name, "title": self.title, "unit": self.unit, "low": self.low, "high": self.high,
                "initial": self.initial, "value": self.initial if value is None else value}


def check_setpoint(declared: Sequence[SetPoint], name: str, value: float) -> SetPoint:
    """The declaration ``name`` refers to, when ``value`` is within its bounds; else :class:`SetpointRejected`
    naming what is wrong (an unknown name lists the accepted ones)."""
    by_name = {s.name: s for s in declared}
    sp = by_name.get(name)
    if sp is None:
        accepted = ", ".join(sorted(by_name)) or "none with these parameters"
        raise SetpointRejected("name", f"no live set point {name!r} (accepted: {accepted})")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SetpointRejected("value", f"{name} must be a finite number")
    if not sp.low <= value <= sp.high:
        raise SetpointRejected("value", f"{name} must be within {sp.low:g}-{sp.high:g} {sp.unit} (got {value:g})")
    return sp


@dataclass(frozen=True, slots=True)
class Task:
    """A periodic job at a rate that divides the control rate (multi-rate scheduling)."""

    name: str
    rate_hz: float
    run: Callable[[float, "RunContext"], None]


class RunContext(Protocol):
    """What a protocol may do while it runs (implemented by the runner)."""

    session_id: int
    t_s: float
    phase_elapsed_s: float
    patient: Mapping[str, Any]
    seed: int
    #: the simulated station's hooks (a virtual therapist, the simulated person's truth), typed; ``None`` on a
    #: real station, so a protocol says plainly what it does without them
    sim: SimHooks | None

    def record(self, stream: str, t_s: float, values: Mapping[str, float]) -> None: ...

    def event(self, kind: str, message: str, data: Mapping[str, Any] | None = None) -> None: ...

    def alarm(self, level: str, code: str, message: str) -> None: ...

    def end_phase(self, reason: str) -> None: ...

    def request_pause(self, reason: str) -> None:
        """Pause the session (a suspender: a signal left its band); it stays paused until a person resumes."""
        ...

    @property
    def phase(self) -> Phase | None:
        """The phase running now (read-only: a protocol ends one with :meth:`end_phase`)."""
        ...

    @property
    def realtime(self) -> bool:
        """True under RealClock (a person may be watching live), False in fast simulated time."""
        ...

    def fault(self, message: str) -> None: ...

    def set_live(self, key: str, value: Any) -> None: ...

    def engage(self, controller: str, law: "ControlLaw") -> None:
        """Engage ``law`` in the controller slot ``controller`` (declared in ``components()``): the runner steps
        it from the next tick on, writes its claimed actuators and records its terms."""
        ...

    def disengage(self, controller: str) -> None:
        """Take the law out of its slot: its actuators get their safe value from the next tick on."""
        ...

    def estimate(self, name: str) -> Mapping[str, float]:
        """The newest output of the estimator ``name`` (empty before its first)."""
        ...

    def design(self, name: str, fn: Callable[..., T], *args: Any, needed_by: str | None = None,
               isolate: bool = False) -> "Future[T]":
        """A design or fit step: ``fn(*args)`` off the loop thread (as :meth:`offload`), recorded as a ``design``
        event with its duration.  ``needed_by``: the phase that needs the result; the phase before it does not
        end until the step is done (a step that takes too long faults the session).  ``isolate``: under
        RealClock in the session's design process instead of a thread (no GIL shared with the loop; ``fn``
        module-level, ``args`` small and picklable; set ``design_process = True`` on the run)."""
        ...

    def offload(self, fn: Callable[..., T], *args: Any) -> "Future[T]":
        """Run a long computation (a model fit) without stalling the control loop.

        RealClock: in a worker thread that hands the GIL to the loop whenever it wakes, so no tick waits for it;
        SimClock: at once, so a simulated run stays deterministic.  Poll ``future.done()`` from ``step`` or
        ``phase_may_end``."""
        ...


class ProtocolRun(Generic[P]):
    """One run of a protocol, generic over its params model (``class AbaGaitRun(ProtocolRun[AbaGaitParams])``).
    Override what you need; the defaults do nothing.

    ``results`` is the old way to give results (from the run's in-memory copies); a protocol that implements
    ``ProtocolDefinition.compute`` does not override it."""

    #: the base (fastest) control rate; streams are read and commands written at this rate
    control_rate_hz: float = 100.0
    #: True: the run's isolated design steps (``ctx.design(..., isolate=True)``) need a design process; the runner
    #: starts it with a RealClock session, so that its imports are done before the first design
    design_process: bool = False

    def derived_streams(self) -> Sequence[StreamSpec]:
        """Channels the protocol records itself (estimates, references, controller terms)."""
        return ()

    def components(self) -> "Components":
        """The controllers (with the actuators they claim), estimators and suspenders the runner owns for this
        run (``backend.domain.runner.components``).  Default: none."""
        from backend.domain.runner.components import Components

        return Components()

    def tasks(self) -> Sequence[Task]:
        return ()

    def on_start(self, ctx: RunContext) -> None: ...

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None: ...

    def patient_limits(self) -> Sequence[PatientLimit]:
        """What the actuators may exert on this patient (the supervisor's force governor applies them to every
        command); asked at the start and at every phase start.  Default: none beyond the devices' ceilings."""
        return ()

    def advance_refusal(self, phase: Phase, next_phase: Phase | None, ctx: RunContext) -> str | None:
        """Why a person's "next phase" must be refused now (the API answers 409 with it), or None."""
        return None

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        """Asked every tick once the phase is due to end (duration reached, ``end_phase``, or advanced by a
        person); False holds the phase on (e.g. until an offloaded calibration is done).  The protocol bounds the
        hold itself (``ctx.fault`` when its computation does not finish)."""
        return True

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None: ...

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        return {}

    def on_setpoint(self, name: str, value: float, ctx: RunContext) -> None:
        """A person set the live set point ``name`` (declared by ``ProtocolDefinition.setpoints`` and checked
        against its bounds) to ``value``; called by the runner at the first tick after the command, on the loop
        thread, in the running or paused state.  Default: nothing (a protocol that declares none never gets
        one)."""

    def on_pause(self, ctx: RunContext) -> None: ...

    def on_resume(self, ctx: RunContext) -> None: ...

    def on_stop(self, ctx: RunContext, state: str) -> None: ...

    def results(self, ctx: RunContext) -> dict[str, Any]:
        return {}


class ProtocolDefinition(ABC, Generic[P]):
    """A protocol kind, generic over its params model ``P``.  Subclasses set the class attributes and implement
    ``phases``, ``create_run`` and (new protocols) ``compute``."""

    id: ClassVar[str]
    title: ClassVar[str]
    description: ClassVar[str] = ""
    #: station kinds this protocol can run on (``None``: any)
    stations: ClassVar[tuple[str, ...] | None] = None
    Params: type[P]
    #: the results model ``compute`` returns (``None``: the protocol still gives results from its run)
    Results: ClassVar[type[ProtocolResults] | None] = None
    #: version of the analysis; a re-analysis stores it with the new results version
    analysis_version: ClassVar[int] = 1

    @property
    def clinician_only_params(self) -> tuple[str, ...]:
        """Parameters only a clinician (or admin) may set to a non-default value: the params model's safety
        fields (:func:`safety_fields`), e.g. a force limit or a safety override with its reason (audited with
        the session's creation event)."""
        return safety_fields(self.Params)

    @abstractmethod
    def phases(self, params: P) -> list[Phase]:
        """The phases of a run with these parameters, in order."""

    @abstractmethod
    def create_run(self, params: P, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun[P]:
        """A fresh run object for one session."""

    def compute(self, record: "RunRecord") -> ProtocolResults | None:
        """The results of a recorded run: a pure function of ``record`` (same record, same results, bit for
        bit), used at live completion and by re-analysis.  ``None``: this protocol still gives its results from
        its run (``ProtocolRun.results``) and cannot be re-analysed."""
        return None

    def setpoints(self, params: P) -> Sequence[SetPoint]:
        """The live set points a run with these parameters accepts (``POST /sessions/{id}/setpoint``); a
        function of the parameters alone, so it can be checked where the run is not (the web process of a
        realtime session).  Default: none."""
        return ()

    def check_patient(self, params: P, patient: Mapping[str, Any]) -> None:
        """Raise ValueError when the patient record lacks what this protocol needs (checked at creation).

        An optional hook, not abstract: by default every patient record is accepted."""

    def parse_params(self, raw: Mapping[str, Any] | None) -> P:
        return self.Params.model_validate(dict(raw or {}))

    def params_schema(self) -> dict[str, Any]:
        return self.Params.model_json_schema()

    def check_station(self, station: StationInfo) -> None:
        """Raise ValueError when the station lacks what this protocol needs."""
        if self.stations is not None and station.name not in self.stations:
            raise ValueError(f"protocol {self.id} needs a station of kind {self.stations}, got {station.name}")


@dataclass
class ProtocolRegistry:
    protocols: dict[str, ProtocolDefinition[Any]] = field(default_factory=dict)

    def register(self, definition: ProtocolDefinition[Any]) -> ProtocolDefinition[Any]:
        if definition.id in self.protocols:
            raise ValueError(f"protocol {definition.id!r} registered twice")
        self.protocols[definition.id] = definition
        return definition

    def get(self, protocol_id: str) -> ProtocolDefinition[Any]:
        try:
            return self.protocols[protocol_id]
        except KeyError:
            raise KeyError(f"unknown protocol {protocol_id!r}") from None

    def all(self) -> list[ProtocolDefinition[Any]]:
        return [self.protocols[k] for k in sorted(self.protocols)]

"""A station made of several stations (e.g. the gait orthosis plus the gas analyser of thesis 5.3.1).

``CompositeStation(name, title, parts)`` merges the parts' ``info`` (streams and actuators; a name used by two
parts is an error, so that every sample and command has one owner), and dispatches:

- ``start``/``read``/``write``/``safe``/``stop`` to every part, in the order given.  The order matters for
  coupled simulators: a part whose physics depends on another (the gas analyser needs the orthosis subject's
  actual work rate) comes after it, so that within one ``read`` it sees the other part already advanced to
  ``t_s``.  ``read`` returns all parts' new samples in time order; ``write`` gives each part only the commands
  of its own actuators (an empty mapping if none, so that every part is written every period);
- ``safe`` and ``stop`` reach every part even if one raises (the first error is re-raised afterwards);
- ``inject_fault(stream, kind)`` and ``clear_fault(stream)`` go to the part owning the stream;
- ``truth()`` is ``{part name: part.truth()}`` for the parts that have one;
- ``sim`` (the typed hooks a protocol reaches as ``RunContext.sim``, ``backend.domain.devices.sim_hooks``) merges
  the parts' own ``sim``: ``truth()`` and ``truth_now()`` are keyed by part name, the therapist and ``rest`` are
  the one part's that has them (``None`` when no part is simulated: a composite of real devices);
- any other attribute (``show_target``, ``set_walking``, ...) is looked up on the parts: if exactly one part
  has it, that part's attribute is returned; if several do, an ``AttributeError`` names them (use
  ``part(name)``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from backend.domain.devices.base import Sample, Station, StationInfo
from backend.domain.devices.sim_hooks import SimHooks, station_sim


class CompositeStation:
    def __init__(self, name: str, title: str, parts: Sequence[Station]) -> None:
        if not parts:
            raise ValueError("a composite station needs at least one part")
        self.parts: tuple[Station, ...] = tuple(parts)
        names = [p.info.name for p in self.parts]
        if len(set(names)) != len(names):
            raise ValueError(f"parts must have distinct names, got {names}")
        self._stream_owner: dict[str, Station] = {}
        self._actuator_owner: dict[str, Station] = {}
        streams = []
        actuators = []
        for p in self.parts:
            for s in p.info.streams:
                if s.name in self._stream_owner:
                    raise ValueError(f"stream {s.name!r} offered by two parts")
                self._stream_owner[s.name] = p
                streams.append(s)
            for a in p.info.actuators:
                if a.name in self._actuator_owner:
                    raise ValueError(f"actuator {a.name!r} offered by two parts")
                self._actuator_owner[a.name] = p
                actuators.append(a)
        self.info = StationInfo(name=name, title=title, streams=tuple(streams), actuators=tuple(actuators))
        self.sim: SimHooks | None = _merged_sim(self.parts)

    def part(self, name: str) -> Station:
        for p in self.parts:
            if p.info.name == name:
                return p
        raise KeyError(name)

    # -- Station Protocol -------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        for p in self.parts:
            p.start(t_s)

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        out: list[Sample] = []
        for p in self.parts:
            out.extend(p.read(t_s, period_s))
        out.sort(key=lambda s: s.t_s)
        return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        unknown = [k for k in commands if k not in self._actuator_owner]
        if unknown:
            raise ValueError(f"unknown actuator(s) {sorted(unknown)} for station {self.info.name}")
        for p in self.parts:
            own = {k: v for k, v in commands.items() if self._actuator_owner[k] is p}
            p.write(t_s, period_s, own)

    def _all(self, method: str) -> None:
        first: BaseException | None = None
        for p in self.parts:
            try:
                getattr(p, method)()
            except BaseException as exc:  # noqa: BLE001  every part must be reached; the first error is re-raised
                if first is None:
                    first = exc
        if first is not None:
            raise first

    def safe(self) -> None:
        self._all("safe")

    def stop(self) -> None:
        self._all("stop")

    # -- test hooks --------------------------------------------------------------------------------------
    def inject_fault(self, stream_name: str, kind: str | None) -> None:
        try:
            owner = self._stream_owner[stream_name]
        except KeyError:
            raise KeyError(f"no stream {stream_name!r} in {self.info.name}") from None
        owner.inject_fault(stream_name, kind)  # type: ignore[attr-defined]

    def clear_fault(self, stream_name: str) -> None:
        self.inject_fault(stream_name, None)

    def truth(self) -> dict[str, Any]:
        return {p.info.name: p.truth() for p in self.parts if callable(getattr(p, "truth", None))}  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name in ("parts", "info"):
            raise AttributeError(name)
        owners = [p for p in self.parts if hasattr(p, name)]
        if len(owners) == 1:
            return getattr(owners[0], name)
        if not owners:
            raise AttributeError(f"no part of {self.info.name} has {name!r}")
        raise AttributeError(
            f"{name!r} is offered by several parts ({[p.info.name for p in owners]}): use .part(name).{name}"
        )


def _merged_sim(parts: Sequence[Station]) -> SimHooks | None:
    """The parts' :class:`SimHooks` merged (see the module docstring); None when no part has any."""
    sims = {p.info.name: sim for p in parts if (sim := station_sim(p)) is not None}
    if not sims:
        return None
    therapists = [s.therapist for s in sims.values() if s.therapist is not None]
    rests = [s.rest for s in sims.values() if s.rest is not None]
    nows = {name: s.truth_now for name, s in sims.items() if s.truth_now is not None}
    if len(therapists) > 1 or len(rests) > 1:
        raise ValueError("two parts of a composite station simulate a therapist or a rest")

    def truth() -> dict[str, Any]:
        return {name: s.truth() for name, s in sims.items()}

    def truth_now() -> dict[str, Any]:
        return {name: fn() for name, fn in nows.items()}

    return SimHooks(truth=truth, truth_now=truth_now if nows else None,
                    therapist=therapists[0] if therapists else None, rest=rests[0] if rests else None)

"""The recorded run: what a protocol's results are computed from (issue 12, "results as a pure function").

A :class:`RunRecord` holds everything a session stored: every stream's samples (float64, exactly as recorded),
the events the runner emitted during the run, the phases that ran, the parameters, the patient record as it was at
the start, the station, and what a simulated station exposed about its own truth.  ``compute(record)`` of a
protocol (``ProtocolDefinition.compute``) reads nothing else, so the same function serves

* live completion: the runner builds the record in memory from the documents it emits (:class:`RecordBuilder`);
* re-analysis of a stored session: ``backend.storage.record_store.load_record`` rebuilds it from the database;
* offline analysis (an uploaded recording turned into a record).

Both ways give bit-identical inputs: samples are the same float64 values (packed little-endian in storage), and
event data goes through a JSON round trip in the builder too, as it does on its way to the database.  Events
without a session time (``t_s is None``: written by the service after the run, e.g. "patient record updated") are
not part of the record.
"""

from __future__ import annotations

import json
import math
from array import array
from dataclasses import dataclass, field
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from backend.domain.runner.documents import ChannelInfo, Chunk, Document, EventDoc, RunStart

#: version of the record's layout (stored with each results version, so that an old result says what it read)
RECORD_FORMAT = 1


@dataclass(frozen=True)
class StreamRecord:
    """One stream's recorded samples: ``t_s`` (n), ``values`` (n x channels, NaN = missing)."""

    name: str
    channels: tuple[ChannelInfo, ...]
    t_s: np.ndarray
    values: np.ndarray

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.channels)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def column(self, name: str) -> np.ndarray:
        """The samples of channel ``name`` (a view; KeyError for an unknown channel)."""
        for i, c in enumerate(self.channels):
            if c.name == name:
                return self.values[:, i]
        raise KeyError(f"stream {self.name} has no channel {name!r}")

    def window(self, t0_s: float, t1_s: float) -> "StreamRecord":
        """The samples with ``t0_s <= t < t1_s`` (times are non-decreasing within a stream)."""
        i0, i1 = np.searchsorted(self.t_s, [t0_s, t1_s], side="left")
        return StreamRecord(self.name, self.channels, self.t_s[i0:i1], self.values[i0:i1])

    def rows(self) -> Iterator[tuple[float, dict[str, float]]]:
        """``(t, {channel: value})`` per sample, NaN (missing) channels left out: a sample as the protocol saw it."""
        names = self.names
        for t, row in zip(self.t_s.tolist(), self.values.tolist()):
            yield t, {n: v for n, v in zip(names, row) if not math.isnan(v)}


@dataclass(frozen=True)
class EventRecord:
    t_s: float
    kind: str
    message: str
    data: dict[str, Any]
    user_id: int | None = None


@dataclass(frozen=True)
class PhaseRecord:
    """A phase that ran: its index in the plan, name, session times it started and ended (``t_end_s`` None:
    the session ended inside it), and why it ended."""

    index: int
    name: str
    t_start_s: float
    t_end_s: float | None
    end_reason: str | None


@dataclass(frozen=True)
class RunRecord:
    """Everything a session recorded (see the module docstring)."""

    session_id: int
    protocol: str
    params: dict[str, Any]
    patient: dict[str, Any]
    station: str
    seed: int
    control_rate_hz: float
    #: the planned phases as the start document listed them (``dataclasses.asdict`` of each ``Phase``)
    plan: tuple[dict[str, Any], ...]
    state: str
    reason: str | None
    end_t_s: float
    streams: Mapping[str, StreamRecord]
    events: tuple[EventRecord, ...]
    #: what a simulated station exposed about itself at the end (``sim.truth()``); None on a real station
    sim_truth: dict[str, Any] | None = None
    format: int = RECORD_FORMAT

    def stream(self, name: str) -> StreamRecord:
        try:
            return self.streams[name]
        except KeyError:
            raise KeyError(f"the record has no stream {name!r} (has {sorted(self.streams)})") from None

    def has(self, stream: str) -> bool:
        return stream in self.streams and len(self.streams[stream]) > 0

    def events_of(self, *kinds: str) -> list[EventRecord]:
        return [e for e in self.events if e.kind in kinds]

    @property
    def phases(self) -> list[PhaseRecord]:
        """The phases that ran, from the runner's ``phase`` events (started / ended)."""
        out: list[PhaseRecord] = []
        open_: dict[str, Any] | None = None
        for e in self.events:
            if e.kind != "phase":
                continue
            name = e.data.get("phase")
            if "index" in e.data:  # "phase X started"
                open_ = {"index": int(e.data["index"]), "name": name, "t0": e.t_s}
            elif open_ is not None and name == open_["name"]:  # "phase X ended: reason"
                reason = e.data.get("reason")
                if reason is None and ": " in e.message:
                    reason = e.message.split(": ", 1)[1]
                out.append(PhaseRecord(open_["index"], str(name), open_["t0"], e.t_s, reason))
                open_ = None
        if open_ is not None:
            out.append(PhaseRecord(open_["index"], str(open_["name"]), open_["t0"], None, None))
        return out

    def phase(self, name: str) -> PhaseRecord | None:
        """The last run of phase ``name`` (None: it did not run)."""
        found = [p for p in self.phases if p.name == name]
        return found[-1] if found else None

    @property
    def completed(self) -> bool:
        return self.state == "completed"

    # -- what the protocol was given while it ran ---------------------------------------------------------
    def running(self, phase: str) -> tuple[list[tuple[float, float]], float]:
        """The tick intervals ``[a, b)`` in which the (last) run of ``phase`` ran, pauses cut out, and how long it
        ran (s): the runner's own count (the ``elapsed_s`` of the phase's end event) when it ended, else the
        intervals' length.  ``([], 0.0)`` when the phase did not run.

        Pause and resume take effect at the start of their tick (the runner's ``command`` events), and the session
        end closes a phase the session ended inside.  With :meth:`delivered` this gives the samples a protocol's
        ``step`` was handed in a phase (e.g. ``device_check``'s per-phase rates and dropouts)."""
        p = self.phase(phase)
        if p is None:
            return [], 0.0
        t_end = p.t_end_s if p.t_end_s is not None else self.end_t_s
        out: list[tuple[float, float]] = []
        a: float | None = p.t_start_s
        for e in self.events_of("command"):
            if e.t_s < p.t_start_s:
                continue  # a pause and resume before the phase started
            if e.message == "pause" and a is not None and e.t_s < t_end:
                out.append((a, max(a, e.t_s)))
                a = None
            elif e.message == "resume" and a is None:
                a = e.t_s
        if a is not None and a < t_end:
            out.append((a, t_end))
        ended = [e for e in self.events_of("phase") if e.data.get("phase") == phase and "elapsed_s" in e.data]
        ran_s = float(ended[-1].data["elapsed_s"]) if p.t_end_s is not None and ended else sum(b - a for a, b in out)
        return out, ran_s

    def delivered(self, stream: str, intervals: Sequence[tuple[float, float]]) -> np.ndarray:
        """Which samples of ``stream`` the protocol was given in ``intervals`` (a boolean mask over the stream's
        rows), as the runner hands them over: the tick at ``k / control_rate_hz`` delivers the samples timed after
        the previous tick and up to itself (a sample whose jittered time stamp falls before the tick boundary its
        nominal time follows is counted one tick early)."""
        t = self.stream(stream).t_s
        tick = np.ceil(t * self.control_rate_hz - 1e-6) / self.control_rate_hz
        mask = np.zeros(len(t), dtype=bool)
        for a, b in intervals:
            mask |= (tick >= a - 1e-9) & (tick < b - 1e-9)
        return mask

    def delivered_in(self, stream: str, phase: str) -> np.ndarray:
        """The samples of ``stream`` delivered while ``phase`` ran, pauses cut out (:meth:`running`)."""
        return self.delivered(stream, self.running(phase)[0])


def json_roundtrip(data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` as it comes back from the database's JSON column (tuples become lists, numpy scalars numbers)."""
    return json.loads(json.dumps(data, default=_jsonable, allow_nan=True))


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def stream_record(channels: Sequence[ChannelInfo], t: Sequence[float] | np.ndarray,
                  values: Sequence[float] | np.ndarray, name: str | None = None) -> StreamRecord:
    """A :class:`StreamRecord` from flat row-major ``values`` (as chunks carry them)."""
    chans = tuple(sorted(channels, key=lambda c: c.column))
    t_arr = np.asarray(t, dtype=np.float64)
    v_arr = np.asarray(values, dtype=np.float64).reshape(len(t_arr), len(chans))
    return StreamRecord(name or (chans[0].stream if chans else ""), chans, t_arr, v_arr)


@dataclass
class RecordBuilder:
    """A subscriber that keeps, in memory, what the recorder stores: the run's record as it is being made.

    The runner feeds it every document it emits; :meth:`build` then gives the :class:`RunRecord` that
    ``load_record`` would read back from the database (params, patient, station and seed as the start document
    carries them, already through the JSON round trip)."""

    session_id: int
    _start: RunStart | None = None
    _t: dict[str, array] = field(default_factory=dict)
    _v: dict[str, array] = field(default_factory=dict)
    _events: list[EventRecord] = field(default_factory=list)

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, Chunk):
            self._t.setdefault(doc.stream, array("d")).extend(doc.t_s)
            self._v.setdefault(doc.stream, array("d")).extend(doc.values)
        elif isinstance(doc, EventDoc):
            if doc.t_s is not None:
                self._events.append(EventRecord(float(doc.t_s), doc.kind, doc.message, json_roundtrip(doc.data),
                                                doc.user_id))
        elif isinstance(doc, RunStart):
            self._start = doc

    def build(self, state: str, reason: str | None, end_t_s: float,
              sim_truth: Mapping[str, Any] | None = None) -> RunRecord:
        start = self._start
        if start is None:
            raise RuntimeError("no start document: the run never started")
        by_stream: dict[str, list[ChannelInfo]] = {}
        for c in start.channels:
            by_stream.setdefault(c.stream, []).append(c)
        streams = {
            name: stream_record(chans, np.frombuffer(self._t.get(name, array("d")), dtype=np.float64).copy(),
                                np.frombuffer(self._v.get(name, array("d")), dtype=np.float64).copy(), name)
            for name, chans in by_stream.items()
        }
        return RunRecord(
            session_id=self.session_id, protocol=start.protocol, params=start.params, patient=start.patient,
            station=start.station, seed=start.seed,
            control_rate_hz=start.control_rate_hz, plan=tuple(json_roundtrip({"p": start.phases})["p"]),
            state=state, reason=reason, end_t_s=end_t_s, streams=streams, events=tuple(self._events),
            sim_truth=json_roundtrip(sim_truth) if sim_truth is not None else None,
        )

"""The session runner: a multi-rate loop ``read -> estimate -> control -> write -> record`` on an injected clock.

One runner drives one session on one station, in its own thread (never the asyncio loop).  Each control tick
at session time ``t = k / control_rate_hz``:

1. apply queued user commands (pause, resume, advance, abort, a live set point) and the e-stop flag;
2. ``station.read`` -> new samples; the safety supervisor checks ranges and watchdogs;
3. if running: the protocol's ``step`` (estimation and control) and its slower tasks (multi-rate, by integer
   decimation of the control rate); if paused or faulted: safe commands;
4. every command through ``SafetySupervisor.limit``, then ``station.write``;
5. samples and derived channels buffered; chunks are emitted to subscribers every batch window, live frames at
   most ``live_fps`` times per wall second.

A phase due to end (duration, the protocol's ``end_phase``, or a person's advance) ends at the first tick at which
the protocol's ``phase_may_end`` agrees; long computations (model fits) go to ``offload``, a worker thread
under RealClock
(at the loop's own real-time priority, see ``_worker_priority``), so no tick waits for them.

Patient limits: the protocol may declare them (``patient_limits()`` on its run, asked at the start and at
every phase start); the supervisor's force governor applies them to every command (``force_governor``), and
what it did is recorded per tick as the ``governor`` stream (fraction of each command let through), a
``governor`` event per engagement and ``force_governor`` in the results.  A protocol may refuse a person's
"next phase" while the next phase cannot start safely (``advance_refusal(phase, next_phase, ctx)`` on its run
returns the reason): the command then raises :class:`CommandRefused` (the API's 409) and the reason is shown
live.

Live set points: a person changes a value the protocol declares (``definition.setpoints(params)``: the FES
trike's cadence reference in its "throttle" mode) with ``command("setpoint", user, setpoint=name, value=...)``; the
value is checked against its bounds in the caller's thread (:class:`SetpointRejected`, the API's 422), queued,
and handed to the run's ``on_setpoint`` at the next tick, on the loop thread, recorded as a ``command`` event
with the user; the current values are in every live frame (``live.setpoints``).

E-stop acts twice: the caller's thread calls ``station.safe()`` at once, and the loop, at its next tick (within one
control period), writes safe commands and ends the session ``aborted`` with reason ``estop``.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import struct
import threading
import time
from array import array
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict
from operator import itemgetter
from typing import Any, Callable, Mapping, Sequence, TypeVar

from backend.domain.devices.base import DeviceError, Sample, Station, StreamSpec
from backend.domain.devices.sim_hooks import SimHooks, station_sim
from backend.domain.protocols.base import (
    Phase,
    ProtocolDefinition,
    ProtocolParams,
    ProtocolRun,
    SetPoint,
    Task,
    check_setpoint,
)
from backend.domain.runner.clocks import Clock
from backend.domain.runner.design_worker import DesignProcess
from backend.domain.runner.components import ControlLaw, ControllerSlot, EstimatorSlot, Suspender, check_claims
from backend.domain.runner.documents import (
    ChannelInfo,
    Chunk,
    Document,
    EventDoc,
    LiveDoc,
    ProtocolLive,
    RunStart,
    RunStop,
    StateDoc,
    Subscriber,
)
from backend.domain.runner.force_governor import admitted_channels
from backend.domain.runner.lifecycle import LifecycleError, SessionState, check
from backend.domain.runner.loop_guard import loop_ended, loop_thread, offloaded
from backend.domain.runner.record import RecordBuilder, RunRecord, json_roundtrip
from backend.domain.runner.supervisor import Fault, SafetySupervisor
from backend.domain.runner.timing import loop_timing

log = logging.getLogger(__name__)
T = TypeVar("T")

#: most points per channel in one live frame (the dashboard's charts need no more at 30 frames/s)
LIVE_POINTS_PER_FRAME = 64
#: a due live frame waits for a tick that read samples at most this fraction of the live period (wall time): a
#: frame made on a tick without any holds samples up to a stream period old (issue 19, sensor-to-socket); a station
#: whose streams are slower than the live rate, or that stopped sending, still gets 2/3 of its frames or more
LIVE_SAMPLE_WAIT_PERIODS = 0.5
#: streams with more channels than this publish only their newest values in live frames
LIVE_SERIES_MAX_CHANNELS = 16
#: the station's per-stream health (``station.live_health()``) goes out in a live frame at most this often (wall s)
LIVE_HEALTH_PERIOD_S = 1.0
#: a RealClock tick this late is reported as a "timing" event (at most one per STALL_EVENT_EVERY_S of session time);
#: every tick's lateness is summarised in the results' ``loop_timing``
STALL_EVENT_S = 0.010
STALL_EVENT_EVERY_S = 10.0


#: the governor counts as engaged on a tick that let less than this fraction of a command through
GOVERNOR_ENGAGED = 0.999
#: an engagement ends after this long without the governor reducing the command (session time)
GOVERNOR_RELEASE_S = 1.0
#: a new engagement raises an alarm if the last alarm for that actuator is older than this (else an event)
GOVERNOR_ALARM_EVERY_S = 30.0
#: a design step (``ctx.design``) that holds its phase longer than this (session time) faults the session
DESIGN_TIMEOUT_S = 60.0
#: a SimClock session without a maximal duration gets this many times its planned duration (+ 10 min), a phase
#: that ends only by a person counting SIM_MANUAL_PHASE_S
SIM_MAX_DURATION_FACTOR = 3.0
SIM_MANUAL_PHASE_S = 600.0


class StationLatched(Exception):
    """The station's supervisor holds a latched fault or e-stop: a person must re-arm it first."""


class CommandRefused(LifecycleError):
    """The protocol refuses a command the state would allow (e.g. "next phase" into B before the calibration B
    needs is done); the message says why (the API answers 409 with it)."""

    def __init__(self, command: str, state: SessionState, reason: str) -> None:
        Exception.__init__(self, reason)
        self.command = command
        self.state = state
        self.reason = reason


def _row_getter(names: tuple[str, ...]) -> Callable[[Mapping[str, float]], tuple[float, ...]]:
    """``lambda values: tuple(values[n] for n in names)``, in C where it can be (``itemgetter``)."""
    if len(names) > 1:
        return itemgetter(*names)
    if len(names) == 1:
        name = names[0]
        return lambda values: (values[name],)
    return lambda values: ()


class _StreamBuffer:
    __slots__ = ("spec", "columns", "order", "t", "v", "n_channels", "live_t", "live_v", "live_series", "live",
                 "_row", "_pack")

    def __init__(self, spec: StreamSpec, live: bool = True) -> None:
        self.spec = spec
        self.columns = {c.name: i for i, c in enumerate(spec.channels)}
        self.order = tuple(self.columns)
        self.n_channels = len(spec.channels)
        self.t = array("d")
        self.v = array("d")
        self.live_t = array("d")
        self.live_v = array("d")
        #: wide streams (motion capture: 48 channels) send only their newest values live, no series
        self.live_series = self.n_channels <= LIVE_SERIES_MAX_CHANNELS
        #: whether live frames are made at all (no: ``live_fps`` 0, nobody watches; nothing is kept for them)
        self.live = live
        #: every channel's value of a mapping as a tuple in the spec's order, looked up in C (KeyError if one is
        #: missing), and the tuple as the bytes of its doubles: ``array.frombytes`` of them is ~4x cheaper than
        #: ``array.extend`` of the floats (48 motion-capture channels: 1.3 against 5 us), the same bits
        self._row = _row_getter(self.order)
        self._pack = struct.Struct(f"{self.n_channels}d").pack

    def add(self, t_s: float, values: Mapping[str, float]) -> None:
        """One sample; a channel it lacks is NaN, a name that is no channel is not recorded."""
        row: Any = None
        if len(values) >= self.n_channels:  # (fewer names: some channel is missing, no KeyError raised for it)
            try:
                row = self._row(values)
            except KeyError:
                pass
        if row is None:  # some channel missing: NaN there
            full = [math.nan] * self.n_channels
            cols = self.columns
            for name, value in values.items():
                i = cols.get(name)
                if i is not None:
                    full[i] = value
            row = full
        self.t.append(t_s)
        self.v.frombytes(self._pack(*row))
        if self.live:
            self._add_live(t_s, row)

    def add_row(self, t_s: float, row: Any) -> None:
        """A sample's values already in the spec's channel order (every channel)."""
        self.t.append(t_s)
        self.v.extend(row)
        if self.live:
            self._add_live(t_s, row)

    def _add_live(self, t_s: float, row: Any) -> None:
        if self.live_series:
            self.live_t.append(t_s)
            self.live_v.extend(row)
        else:  # keep just the newest row
            if len(self.live_t):
                self.live_t[0] = t_s
                self.live_v[:] = array("d", row)
            else:
                self.live_t.append(t_s)
                self.live_v.extend(row)

    def take(self) -> tuple[array, array]:
        t, v = self.t, self.v
        self.t, self.v = array("d"), array("d")
        return t, v

    def take_live(self) -> tuple[array, array]:
        t, v = self.live_t, self.live_v
        self.live_t, self.live_v = array("d"), array("d")
        return t, v


class SessionRunner:
    def __init__(
        self,
        *,
        session_id: int,
        definition: ProtocolDefinition[Any],
        params: ProtocolParams,
        station: Station,
        clock: Clock,
        patient: Mapping[str, Any] | None = None,
        seed: int = 0,
        subscribers: Sequence[Subscriber] = (),
        supervisor: SafetySupervisor | None = None,
        batch_s: float = 0.5,
        live_fps: float = 30.0,
        max_duration_s: float | None = None,
        on_loop_end: Callable[[], None] | None = None,
    ) -> None:
        self.session_id = session_id
        #: called once, in the loop's thread, when the loop has ended and before the results are computed (the
        #: session process leaves its real-time priority there: results can take seconds of CPU)
        self._on_loop_end = on_loop_end
        self.definition = definition
        self.params = params
        self.station = station
        self.clock = clock
        self.patient: Mapping[str, Any] = dict(patient or {})
        self.seed = seed
        #: the simulated station's hooks (RunContext.sim); None on a real station
        self.sim: SimHooks | None = station_sim(station)
        #: the run's record as it is being made (what ``definition.compute`` reads at the end)
        self.recording = RecordBuilder(session_id)
        #: the finished run's record (set when the session ends)
        self.record_data: RunRecord | None = None
        self.subscribers: list[Subscriber] = [self.recording, *subscribers]
        self.phases: list[Phase] = definition.phases(params)
        if not self.phases:
            raise ValueError("a protocol needs at least one phase")
        definition.check_station(station.info)
        self.run: ProtocolRun = definition.create_run(params, station.info, self.patient)
        self.control_rate_hz = float(self.run.control_rate_hz)
        self.period_s = 1.0 / self.control_rate_hz
        self.supervisor = supervisor or SafetySupervisor(station.info, self.period_s)
        self.batch_s = batch_s
        #: live frames at most this often (wall time); live_fps <= 0: none (nobody watches, e.g. the CLI)
        self.live_period_s = 1.0 / live_fps if live_fps > 0 else math.inf
        #: the driver's own per-stream health, read on the loop thread at most every LIVE_HEALTH_PERIOD_S: a
        #: driver offers ``live_health()`` only when it is cheap and cannot block (the LSL station's reads the
        #: counters its inlets keep); ``health()`` may probe, so it is not called here
        self._live_health: Callable[[], Sequence[Any]] | None = getattr(station, "live_health", None)
        self._next_health_wall = 0.0
        if max_duration_s is None and not clock.realtime:
            # a simulated session runs as fast as it can, also while paused (the simulated person goes on): a
            # pause nobody resumes (a suspender past its automatic resumes) must not run on for ever
            max_duration_s = SIM_MAX_DURATION_FACTOR * sum(
                p.duration_s if p.duration_s is not None else SIM_MANUAL_PHASE_S for p in self.phases) + 600.0
        self.max_duration_s = max_duration_s

        self.state = SessionState.CREATED
        self.reason: str | None = None
        self.phase_index = 0
        self.phase_elapsed_s = 0.0
        self.t_s = 0.0
        self.lateness_s = array("d")
        self.results_data: dict[str, Any] | None = None
        self._wall_t0 = time.time()

        self._commands: "queue.SimpleQueue[tuple[str, int | None, dict[str, Any]]]" = queue.SimpleQueue()
        self._estop = threading.Event()
        self._estop_user: int | None = None
        self._end_phase_reason: str | None = None
        #: a phase end waiting for the protocol's ``phase_may_end``: (reason, user id)
        self._pending_end: tuple[str, int | None] | None = None
        self._worker: ThreadPoolExecutor | None = None
        self._designer: DesignProcess | None = None
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        self._state_lock = threading.Lock()
        self._live: dict[str, Any] = {}
        self._alarms: list[dict[str, Any]] = []
        self._tasks: list[tuple[int, Task]] = self._schedule(self.run.tasks())
        #: the live set points this run accepts, and their current values (in every live frame)
        self._setpoints: tuple[SetPoint, ...] = tuple(definition.setpoints(params))
        self._setpoint_values: dict[str, float] = {sp.name: sp.initial for sp in self._setpoints}
        if self._setpoints:
            self._live["setpoints"] = self._setpoints_live()

        # runner-owned components (components.py): claims checked here, i.e. when the session is created
        self.components = self.run.components()
        check_claims(self.components, station.info)
        self._slots: list[tuple[int, ControllerSlot]] = [
            (self._every(f"controller {c.name}", c.rate_hz or self.control_rate_hz), c)
            for c in self.components.controllers]
        self._claimed: dict[str, str] = {a: c.name for c in self.components.controllers for a in c.actuators}
        #: per slot (every, slot, its actuators' safe values, their names): what _step_controllers needs each tick
        self._slot_plan: tuple[tuple[int, ControllerSlot, dict[str, float], frozenset[str]], ...] = tuple(
            (every, c, {a: station.info.actuator(a).safe_value for a in c.actuators}, frozenset(c.actuators))
            for every, c in self._slots)
        self._laws: dict[str, ControlLaw] = {}
        self._law_out: dict[str, dict[str, float]] = {}
        self._estimators: tuple[EstimatorSlot, ...] = self.components.estimators
        self._estimates: dict[str, Mapping[str, float]] = {}
        self._suspenders: tuple[Suspender, ...] = self.components.suspenders
        self._suspender_channels = {s.name: s.signal.split(".", 1) for s in self._suspenders}
        #: who paused the session: "person" (a command) or "suspender" (auto-resume allowed); None: not paused
        self._paused_by: str | None = None
        #: design steps: phase name -> [(step name, future, session time it started)]
        self._designs: dict[str, list[tuple[str, Future[Any], float]]] = {}

        streams = (list(station.info.streams) + list(self.run.derived_streams())
                   + self.components.streams(self.control_rate_hz))
        if station.info.actuators:
            from backend.domain.devices.base import ChannelSpec

            streams.append(
                StreamSpec(
                    "commands",
                    self.control_rate_hz,
                    tuple(ChannelSpec(a.name, a.unit, a.low, a.high, side=a.side, role="command")
                          for a in station.info.actuators),
                )
            )
            governed = self.supervisor.governor.governed
            if governed:
                streams.append(StreamSpec("governor", self.control_rate_hz, tuple(
                    ChannelSpec(name, "fraction", 0.0, 1.0, role="status")
                    for name in admitted_channels(dict.fromkeys(governed, 1.0)))))
        #: force governor: actuator -> open engagement {t0, last_t, lowest}; per actuator totals, alarm times
        self._gov_open: dict[str, dict[str, float]] = {}
        self._gov_totals: dict[str, dict[str, float]] = {}
        self._gov_alarm_t: dict[str, float] = {}
        self._gov_described: dict[str, Any] | None = None
        #: the governed actuators in the order of the ``governor`` stream's channels
        self._gov_order: tuple[str, ...] = tuple(self.supervisor.governor.governed)
        names = [s.name for s in streams]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate stream names {names}")
        live = self.live_period_s != math.inf
        self._buffers: dict[str, _StreamBuffer] = {s.name: _StreamBuffer(s, live) for s in streams}

    # -- scheduling ------------------------------------------------------------------------------------
    def _schedule(self, tasks: Sequence[Task]) -> list[tuple[int, Task]]:
        return [(self._every(f"task {task.name}", task.rate_hz), task) for task in tasks]

    def _every(self, what: str, rate_hz: float) -> int:
        """Ticks between two runs of something at ``rate_hz`` (which must divide the control rate)."""
        ratio = self.control_rate_hz / rate_hz
        every = round(ratio)
        if every < 1 or abs(ratio - every) > 1e-9 * ratio:
            raise ValueError(f"{what} at {rate_hz} Hz does not divide the control rate {self.control_rate_hz} Hz")
        return every

    # -- properties ------------------------------------------------------------------------------------
    @property
    def phase(self) -> Phase | None:
        if self.state.ended or self.phase_index >= len(self.phases):
            return None
        return self.phases[self.phase_index]

    def status(self) -> dict[str, Any]:
        phase = self.phase
        return {
            "state": self.state.value,
            "phase": phase.name if phase else None,
            "phase_elapsed_s": round(self.phase_elapsed_s, 6),
            "phase_duration_s": phase.duration_s if phase else None,
            "t_s": round(self.t_s, 6),
            "reason": self.reason,
        }

    # -- commands (any thread) -------------------------------------------------------------------------
    def command(self, name: str, user_id: int | None = None, **data: Any) -> None:
        """Queue a lifecycle command; raises LifecycleError when the current state does not allow it."""
        with self._state_lock:
            check(name, self.state)
            if name == "advance":
                why = self._advance_refusal()
                if why is not None:
                    raise CommandRefused(name, self.state, why)
            if name == "setpoint":  # SetpointRejected (a ValueError) for an unknown name or out of bounds
                check_setpoint(self._setpoints, data.get("setpoint", ""), data.get("value", math.nan))
            if name == "start":
                self._start_thread()
                return
            if self.state == SessionState.CREATED and name == "abort":
                self._set_state(SessionState.ABORTED, "aborted before start", user_id)
                self._emit(RunStop(self.session_id, self.state.value, self.reason, 0.0, {}))
                self._done.set()
                return
        self._commands.put((name, user_id, data))

    def estop(self, user_id: int | None = None) -> None:
        """Emergency stop: actuators safe now (this thread), the loop ends the session within one period."""
        self._estop_user = user_id
        self.supervisor.trip(Fault("estop", "emergency stop", None, self.t_s))
        self._estop.set()
        try:
            self.station.safe()
        except Exception:  # the loop will retry safe() at its next tick
            log.exception("station.safe() failed during e-stop")
        if self.state == SessionState.CREATED:
            with self._state_lock:
                self._set_state(SessionState.ABORTED, "estop", user_id)
                self._emit(RunStop(self.session_id, self.state.value, self.reason, 0.0, {}))
                self._done.set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    @property
    def done(self) -> bool:
        return self._done.is_set()

    # -- RunContext --------------------------------------------------------------------------------------
    def record(self, stream: str, t_s: float, values: Mapping[str, float]) -> None:
        self._buffers[stream].add(t_s, values)
        if self._suspenders:  # a suspender may watch a stream the protocol derives (recorded while it runs)
            self._observe_suspenders(stream, t_s, values)

    def event(self, kind: str, message: str, data: Mapping[str, Any] | None = None, user_id: int | None = None) -> None:
        self._emit(EventDoc(self.session_id, self.t_s, kind, message, user_id, dict(data or {})))

    def alarm(self, level: str, code: str, message: str) -> None:
        alarm = {"t_s": self.t_s, "level": level, "code": code, "message": message, "wall_time_s": time.time()}
        self._alarms.append(alarm)
        self.event("alarm", message, {"level": level, "code": code})

    def end_phase(self, reason: str) -> None:
        self._end_phase_reason = reason

    def request_pause(self, reason: str) -> None:
        """A protocol's suspender pauses the session (e.g. heart rate above its ceiling); a person resumes."""
        if self.state == SessionState.RUNNING:
            self.alarm("high", "suspended", reason)
            self._commands.put(("pause", None, {"reason": reason}))

    @property
    def realtime(self) -> bool:
        return self.clock.realtime

    def fault(self, message: str) -> None:
        self.supervisor.trip(Fault("protocol", message, None, self.t_s))

    def set_live(self, key: str, value: Any) -> None:
        self._live[key] = value

    def engage(self, controller: str, law: ControlLaw) -> None:
        if controller not in {c.name for _, c in self._slots}:
            raise KeyError(f"no controller slot {controller!r} (declared: {[c.name for _, c in self._slots]})")
        self._laws[controller] = law
        self._law_out.pop(controller, None)
        self.event("controller", f"controller {controller} engaged", {"controller": controller})

    def disengage(self, controller: str) -> None:
        if self._laws.pop(controller, None) is not None:
            self._law_out.pop(controller, None)
            self.event("controller", f"controller {controller} disengaged", {"controller": controller})

    def estimate(self, name: str) -> Mapping[str, float]:
        return self._estimates.get(name, {})

    def design(self, name: str, fn: Callable[..., T], *args: Any, needed_by: str | None = None,
               isolate: bool = False) -> "Future[T]":
        """See ``RunContext.design``: offloaded; the phase before ``needed_by`` waits for it.

        ``isolate`` (RealClock): run it in this session's design *process* (:meth:`_design_process`), not its
        worker thread, so that the loop never waits for the GIL while the design's C code holds it (slycot's
        Riccati solvers: the loop stalled 5-85 ms before phase B with the design in a thread, at load average
        1.5-6.6); ``fn`` must be a module-level function and ``args`` small and picklable (they are pickled on
        the way)."""
        if needed_by is not None and needed_by not in {p.name for p in self.phases}:
            raise KeyError(f"design {name}: no phase {needed_by!r}")
        t0_wall = time.monotonic()
        if isolate and self.clock.realtime:
            fut: Future[T] = self._design_process().submit(fn, *args)
        else:
            fut = self.offload(fn, *args)
        t0 = self.t_s

        def done(f: "Future[T]") -> None:
            ok = f.exception() is None
            self._commands.put(("_design_done", None, {"name": name, "ok": ok, "t0_s": t0,
                                                       "wall_s": time.monotonic() - t0_wall,
                                                       "error": None if ok else str(f.exception())}))

        fut.add_done_callback(done)
        if needed_by is not None:
            self._designs.setdefault(needed_by, []).append((name, fut, t0))
        return fut

    def _design_process(self) -> DesignProcess:
        """This session's design process (``design_worker.py``: ordinary priority, reused), started with the
        session under RealClock (:meth:`_loop`) so that its imports are done before the first design."""
        if self._designer is None:
            self._designer = DesignProcess(type(self.definition).__module__)
        return self._designer

    def offload(self, fn: Callable[..., T], *args: Any) -> "Future[T]":
        """RealClock: run ``fn`` in this session's worker thread (see :func:`_worker_priority`);
        SimClock: run it now, in the loop's thread, so a simulated session stays deterministic."""
        if not self.clock.realtime:
            fut: Future[T] = Future()
            try:
                with offloaded():
                    fut.set_result(fn(*args))
            except Exception as exc:  # noqa: BLE001 - handed to the protocol through the future
                fut.set_exception(exc)
            return fut
        if self._worker is None:
            self._worker = ThreadPoolExecutor(
                max_workers=1, thread_name_prefix=f"session-{self.session_id}-worker", initializer=_worker_priority
            )
        return self._worker.submit(fn, *args)

    # -- the loop ------------------------------------------------------------------------------------------
    def _start_thread(self) -> None:
        if self.supervisor.fault is not None:
            raise StationLatched(f"station {self.station.info.name} latched: {self.supervisor.fault.message}")
        self._thread = threading.Thread(target=self._run, name=f"session-{self.session_id}", daemon=True)
        self._set_state(SessionState.RUNNING, None, None)
        self._thread.start()

    def run_blocking(self) -> None:
        """Start and run to the end in the calling thread (SimClock scripts and tests)."""
        with self._state_lock:
            check("start", self.state)
            if self.supervisor.fault is not None:
                raise StationLatched(f"station {self.station.info.name} latched: {self.supervisor.fault.message}")
            self._set_state(SessionState.RUNNING, None, None)
        self._run()

    @property
    def ctx(self) -> "SessionRunner":
        return self

    def _run(self) -> None:
        try:
            with loop_thread():  # no design or fit on this thread but through offload (loop_guard.py)
                self._loop()
        except Exception as exc:  # a bug must still leave the actuators safe and the session ended
            log.exception("session %s runner crashed", self.session_id)
            self._safe_quietly()
            self._finish(SessionState.FAULTED, f"internal error: {exc}")
        finally:
            if self._worker is not None:
                self._worker.shutdown(wait=False, cancel_futures=True)
            if self._designer is not None:
                self._designer.close()
            self._done.set()

    def _loop(self) -> None:
        station, sup, run = self.station, self.supervisor, self.run
        period = self.period_s
        channels = [
            ChannelInfo.of(b.spec, c, i)
            for b in self._buffers.values()
            for i, c in enumerate(b.spec.channels)
        ]
        self._emit(
            RunStart(
                self.session_id,
                self.definition.id,
                [asdict(p) for p in self.phases],
                channels,
                self.control_rate_hz,
                params=json_roundtrip(self.params.model_dump(mode="json")),
                patient=json_roundtrip(dict(self.patient)),
                station=self.station.info.name,
                seed=self.seed,
            )
        )
        if self.clock.realtime and self.run.design_process:
            self._design_process().submit(os.getpid)  # spawned now: its imports are done before the first design
        self.clock.start()
        self._wall_t0 = time.time()
        station.start(0.0)
        sup.start(0.0)
        run.on_start(self)
        self._declare_patient_limits()
        self._phase_started()
        cmd_buf = self._buffers.get("commands")
        gov_buf = self._buffers.get("governor")
        realtime = self.clock.realtime
        next_flush_wall = time.monotonic() + self.batch_s
        next_flush_t = 10.0  # SimClock: also flush every 10 s of session time
        next_live_wall = 0.0
        next_stall_event_t = 0.0
        # what every tick reads, looked up once (none of it changes while the loop runs)
        RUNNING = SessionState.RUNNING
        sleep_until = self.clock.sleep_until
        estop_set = self._estop.is_set
        no_commands = self._commands.empty
        buffers_get = self._buffers.get
        max_duration_s = self.max_duration_s
        suspenders = bool(self._suspenders)
        estimators = bool(self._estimators)
        slots = bool(self._slots)
        tasks = self._tasks
        batch_s, live_period_s = self.batch_s, self.live_period_s
        live_wait_s = LIVE_SAMPLE_WAIT_PERIODS * live_period_s
        monotonic = time.monotonic
        k = 0
        while True:
            t = k * period
            late = sleep_until(t)
            if realtime:
                self.lateness_s.append(late)
                if late > STALL_EVENT_S and t >= next_stall_event_t:
                    next_stall_event_t = t + STALL_EVENT_EVERY_S
                    self.event("timing", f"control loop woke {late * 1e3:.1f} ms late "
                               f"({late / period:.0f} periods at {self.control_rate_hz:g} Hz)",
                               {"late_ms": round(late * 1e3, 2), "period_ms": round(period * 1e3, 3)})
            self.t_s = t
            # _handle_commands only when there is something to handle (it checks both again)
            if (estop_set() or not no_commands()) and self._handle_commands():
                break
            running = self.state == RUNNING
            if running:
                # phase transitions happen at the start of a tick, so a phase starts exactly at its tick's time
                phase = self.phases[self.phase_index]
                reason = self._end_phase_reason
                if reason is None and phase.duration_s is not None and self.phase_elapsed_s >= phase.duration_s - 1e-9:
                    reason = "duration reached"
                if reason is not None and self._pending_end is None:
                    self._pending_end = (reason, None)
                self._end_phase_reason = None
                if self._pending_end is not None:
                    if not self._end_phase_when_ready():
                        break
                    running = self.state == RUNNING  # (a phase's start may fault or pause: read it again)
            if max_duration_s is not None and t >= max_duration_s:  # paused too: see __init__
                self._safe_quietly()
                self._finish(SessionState.ABORTED, "maximal session duration reached")
                break
            try:
                samples = station.read(t, period)
            except DeviceError as exc:
                self._safe_quietly()
                sup.trip(Fault("device_error", str(exc), None, t))
                samples = ()
            for smp in samples:
                buf = buffers_get(smp.stream)
                if buf is not None:
                    buf.add(smp.t_s, smp.values)
            sup.observe(samples, t)
            if suspenders:
                self._watch_suspenders(t, samples)
            fault = sup.fault
            if fault is not None:
                self._safe_quietly()
                if fault.code == "estop":
                    self._finish(SessionState.ABORTED, "estop", self._estop_user)
                else:
                    self.alarm("high", fault.code, fault.message)
                    self._finish(SessionState.FAULTED, f"{fault.code}: {fault.message}")
                break
            if estimators:
                if not self._estimate(t, samples):
                    break
                running = self.state == RUNNING
            if running:
                try:
                    commands = run.step(t, samples, self)
                    if slots:
                        commands = self._step_controllers(k, t, commands)
                    for every, task in tasks:
                        if k % every == 0:
                            task.run(t, self)
                except Exception as exc:
                    log.exception("protocol step failed")
                    self._safe_quietly()
                    sup.trip(Fault("protocol", f"protocol error: {exc}", None, t))
                    self._finish(SessionState.FAULTED, f"protocol error: {exc}")
                    break
            else:
                commands = sup.safe_commands()
            try:
                limited = sup.limit(commands, period)
                if limited:
                    station.write(t, period, limited)
                    if cmd_buf is not None:  # limit's answer is in the station's actuator order: the stream's
                        cmd_buf.add_row(t, limited.values())
                    if gov_buf is not None:
                        self._governor_tick(t, gov_buf)
            except DeviceError as exc:
                self._safe_quietly()
                sup.trip(Fault("device_error", str(exc), None, t))
            k += 1
            if self.state == RUNNING:
                self.phase_elapsed_s += period
            now_wall = monotonic()
            if now_wall >= next_flush_wall or t >= next_flush_t:
                self._flush()
                next_flush_wall = now_wall + batch_s
                next_flush_t = t + 10.0
            # a live frame is due: made at the first tick that read samples (its newest sample is then as fresh as
            # the loop can have it: issue 19, sensor-to-socket), or half a live period late without any
            if now_wall >= next_live_wall and (samples or now_wall >= next_live_wall + live_wait_s):
                self._publish_live()
                nxt = next_live_wall + live_period_s  # keeps the frame rate; no catching up after a stall
                next_live_wall = nxt if nxt > now_wall else now_wall + live_period_s
        self._flush()

    def _estimate(self, t: float, samples: Sequence[Sample]) -> bool:
        """Run the estimators on this tick's samples, in every state (an estimate is a measurement: a suspender
        watching one must see it come back while the session is paused); False when one failed (the session is
        then faulted)."""
        try:
            for est in self._estimators:
                out = est.estimator.update(t, samples)
                if out:
                    self._estimates[est.name] = out
                    self._buffers[est.stream.name].add(t, out)
                    if self._suspenders:
                        self._observe_suspenders(est.stream.name, t, out)
        except Exception as exc:
            log.exception("estimator failed")
            self._safe_quietly()
            self.supervisor.trip(Fault("protocol", f"estimator error: {exc}", None, t))
            self._finish(SessionState.FAULTED, f"estimator error: {exc}")
            return False
        return True

    def _step_controllers(self, k: int, t: float, commands: Mapping[str, float]) -> dict[str, float]:
        """The protocol's commands for unclaimed actuators plus each slot's (its law's, held between its steps;
        the safe value while none is engaged)."""
        if commands:
            claimed = self._claimed
            taken = [a for a in commands if a in claimed]
            if taken:
                raise RuntimeError(f"the protocol wrote {taken}, claimed by controller(s) "
                                   f"{sorted({claimed[a] for a in taken})}")
        out = dict(commands)
        laws, law_out = self._laws, self._law_out
        for every, slot, safe, own in self._slot_plan:
            name = slot.name
            law = laws.get(name)
            if law is None:
                out.update(safe)  # every actuator of the slot at its safe value
                continue
            held = law_out.get(name)
            if held is None or k % every == 0:
                res = law.step(t)
                if not res.commands.keys() <= own:  # a set comparison in C; the names only when it fails
                    extra = [a for a in res.commands if a not in slot.actuators]
                    raise RuntimeError(f"controller {name} wrote {extra}, which it did not claim")
                held = law_out[name] = dict(res.commands)
                if slot.terms and res.terms:  # an open-loop law has no terms: no row of NaN
                    self._buffers[slot.stream].add(t, res.terms)
            out.update(held)
        return out

    def _watch_suspenders(self, t: float, samples: Sequence[Sample]) -> None:
        """Feed each suspender its signal from the station's samples (derived streams: :meth:`record`)."""
        for smp in samples:
            self._observe_suspenders(smp.stream, smp.t_s, smp.values)

    def _observe_suspenders(self, stream_name: str, t_s: float, values: Mapping[str, float]) -> None:
        """Pause when a suspender trips, resume when the last one clears (``auto_resume``)."""
        for sus in self._suspenders:
            stream, channel = self._suspender_channels[sus.name]
            if stream_name != stream or channel not in values:
                continue
            what = sus.observe(t_s, values[channel])
            if what == "trip":
                msg = sus.message or f"suspended: {sus.signal} = {sus.value:g} {sus.unit}"
                self.event("suspender", msg, {"suspender": sus.name, "value": sus.value, "tripped": True})
                if self.state == SessionState.RUNNING:
                    self.alarm("high", "suspended", msg)
                    self._commands.put(("pause", None, {"reason": msg, "suspender": sus.name}))
            elif what == "clear":
                resumes = (sus.may_auto_resume() and not any(s.tripped for s in self._suspenders)
                           and self.state == SessionState.PAUSED and self._paused_by == "suspender")
                why = "" if resumes or not sus.auto_resume or self.state != SessionState.PAUSED else \
                    f"; a person resumes (after {sus.auto_resumes} automatic resumes)"
                self.event("suspender", f"{sus.name} cleared: {sus.signal} = {sus.value:g} {sus.unit}{why}",
                           {"suspender": sus.name, "value": sus.value, "tripped": False})
                if resumes:
                    sus.auto_resumes += 1
                    self._commands.put(("resume", None, {"reason": f"{sus.name} cleared",
                                                         "suspender": sus.name}))

    def _designs_pending(self) -> str | None:
        """Why the current phase may not end yet: a design step the next phase needs is not done (None: none)."""
        if self.phase_index + 1 >= len(self.phases):
            return None
        waiting = self._designs.get(self.phases[self.phase_index + 1].name, [])
        for name, fut, t0 in waiting:
            if not fut.done():
                if self.t_s - t0 > DESIGN_TIMEOUT_S:
                    self.fault(f"design {name} not done after {DESIGN_TIMEOUT_S:g} s")
                return name
            if fut.exception() is not None:
                self.fault(f"design {name} failed: {fut.exception()}")
                return name
        return None

    def _handle_commands(self) -> bool:
        """Apply queued commands; True when the session has ended."""
        if self._estop.is_set():
            self._safe_quietly()
            self._finish(SessionState.ABORTED, "estop", self._estop_user)
            return True
        commands = self._commands
        while True:
            if commands.empty():  # the usual tick: no raise and catch of queue.Empty
                return False
            try:
                name, user, data = commands.get_nowait()
            except queue.Empty:
                return False
            if name == "_design_done":  # a design step finished (its future's callback, any thread)
                took = f" in {data['wall_s']:.3f} s" if self.clock.realtime else ""
                msg = f"design {data['name']} done{took}" if data["ok"] else \
                    f"design {data['name']} failed: {data['error']}"
                self.event("design", msg, {k: v for k, v in data.items() if k != "wall_s" or self.clock.realtime})
                continue
            try:
                check(name, self.state)
            except LifecycleError:
                continue  # raced with a state change; the API already answered
            message = name
            if name == "setpoint":
                unit = next((sp.unit for sp in self._setpoints if sp.name == data["setpoint"]), "")
                message = f"setpoint {data['setpoint']} = {float(data['value']):g} {unit}".rstrip()
            if name == "resume" and data.get("suspender") and self._paused_by != "suspender":
                continue  # a person paused meanwhile: a person resumes (and the record shows no resume)
            self.event("command", message, data, user_id=user)
            if name == "pause":
                self._safe_quietly()
                self._paused_by = "suspender" if data.get("suspender") else "person"
                self._set_state(SessionState.PAUSED, None, user)
                self.run.on_pause(self)
            elif name == "resume":
                self._paused_by = None
                self._set_state(SessionState.RUNNING, None, user)
                self.run.on_resume(self)
            elif name == "advance":
                why = self._advance_refusal()
                if why is not None:  # the protocol's state changed since the command was accepted
                    self.event("command", f"advance refused: {why}", {"refused": True}, user_id=user)
                    continue
                if self._pending_end is None:
                    self._pending_end = ("advanced by user", user)
                if not self._end_phase_when_ready():
                    return True
            elif name == "abort":
                self._safe_quietly()
                self._finish(SessionState.ABORTED, data.get("reason") or "aborted by user", user)
                return True
            elif name == "setpoint":
                self._apply_setpoint(data["setpoint"], float(data["value"]))

    def _apply_setpoint(self, name: str, value: float) -> None:
        """A checked set point (the ``command`` event with the user is already recorded): to the run, and into
        the live frames."""
        self._setpoint_values[name] = value
        self._live["setpoints"] = self._setpoints_live()
        self.run.on_setpoint(name, value, self)

    def _setpoints_live(self) -> list[dict[str, Any]]:
        return [sp.describe(self._setpoint_values.get(sp.name)) for sp in self._setpoints]

    def _phase_started(self) -> None:
        phase = self.phases[self.phase_index]
        self.phase_elapsed_s = 0.0
        self.event("phase", f"phase {phase.name} started", {"phase": phase.name, "index": self.phase_index})
        self._emit(StateDoc(self.session_id, self.state.value, phase.name, self.t_s))
        self.run.on_phase_start(phase, self)
        self._declare_patient_limits()

    # -- force governor and refusals (see the module docstring) ----------------------------------------------
    def _declare_patient_limits(self) -> None:
        """Hand the protocol's patient limits to the supervisor's force governor (an event when they
        change)."""
        self.supervisor.declare_patient_limits(list(self.run.patient_limits()))
        gov = self.supervisor.governor
        if not gov.governed:
            return
        described = gov.describe()
        if described != self._gov_described:
            self._gov_described = described
            limits = ", ".join(f"{a} <= {r['limit']:g} on {'/'.join(r['channels'])} ({r['source']})"
                               for a, r in described.items())
            self.event("setting", f"force governor: {limits or 'no limits'}", {"force_governor": described})

    def _advance_refusal(self) -> str | None:
        """The protocol's reason not to advance now (``advance_refusal`` on its run), or None."""
        if self.phase_index >= len(self.phases):
            return None
        nxt = self.phases[self.phase_index + 1] if self.phase_index + 1 < len(self.phases) else None
        return self.run.advance_refusal(self.phases[self.phase_index], nxt, self)

    def _governor_tick(self, t: float, buf: _StreamBuffer) -> None:
        """Record what the governor let through this tick; open and close its engagements (events, alarm)."""
        gov = self.supervisor.governor
        admitted = gov.admitted
        if tuple(admitted) == self._gov_order:  # the governor's actuators in the stream's order (always, so far)
            buf.add_row(t, admitted.values())
        else:
            buf.add(t, admitted_channels(admitted))
        if not self._gov_open and min(admitted.values()) >= GOVERNOR_ENGAGED:
            return  # the usual tick: nothing reduced, no engagement open
        for name, frac in admitted.items():
            ep = self._gov_open.get(name)
            if frac < GOVERNOR_ENGAGED:
                tot = self._gov_totals.setdefault(
                    name, {"engaged_s": 0.0, "engagements": 0, "lowest_admitted": 1.0})
                tot["engaged_s"] += self.period_s
                tot["lowest_admitted"] = min(tot["lowest_admitted"], frac)
                if ep is None:
                    tot["engagements"] += 1
                    self._gov_open[name] = {"t0": t, "last_t": t, "lowest": frac}
                    rule = gov.rules[name]
                    y = gov.reading[name]
                    seen = "no reading yet" if y is None else f"reading {y:.2f}"
                    where = ", ".join(f"{s}.{c}" for s, c in rule.channels)
                    msg = (f"force governor reduced {name} to {100 * frac:.0f} % of its command ({seen}, "
                           f"limit {rule.limit:g} on {where})")
                    if t - self._gov_alarm_t.get(name, -math.inf) >= GOVERNOR_ALARM_EVERY_S:
                        self._gov_alarm_t[name] = t
                        self.alarm("medium", "force_governor", msg)
                    else:
                        self.event("governor", msg, {"actuator": name, "admitted": round(frac, 4)})
                else:
                    ep["last_t"] = t
                    if frac < ep["lowest"]:
                        ep["lowest"] = frac
            elif ep is not None and t - ep["last_t"] >= GOVERNOR_RELEASE_S:
                del self._gov_open[name]
                held = ep["last_t"] - ep["t0"]
                self.event("governor", f"force governor released {name} after {held:.2f} s "
                           f"(lowest {100 * ep['lowest']:.0f} % of the command)",
                           {"actuator": name, "duration_s": round(ep["last_t"] - ep["t0"], 4),
                            "lowest_admitted": round(ep["lowest"], 4)})

    def _governor_summary(self) -> dict[str, Any]:
        gov = self.supervisor.governor
        out: dict[str, Any] = {}
        for name in gov.governed:
            tot = self._gov_totals.get(name, {"engaged_s": 0.0, "engagements": 0, "lowest_admitted": 1.0})
            out[name] = {"engaged_s": round(tot["engaged_s"], 4), "engagements": int(tot["engagements"]),
                         "lowest_admitted": round(tot["lowest_admitted"], 4),
                         "rule": gov.rules[name].describe() if name in gov.rules else None}
        return out

    def _end_phase_when_ready(self) -> bool:
        """End the pending phase if the protocol lets it; False when that ended the session."""
        assert self._pending_end is not None
        phase = self.phases[self.phase_index]
        if self._designs_pending() is not None or not self.run.phase_may_end(phase, self):
            return True
        reason, user = self._pending_end
        self._pending_end = None
        return self._next_phase(reason, user)

    def _next_phase(self, reason: str, user_id: int | None) -> bool:
        """End the current phase; False when it was the last (the session is then completed)."""
        phase = self.phases[self.phase_index]
        self.run.on_phase_end(phase, self)
        self.event("phase", f"phase {phase.name} ended: {reason}",
                   {"phase": phase.name, "elapsed_s": self.phase_elapsed_s, "reason": reason}, user_id=user_id)
        if self.phase_index + 1 >= len(self.phases):
            self._safe_quietly()
            self._finish(SessionState.COMPLETED, None)
            return False
        self.phase_index += 1
        self._phase_started()
        return True

    def _set_state(self, state: SessionState, reason: str | None, user_id: int | None) -> None:
        self.state = state
        if reason is not None:
            self.reason = reason
        phase = self.phases[self.phase_index].name if self.phase_index < len(self.phases) else None
        self._emit(StateDoc(self.session_id, state.value, phase, self.t_s, reason))

    def _finish(self, state: SessionState, reason: str | None, user_id: int | None = None) -> None:
        # the new state first, while this thread still has the loop's priority: the parent (and the person who
        # pressed Stop) learns it before the results' seconds of CPU at ordinary priority (measured: at load 12-17
        # an e-stopped session was reported aborted ~11 s after the press, its actuators safe at once)
        self._set_state(state, reason, user_id)
        if reason:
            self.event("end", f"session {state.value}: {reason}", {"state": state.value}, user_id=user_id)
        if self._on_loop_end is not None:
            try:
                self._on_loop_end()
            except Exception:
                log.exception("on_loop_end failed")
        loop_ended()  # results and on_stop come after the last tick
        try:
            self.run.on_stop(self, state.value)
        except Exception:
            log.exception("protocol on_stop failed")
        self._flush()  # every sample into the record before it is built
        sim_truth: dict[str, Any] | None = None
        try:
            sim_truth = self.sim.truth() if self.sim is not None else None
            results = self._results(state, sim_truth)
            if state != SessionState.COMPLETED:
                results = {**results, "partial": True}
        except Exception as exc:
            log.exception("protocol results failed")
            results = {"error": f"results could not be computed: {exc}", "partial": True}
        if self.clock.realtime and self.lateness_s:
            results = {**results, "loop_timing": loop_timing(self.lateness_s, self.period_s)}
        if self.supervisor.governor.governed:
            results = {**results, "force_governor": self._governor_summary()}
        self.results_data = results
        self._flush()
        self._publish_live()
        try:
            self.station.stop()
        except Exception:
            log.exception("station.stop() failed")
        self._emit(RunStop(self.session_id, state.value, self.reason, self.t_s, results,
                           json_roundtrip(sim_truth) if sim_truth is not None else None))

    def _results(self, state: SessionState, sim_truth: dict[str, Any] | None) -> dict[str, Any]:
        """``definition.compute(record)`` of the run's record (the same function re-analysis calls on the stored
        record), or, for a protocol that has none yet, its run's ``results``."""
        self.record_data = self.recording.build(state.value, self.reason, self.t_s, sim_truth)
        computed = self.definition.compute(self.record_data)
        if computed is None:
            return self.run.results(self)
        return computed.model_dump(mode="json")

    def _safe_quietly(self) -> None:
        try:
            self.station.safe()
        except Exception:
            log.exception("station.safe() failed")

    # -- output ------------------------------------------------------------------------------------------
    def _emit(self, doc: Document) -> None:
        for sub in self.subscribers:
            try:
                sub(doc)
            except Exception:  # a subscriber must never stop the loop
                log.exception("subscriber failed on %s", type(doc).__name__)

    def _flush(self) -> None:
        for name, buf in self._buffers.items():
            if buf.t:
                t, v = buf.take()
                self._emit(Chunk(self.session_id, name, buf.n_channels, t, v))

    def _publish_live(self) -> None:
        series: dict[str, list[list[float | None]]] = {}
        values: dict[str, float | None] = {}
        newest_t = None
        for buf in self._buffers.values():
            t, v = buf.take_live()
            n = len(t)
            if not n:
                continue
            step = max(1, math.ceil(n / LIVE_POINTS_PER_FRAME))
            idx = range(n - 1, -1, -step)[::-1]
            ts = [t[i] for i in idx]
            newest_t = t[-1] if newest_t is None else max(newest_t, t[-1])
            m = buf.n_channels
            prefix = buf.spec.name + "."
            if not buf.live_series:
                last = (n - 1) * m
                for name, col in buf.columns.items():
                    values[prefix + name] = _json_float(v[last + col])
                continue
            for name, col in buf.columns.items():
                col_vals = [_json_float(v[i * m + col]) for i in idx]
                series[prefix + name] = [ts, col_vals]
                values[prefix + name] = col_vals[-1]
        phase = self.phase
        doc = LiveDoc(
            session_id=self.session_id,
            t_s=self.t_s,
            sample_t_s=newest_t,
            # wall time the newest sample was taken (RealClock only): sensor-to-screen latency is measured from it
            sample_wall_time_s=(self._wall_t0 + newest_t) if (newest_t is not None and self.clock.realtime)
            else None,
            wall_time_s=time.time(),
            state=self.state.value,
            reason=self.reason,
            phase=phase.name if phase else None,
            phase_index=self.phase_index,
            phase_elapsed_s=self.phase_elapsed_s,
            phase_duration_s=phase.duration_s if phase else None,
            patient_view=phase.patient_view if phase else "relax",
            values=values,
            series=series,
            live=ProtocolLive.of(self._live),
            alarms=self._alarms,
            station_health=self._station_health(),
        )
        self._alarms = []
        self._emit(doc)

    def _station_health(self) -> list[dict[str, Any]] | None:
        """The driver's per-stream health as JSON, once every LIVE_HEALTH_PERIOD_S (None between, or without it)."""
        fn = self._live_health
        now = time.monotonic()
        if fn is None or now < self._next_health_wall:
            return None
        self._next_health_wall = now + LIVE_HEALTH_PERIOD_S
        try:
            return [h.model_dump(mode="json") for h in fn()]
        except Exception:  # health is shown, never a reason to stop the loop
            log.exception("station health failed")
            return None


def _worker_priority() -> None:
    """Initializer of the offload worker: the loop's own real-time priority.

    The worker shares the loop's GIL, and the loop waits whenever a thread holding it is not running, so the worker
    must never be held off while it computes.  Measured with bench/bench_offload.py (a fit of 0.2-0.4 s, a CPU-bound
    ordinary process per core):

    * ordinary priority (nice 10): busy processes preempted it holding the GIL, the loop stalled 224 ms;
    * SCHED_FIFO two below the loop (97 under 99): 19-68 ms stalls of the loop not shared by the platform probes
      (on this VM real-time threads below the top priority are at times held off, docs/realtime_loop.md);
    * SCHED_FIFO at the loop's priority: at most 2.8 ms.  FIFO threads of equal priority do not preempt each other,
      but the worker gives the CPU up each time it hands the GIL to the loop (it then waits for the GIL itself), so
      the loop runs within one switch interval (0.5 ms) plus the longest C call of the fit (up to 4 ms).

    Ordinary processes wait for the fit on its core (a fraction of a second to a few seconds, once per calibration).
    Under an ordinary loop (no SCHED_FIFO to inherit) it stays as it is."""
    try:
        if os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO:  # the flag is ORed in
            loop_priority = os.sched_getparam(0).sched_priority
            os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(loop_priority))
    except (AttributeError, OSError):
        pass


def _json_float(x: float) -> float | None:
    return None if math.isnan(x) or math.isinf(x) else x

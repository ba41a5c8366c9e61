"""Realtime sessions in their own process.

Measured on this 2-core machine (bench/bench_loop_lateness.py): a RealClock runner *thread* inside the web process
misses deadlines at 1 kHz (p99 ~6 ms with 10 WebSocket viewers) and reaches p99 ~11 ms with a CPU-bound thread in the
web process, because every thread of the process shares one GIL.  A runner in a child process has its own
interpreter and GIL, and asks the kernel for real-time scheduling (SCHED_FIFO) when it may.

:class:`ProcessRunner` is the parent's proxy with the interface the session manager uses (``command``, ``estop``,
``status``, ``wait``, ``done``, ``state``...).  The child builds the station and the protocol run itself (only ids,
parameters and the seed cross the process boundary), runs the ordinary :class:`SessionRunner`, and sends its
documents back through a pipe; a receiver thread in the parent hands them to the subscribers (recorder, live hub).
E-stop goes down the command pipe and is applied by a listener thread in the child at once (``station.safe()``),
and by the loop at its next tick.  If the child dies, the parent ends the session ``faulted``.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing as mp
import os
import pickle
import threading
from array import array
from multiprocessing.connection import Connection
from typing import Any, Callable, Mapping, Sequence

from backend.domain.runner.documents import Document, LiveDoc, RunStop, StateDoc, Subscriber
from backend.domain.runner.lifecycle import LifecycleError, SessionState, check
from backend.domain.runner.runner import CommandRefused
from backend.services.live_wire import EncodedFrame, from_wire, wire_payload

log = logging.getLogger(__name__)
_CTX = mp.get_context("spawn")  # never fork a multi-threaded web server
#: SCHED_FIFO priority of the session loop (and of an offloaded fit); its helper threads (sender, listener) run one
#: below.  Default the top one (settings.realtime_priority), because on this VM real-time threads at lower
#: priorities are held off for up to ~170 ms at times while those at 99 are not (measured side by side:
#: bench/bench_priority.py; docs/realtime_loop.md).  RT throttling (95 % per CPU) keeps a runaway loop from freezing
#: a core.
LOOP_PRIORITY = 99
#: the session process sends its documents in batches of at most about this many pickled bytes
BATCH_MAX_BYTES = 256 * 1024


def _child_main(spec: dict[str, Any], docs_conn: Connection, cmd_conn: Connection) -> None:
    """Entry point of the session process."""
    import queue
    import time

    from backend.domain.devices.registry import StationRegistry
    from backend.domain.protocols.registry import default_registry
    from backend.domain.runner.clocks import RealClock
    from backend.domain.runner.runner import SessionRunner
    from sim_devices import presets as sim_presets

    import sys

    priority = int(spec.get("priority", LOOP_PRIORITY))

    # The loop thread waits for the GIL whenever the sender or listener thread holds it.  They get a real-time
    # priority too (SCHED_FIFO is per thread on Linux; a normal process preempting them while they hold the GIL would
    # stall the loop), but a lower one than the loop's, so the loop preempts them the moment it wakes (FIFO does not
    # time-slice between equal priorities: a same-priority sender could keep the loop's core), and the GIL is handed
    # over every 0.5 ms instead of 5 ms.
    sys.setswitchinterval(0.0005)

    gc.freeze()  # objects from the imports are never collected: keeps the collector's pauses short in the loop
    # every message to the parent goes through this queue and the one sender thread: two threads writing to the
    # same pipe interleave their bytes and the parent reads garbage
    out: "queue.SimpleQueue[tuple[str, Any] | None]" = queue.SimpleQueue()
    clock = RealClock()  # kept typed: its t0_perf_s goes to the parent with the lateness
    try:
        definition = default_registry().get(spec["protocol"])
        params = definition.parse_params(spec["params"])
        preset = sim_presets.get(spec["preset"]) if spec["preset"] else None
        if spec.get("station_config") is not None:  # a configured station (backend/services/stations.py)
            from backend.domain.devices.registry import build_configured
            from backend.domain.devices.station_config import StationConfig
            from backend.services.stations import kind_info, load_drivers

            config = StationConfig.model_validate(spec["station_config"])
            if config.driver != "sim":
                load_drivers()  # this process registers the real drivers as the service did
            info = kind_info(config.kind) if config.driver != "sim" else None  # a twin built only for a driver
            station = build_configured(config, info, preset=preset, seed=spec["seed"], patient=spec["patient"])
        else:
            station = StationRegistry(spec["modes"]).build(spec["station"], preset=preset, seed=spec["seed"],
                                                           patient=spec["patient"])
        runner = SessionRunner(
            session_id=spec["session_id"], definition=definition, params=params, station=station,
            clock=clock, patient=spec["patient"], seed=spec["seed"],
            subscribers=[lambda doc: out.put(("doc", doc))],
            batch_s=spec["batch_s"], live_fps=spec["live_fps"], on_loop_end=_leave_realtime,
        )
    except Exception as exc:  # noqa: BLE001 - report to the parent, which ends the session
        docs_conn.send(("error", f"session could not start: {exc}"))
        return

    def sender() -> None:
        # batches whatever has queued up into one message: fewer syscalls and wake-ups (each of which competes with
        # the loop thread for the GIL; measured: a slow reader made the loop miss deadlines).  Every message is
        # pickled on its own: pickling runs in C without ever handing the GIL over, so one pickle of a whole
        # backlog (the parent read slowly for a while) would hold the loop off for as long as it takes.  A batch
        # is a list of those bytes (pickled again by a plain copy), cut at BATCH_MAX_BYTES.
        _try_realtime_priority(priority - 1)
        encode_live = bool(spec.get("live_encoded"))
        stats = {"messages": 0, "batches": 0, "max_pickle_ms": 0.0, "pickles_over_1ms": 0}
        while True:
            msg = out.get()
            batch: list[bytes] = []
            size = 0
            while msg is not None:
                if msg[0] == "exit":  # the parent stops reading at "exit": the sender's figures go first
                    batch.append(pickle.dumps(("transport", stats)))
                t0 = time.perf_counter()
                if encode_live and msg[0] == "doc" and isinstance(msg[1], LiveDoc):
                    # a live frame goes as the JSON text the viewers get, encoded here once (live_wire): the web
                    # process neither unpickles a document nor encodes it on its event loop
                    msg = ("live", wire_payload(msg[1].to_json(), msg[1].live.advance_blocked))
                data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
                took_ms = (time.perf_counter() - t0) * 1e3
                stats["max_pickle_ms"] = max(stats["max_pickle_ms"], took_ms)
                stats["pickles_over_1ms"] += took_ms > 1.0
                batch.append(data)
                size += len(data)
                if size >= BATCH_MAX_BYTES:
                    break
                try:
                    msg = out.get_nowait()
                except queue.Empty:
                    break
            if batch:
                stats["messages"] += len(batch)
                stats["batches"] += 1
                docs_conn.send(("batch", batch))
            if msg is None:
                return

    def listener() -> None:
        _try_realtime_priority(priority - 1)
        # commands sent right after start wait until the loop has started (the runner refuses them before)
        while runner.state == SessionState.CREATED:
            time.sleep(0.001)
        while True:
            try:
                msg = cmd_conn.recv()
            except (EOFError, OSError):
                runner.estop(None)  # the parent is gone: nobody supervises this session any more
                return
            kind = msg[0]
            if kind == "estop":
                runner.estop(msg[1])
            elif kind == "command":
                _, name, user, data = msg
                try:
                    runner.command(name, user, **data)
                except LifecycleError:
                    pass
                except ValueError as exc:  # a set point the parent checked against the same declaration
                    log.warning("session %s: %s refused in the session process: %s", spec["session_id"], name, exc)
            elif kind == "event":
                _, ev_kind, message, data, user = msg
                runner.event(ev_kind, message, data, user_id=user)

    # real-time priority only now: building the station and the protocol run (lazy imports of the simulators,
    # controller design) is CPU-bound and would otherwise starve every ordinary process on its core, the web
    # server included (measured: a 0.9 s stall of a lower-priority probe while a FIFO child started)
    # everything built so far (imports, station, run, designed controllers) lives as long as the session: moved to
    # the permanent generation, a later full collection no longer walks it on the loop thread (measured: one
    # 53-92 ms gen-2 pause per aba_gait session before, bench/bench_tick_phase_changes.py)
    gc.collect()  # before the real-time priority: ~50 ms of CPU
    gc.freeze()
    realtime = _try_realtime_priority(priority)
    th_send = threading.Thread(target=sender, daemon=True)
    th_send.start()
    threading.Thread(target=listener, daemon=True).start()
    out.put(("ready", {"realtime_priority": realtime, "pid": os.getpid()}))
    runner.run_blocking()
    out.put(("lateness", (clock.t0_perf_s, runner.lateness_s)))
    out.put(("exit", None))
    out.put(None)
    th_send.join(10)


def _preload() -> None:
    """What every session process imports before its session can be built: done by a spare while it waits (the
    protocols, the simulators, the libraries the controllers' designs use)."""
    import control  # noqa: F401
    import scipy.linalg
    import scipy.signal  # noqa: F401

    import backend.domain.runner.runner  # noqa: F401
    from backend.domain.devices.registry import StationRegistry  # noqa: F401
    from backend.domain.protocols.registry import default_registry
    from sim_devices import presets as sim_presets

    default_registry()
    sim_presets.all_presets()


def _spare_main(docs_conn: Connection, cmd_conn: Connection) -> None:
    """A warm spare session process: the imports done, it waits for its session's spec, then runs it as
    :func:`_child_main` (a fresh process spent ~1 s in imports before its first sample)."""
    try:
        _preload()
    except Exception:  # a spare that cannot preload still runs its session (slower start)
        log.exception("spare session process: preload failed")
    try:
        msg = cmd_conn.recv()
    except (EOFError, OSError):
        return  # the service stopped (or dropped this spare) before a session came
    if msg[0] != "spec":
        return
    _child_main(msg[1], docs_conn, cmd_conn)


class _Spare:
    """One spawned, waiting session process and its two pipe ends."""

    def __init__(self) -> None:
        self.docs_parent, docs_child = _CTX.Pipe(duplex=False)
        cmd_child, self.cmd_parent = _CTX.Pipe(duplex=False)
        self.proc = _CTX.Process(target=_spare_main, args=(docs_child, cmd_child), name="session-spare", daemon=True)
        self.proc.start()
        docs_child.close()
        cmd_child.close()

    def close(self) -> None:
        self.cmd_parent.close()
        self.docs_parent.close()
        self.proc.join(5)
        if self.proc.exitcode is not None:
            self.proc.close()


class SparePool:
    """At most one warm spare session process, refilled in the background when one is taken.

    ``take()`` returns the spare (None when there is none yet, or it died): the caller then spawns a fresh
    process, as before.  Nothing is kept until the service's start-up calls ``prewarm`` (settings
    ``spare_session_process``); the spare outlives one app (it is the process's, and a daemon: it ends with it).
    """

    def __init__(self) -> None:
        self.enabled = True
        #: whether a spare is kept at all: set by the first ``prewarm`` (the service's start-up, when its settings
        #: ask for one); until then ``take`` starts none, so a program that never asked (a test, a script) spawns
        #: no extra process
        self.started = False
        self._lock = threading.Lock()
        self._spare: _Spare | None = None

    def prewarm(self) -> None:
        """Start the spare now (the service calls it at start-up), if there is none."""
        with self._lock:
            self.started = True
            if self.enabled and (self._spare is None or not self._spare.proc.is_alive()):
                if self._spare is not None:
                    self._spare.close()
                self._spare = _Spare()

    def take(self) -> _Spare | None:
        with self._lock:
            spare, self._spare = self._spare, None
        if spare is not None and not spare.proc.is_alive():
            spare.close()
            spare = None
        if self.enabled and self.started:
            threading.Thread(target=self.prewarm, daemon=True, name="session-spare-refill").start()
        return spare

    def shutdown(self) -> None:
        with self._lock:
            spare, self._spare = self._spare, None
        if spare is not None:
            spare.close()


#: the service's spare session process (one per web process)
SPARES = SparePool()


def _leave_realtime() -> None:
    """The loop thread back to ordinary scheduling once its loop has ended (results may take seconds of CPU, which at
    a real-time priority would starve every ordinary process on the core: measured 146 ms for cyclictest's own
    neighbour when a FIFO 99 session finished)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, PermissionError, OSError):
        pass


def _try_realtime_priority(priority: int = LOOP_PRIORITY) -> bool:
    """SCHED_FIFO for the session's loop, with SCHED_RESET_ON_FORK: a process it starts (the session's design
    process, ``SessionRunner._design_process``) begins at ordinary priority, never holding a core the loop needs."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
        return True
    except (AttributeError, PermissionError, OSError):
        try:
            os.nice(-10)
        except OSError:
            pass
        return False


class ProcessRunner:
    """Parent-side proxy of a session running in a child process."""

    def __init__(self, spec: dict[str, Any], subscribers: Sequence[Subscriber],
                 on_live: Callable[[EncodedFrame], None] | None = None) -> None:
        """``on_live``: where the live frames go when ``spec["live_encoded"]`` asks the session process to send
        them encoded (:mod:`backend.services.live_wire`); the subscribers then get no ``LiveDoc``."""
        self.spec = spec
        self.session_id: int = spec["session_id"]
        self.subscribers = list(subscribers)
        self.on_live = on_live
        self.state = SessionState.CREATED
        self.reason: str | None = None
        self.t_s = 0.0
        self.period_s = 0.0
        self.lateness_s = array("d")
        #: the child's ``time.perf_counter()`` at session time 0 (CLOCK_MONOTONIC: comparable across processes)
        self.clock_t0_perf_s: float | None = None
        #: the child's sender: messages, batches, the longest single pickle (ms) and how many took over 1 ms
        self.transport_stats: dict[str, Any] | None = None
        self.results_data: dict[str, Any] | None = None
        self.realtime_priority: bool | None = None
        #: whether the session ran in the warm spare process (its imports done before Start)
        self.warm_start = False
        #: the session process's pid (from its "ready" message)
        self.child_pid: int | None = None
        self._phase: str | None = None
        self._phase_elapsed = 0.0
        self._phase_duration: float | None = None
        self._done = threading.Event()
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._proc: Any = None
        self._cmd_conn: Any = None
        self._pending_events: list[tuple] = []
        #: the protocol's reason not to advance now, from the child's latest live frame (``advance_blocked``)
        self._advance_blocked: str | None = None
        #: the phase that reason was computed in (a state document of the next phase can arrive before the next
        #: live frame: the reason is then the previous phase's)
        self._advance_blocked_phase: str | None = None

    # -- interface used by the session manager ---------------------------------------------------------
    def command(self, name: str, user_id: int | None = None, **data: Any) -> None:
        with self._lock:
            check(name, self.state)
            if (name == "advance" and self._advance_blocked_phase is not None
                    and self._advance_blocked_phase != self._phase):
                # refuse rather than guess: within one live frame (<= 1/live_fps s) the child says whether it may
                raise CommandRefused(name, self.state, f"phase {self._phase} has just started; try again in a moment")
            if name == "advance" and self._advance_blocked:
                # the child's loop refuses it too (an event): this answers the caller with the reason (409)
                raise CommandRefused(name, self.state, self._advance_blocked)
            if name == "start":
                self._spawn()
                self.state = SessionState.RUNNING
                return
        self._send(("command", name, user_id, data))

    def event(self, kind: str, message: str, data: Mapping[str, Any] | None = None, user_id: int | None = None) -> None:
        msg = ("event", kind, message, dict(data or {}), user_id)
        if self._cmd_conn is None:
            self._pending_events.append(msg)
        else:
            self._send(msg)

    def estop(self, user_id: int | None = None) -> None:
        self._send(("estop", user_id))

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    @property
    def done(self) -> bool:
        return self._done.is_set()

    def status(self) -> dict[str, Any]:
        return {"state": self.state.value, "phase": self._phase, "phase_elapsed_s": round(self._phase_elapsed, 6),
                "phase_duration_s": self._phase_duration, "t_s": round(self.t_s, 6), "reason": self.reason}

    # -- internals -------------------------------------------------------------------------------------
    def _send(self, msg: tuple) -> None:
        conn = self._cmd_conn
        if conn is None:
            return
        try:
            conn.send(msg)
        except (OSError, ValueError):
            log.warning("session %s process unreachable for %s", self.session_id, msg[0])

    def _spawn(self) -> None:
        spare = SPARES.take()
        if spare is not None:
            try:
                spare.cmd_parent.send(("spec", self.spec))
            except (OSError, ValueError):
                spare.close()
                spare = None
        if spare is not None:  # warm: its imports are done
            self._proc, docs_parent, cmd_parent = spare.proc, spare.docs_parent, spare.cmd_parent
            self.warm_start = True
        else:
            docs_parent, docs_child = _CTX.Pipe(duplex=False)
            cmd_child, cmd_parent = _CTX.Pipe(duplex=False)
            self._proc = _CTX.Process(target=_child_main, args=(self.spec, docs_child, cmd_child),
                                      name=f"session-{self.session_id}", daemon=True)
            self._proc.start()
            docs_child.close()
            cmd_child.close()
        self._cmd_conn = cmd_parent
        for msg in self._pending_events:
            self._send(msg)
        self._pending_events.clear()
        threading.Thread(target=self._receive, args=(docs_parent,), daemon=True,
                         name=f"session-{self.session_id}-rx").start()

    def _dispatch(self, doc: Document) -> None:
        if isinstance(doc, StateDoc):
            self.state = SessionState(doc.state)
            self._phase = doc.phase
            self.t_s = doc.t_s
            if doc.reason is not None:
                self.reason = doc.reason
        elif isinstance(doc, LiveDoc):
            self.t_s = doc.t_s
            self._phase = doc.phase
            self._phase_elapsed = doc.phase_elapsed_s
            self._phase_duration = doc.phase_duration_s
            self._advance_blocked = doc.live.advance_blocked
            self._advance_blocked_phase = doc.phase
        elif isinstance(doc, RunStop):
            self.state = SessionState(doc.state)
            self.reason = doc.reason
            self.results_data = doc.results
            self.t_s = doc.t_s
        for sub in self.subscribers:
            try:
                sub(doc)
            except Exception:
                log.exception("subscriber failed")

    def _live(self, frame: EncodedFrame) -> None:
        """An encoded live frame: what :meth:`_dispatch` takes from a ``LiveDoc``, then to ``on_live``."""
        head = frame.head
        self.t_s = head["t_s"]
        self._phase = head["phase"]
        self._phase_elapsed = head["phase_elapsed_s"]
        self._phase_duration = head["phase_duration_s"]
        self._advance_blocked = frame.advance_blocked
        self._advance_blocked_phase = head["phase"]
        if self.on_live is not None:
            try:
                self.on_live(frame)
            except Exception:
                log.exception("live frame sink failed")

    def _receive(self, conn: Connection) -> None:
        stopped = False
        try:
            while True:
                try:
                    kind, payload = conn.recv()
                except (EOFError, OSError):
                    break
                except Exception:  # a message torn by the child's death
                    log.exception("session %s: unreadable message from its process", self.session_id)
                    break
                messages = [pickle.loads(b) for b in payload] if kind == "batch" else [(kind, payload)]
                exited = False
                for kind, payload in messages:
                    stopped, exited = self._handle(kind, payload, stopped)
                    if exited:
                        break
                if exited:
                    break
        finally:
            if not stopped:
                # the child died without ending the session: its actuators are no longer commanded
                reason = "session process died"
                self._dispatch(RunStop(self.session_id, SessionState.FAULTED.value, reason, self.t_s,
                                       {"error": reason, "partial": True}))
            # this session's descriptors go with it (pipes, the process's sentinel): the service runs session
            # after session, and the soak counted ~3 descriptors more per realtime session before
            conn.close()
            if self._cmd_conn is not None:
                self._cmd_conn.close()
            if self._proc is not None:
                self._proc.join(5)
                if self._proc.exitcode is not None:
                    self._proc.close()
            self._done.set()

    def _handle(self, kind: str, payload: Any, stopped: bool) -> tuple[bool, bool]:
        """One message from the child; returns (session stopped, child exited)."""
        if kind == "doc":
            self._dispatch(payload)
            stopped = stopped or isinstance(payload, RunStop)
        elif kind == "live":
            self._live(from_wire(payload))
        elif kind == "ready":
            self.realtime_priority = payload["realtime_priority"]
            self.child_pid = payload["pid"]
            self._ready.set()
        elif kind == "lateness":
            self.clock_t0_perf_s, self.lateness_s = payload
        elif kind == "transport":
            self.transport_stats = payload
        elif kind == "error":
            self._dispatch(RunStop(self.session_id, SessionState.FAULTED.value, payload, 0.0,
                                   {"error": payload, "partial": True}))
            stopped = True
        elif kind == "exit":
            return stopped, True
        return stopped, False

"""Untrusted work out of the web process: a small pool of sandboxed worker processes.

Parsing an uploaded file (ezc3d, CSV) and the control-design computations run native code on data that anyone
with a login sends.  A C3D file with one byte changed made ezc3d segfault inside the web process (the whole
service died and running sessions ended ``interrupted``), and a loop-shaping request made slycot's ``td04ad`` spin
while holding the GIL, so that only ``kill -9`` recovered the service.  Here each such job runs in a worker
process instead:

- **Workers** are started with ``spawn`` (the web process has threads: never ``fork`` it), up to
  ``SandboxLimits.workers`` of them, on demand, and are reused.  A worker that dies (signal, exit) is replaced;
  one that dies before it acknowledged a job (killed while idle) costs that job nothing: the job goes to another.
- **Limits** per worker: ``RLIMIT_AS`` = the address space its imports took plus ``memory_bytes`` (a larger
  allocation is a ``MemoryError`` or a ``bad_alloc`` inside the worker, not the web process swapping), no core
  files, and before each job a soft ``RLIMIT_CPU`` of ``cpu_s`` seconds more than it has used (SIGXCPU ends a
  spin even if the web process is gone).  The web process waits at most ``timeout_s`` of wall-clock time and then
  kills the worker with SIGKILL (a spin in C that holds the GIL ignores SIGTERM handlers).
- **Admission**: at most ``workers + max_queued`` jobs are admitted at once; one more is refused at once
  (:class:`SandboxBusy`), and an admitted job that finds no free worker within ``queue_wait_s`` is refused too.

Outcomes are exceptions with the answer they deserve (:meth:`SandboxError.answer`): 422 for input the job
rejected (``ValueError``, a numerical failure, memory) or that crashed the worker, 503 with ``Retry-After`` for a
timeout or when every worker is busy, 500 for a bug (an unexpected exception, logged with the worker's traceback).

Why not a library: ``concurrent.futures``/``loky`` pools break as a whole when one worker dies and have no
per-job timeout; pebble 5.2 kills with SIGTERM first (a 3 s grace that a C spin does not honour) and treats a
worker dying while no job runs as a broken pool (``find_expired_task`` raises ``BrokenProcessPool``).  What is
needed here is small: one pipe per worker, an acknowledgement, ``poll`` with a timeout and SIGKILL.

This module imports only the standard library at the top, so that a worker starts from a small, known set of
imports (``SandboxLimits.preload``) and nothing of the web stack.
"""

from __future__ import annotations

import atexit
import importlib
import logging
import math
import multiprocessing as mp
import os
import pickle
import queue
import resource
import signal
import threading
import time
import traceback
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any, Callable

log = logging.getLogger(__name__)
_CTX = mp.get_context("spawn")

#: the modules a worker imports before it says it is ready: every job's code, so that no job pays for imports
DEFAULT_PRELOAD = (
    "numpy",
    "scipy.signal",
    "ezc3d",
    "backend.domain.analysis.marker_io",
    "backend.domain.analysis.gait_export",
    "backend.domain.design.arx",
    "backend.domain.design.fractional",
    "backend.domain.design.loopshaping",
    "backend.domain.design.nugap",
    "backend.domain.design.rst_design",
)


@dataclass(frozen=True)
class SandboxLimits:
    """Size of the pool and the limits of each job (the defaults suit the 2-core development machine)."""

    workers: int = 2
    #: admitted jobs beyond ``workers`` that may wait for a free worker
    max_queued: int = 2
    #: how long an admitted job waits for a free worker before it is refused (503)
    queue_wait_s: float = 10.0
    #: wall-clock time a job may take before its worker is killed (503); a call may ask for less or more
    timeout_s: float = 30.0
    #: CPU seconds a job may use (RLIMIT_CPU, soft); at least the wall-clock timeout of the call
    cpu_s: int = 30
    #: address space a worker may take beyond what its imports took (RLIMIT_AS)
    memory_bytes: int = 1024 * 1024 * 1024
    #: a worker is replaced after this many jobs (bounds slow leaks in native code)
    max_jobs_per_worker: int = 500
    #: how long a new worker may take to import ``preload`` and say it is ready
    start_timeout_s: float = 60.0
    #: the ``Retry-After`` of a 503
    retry_after_s: int = 5
    preload: tuple[str, ...] = field(default=DEFAULT_PRELOAD)


# ---------------------------------------------------------------------------------------------------------
# outcomes
# ---------------------------------------------------------------------------------------------------------
class SandboxError(Exception):
    """A job that gave no result; :meth:`answer` is the HTTP answer it deserves (status, detail, headers)."""

    status_code = 503

    def __init__(self, message: str, retry_after_s: int = 5) -> None:
        super().__init__(message)
        self.message = message
        self.retry_after_s = retry_after_s

    def answer(self, loc: list[str | int]) -> tuple[int, Any, dict[str, str]]:
        """``(status, detail, headers)``: 422 with a field-level message at ``loc``, or 503 with Retry-After."""
        if self.status_code == 422:
            return 422, [{"loc": loc, "msg": self.message, "type": "value_error"}], {}
        if self.status_code == 503:
            return 503, self.message, {"Retry-After": str(self.retry_after_s)}
        return self.status_code, "internal error; nothing was changed by this request", {}


class SandboxBusy(SandboxError):
    """Every worker is busy and the queue is full (or no worker freed up in time): try again later."""


class SandboxTimeout(SandboxError):
    """The job ran past its wall-clock timeout or its CPU-time limit; its worker was killed."""


class SandboxCrashed(SandboxError):
    """The worker died while it ran the job (a signal such as SIGSEGV, or an exit): the input crashed the code."""

    status_code = 422


class JobRejected(SandboxError):
    """The job raised ``ValueError`` (bad input), a numerical error or ``MemoryError``: its message says why."""

    status_code = 422


class JobFailed(SandboxError):
    """The job raised something unexpected (a bug): 500; ``remote_traceback`` is the worker's traceback."""

    status_code = 500

    def __init__(self, message: str, remote_traceback: str = "") -> None:
        super().__init__(message)
        self.remote_traceback = remote_traceback


# ---------------------------------------------------------------------------------------------------------
# the worker process
# ---------------------------------------------------------------------------------------------------------
def _address_space_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")


def _outcome(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> tuple[str, Any]:
    try:
        return "ok", fn(*args, **kwargs)
    except MemoryError:
        return "memory", "the input needs more memory than a job may use"
    except ValueError as exc:
        return "invalid", str(exc)
    except ArithmeticError as exc:
        return "numeric", f"the computation failed numerically: {exc}"
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which logs it and answers 500
        return "error", (f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _worker_main(conn: Connection, memory_bytes: int, preload: tuple[str, ...]) -> None:
    """Entry point of a worker: limits, imports, then jobs until the pipe closes (or ``None`` arrives)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in a terminal reaches the group; the parent decides
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    for name in preload:
        importlib.import_module(name)
    limit = _address_space_bytes() + memory_bytes
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    try:
        conn.send(("ready", os.getpid()))
    except OSError:  # the parent gave up on this worker (closed, or start-up too slow)
        return
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        conn.send(("started",))
        try:
            job = pickle.loads(data)
        except Exception as exc:  # noqa: BLE001
            conn.send(("error", (f"the job could not be unpickled: {exc}", traceback.format_exc())))
            continue
        if job is None:
            return
        fn, args, kwargs, cpu_s = job
        usage = resource.getrusage(resource.RUSAGE_SELF)
        soft = int(math.ceil(usage.ru_utime + usage.ru_stime)) + int(cpu_s)
        hard = resource.getrlimit(resource.RLIMIT_CPU)[1]
        resource.setrlimit(resource.RLIMIT_CPU, (soft if hard == resource.RLIM_INFINITY else min(soft, hard), hard))
        kind, value = _outcome(fn, args, kwargs)
        try:
            conn.send((kind, value))
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            conn.send(("error", (f"the job's result could not be pickled: {exc}", traceback.format_exc())))


# ---------------------------------------------------------------------------------------------------------
# the parent's side
# ---------------------------------------------------------------------------------------------------------
class _Worker:
    def __init__(self, limits: SandboxLimits) -> None:
        parent, child = _CTX.Pipe(duplex=True)
        self.proc = _CTX.Process(target=_worker_main, args=(child, limits.memory_bytes, limits.preload),
                                 name="rehabloop-sandbox", daemon=True)
        self.started = time.monotonic()
        self.proc.start()
        child.close()
        self.conn = parent
        self.jobs = 0
        self.ready_s: float | None = None

    @property
    def pid(self) -> int | None:
        return self.proc.pid

    def wait_ready(self, timeout_s: float) -> bool:
        try:
            if self.conn.poll(timeout_s) and self.conn.recv()[0] == "ready":
                self.ready_s = time.monotonic() - self.started
                return True
        except (EOFError, OSError):
            pass
        return False

    def kill(self) -> int | None:
        """SIGKILL (a worker holds no state worth a graceful end) and reap; returns the exit code."""
        if self.proc.exitcode is None and self.proc.pid is not None:
            try:
                os.kill(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.join(5)
        self.conn.close()
        return self.proc.exitcode

    def reap(self) -> int | None:
        """Exit code of a worker whose pipe closed (it died)."""
        self.proc.join(5)
        return self.kill()


def _signal_name(exitcode: int | None) -> str:
    if exitcode is None:
        return "an unknown cause"
    if exitcode < 0:
        try:
            return signal.Signals(-exitcode).name
        except ValueError:
            return f"signal {-exitcode}"
    return f"exit code {exitcode}"


class Sandbox:
    """A pool of sandboxed worker processes; :meth:`run` (blocking) or :meth:`run_async` one job in it."""

    def __init__(self, limits: SandboxLimits | None = None) -> None:
        self.limits = limits or SandboxLimits()
        self._slots = threading.BoundedSemaphore(self.limits.workers + self.limits.max_queued)
        self._idle: queue.LifoQueue[_Worker] = queue.LifoQueue()
        self._lock = threading.Lock()
        self._workers: set[_Worker] = set()  # started or ready, busy or idle
        self._starting = 0
        self._closed = False
        #: counters for tests, health and benches
        self.stats: dict[str, Any] = {"started": 0, "replaced": 0, "crashed": 0, "timeouts": 0, "busy": 0,
                                      "ready_s": []}

    # -- workers ------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Start every worker now (in the background) instead of on the first jobs."""
        with self._lock:
            missing = self.limits.workers - len(self._workers)
        for _ in range(max(0, missing)):
            self._spawn()

    def _spawn(self) -> None:
        with self._lock:
            if self._closed or len(self._workers) >= self.limits.workers:
                return
            w = _Worker(self.limits)
            self._workers.add(w)
            self._starting += 1
            self.stats["started"] += 1
        threading.Thread(target=self._wait_ready, args=(w,), name="sandbox-start", daemon=True).start()

    def _wait_ready(self, w: _Worker) -> None:
        ready = w.wait_ready(self.limits.start_timeout_s)
        with self._lock:
            self._starting -= 1
            if ready and not self._closed:
                self.stats["ready_s"].append(w.ready_s)
                self._idle.put(w)
                return
        if not ready and not self._closed:
            log.error("a sandbox worker did not start (%s)", _signal_name(w.proc.exitcode))
        self._forget(w)

    def _forget(self, w: _Worker) -> int | None:
        code = w.kill()
        with self._lock:
            self._workers.discard(w)
        return code

    def _replace(self, w: _Worker) -> int | None:
        code = self._forget(w)
        self.stats["replaced"] += 1
        self._spawn()
        return code

    def _acquire(self, deadline: float) -> _Worker:
        """A live idle worker, waiting until ``deadline`` for a busy one (or longer for one that is starting, up
        to ``start_timeout_s``: on a loaded machine the imports alone can take more than ``queue_wait_s``)."""
        start_deadline = time.monotonic() + self.limits.start_timeout_s
        while True:
            try:
                w = self._idle.get_nowait()
            except queue.Empty:
                self._spawn()  # no-op when every worker is already there (busy or starting)
                try:
                    w = self._idle.get(timeout=0.05)
                except queue.Empty:
                    now = time.monotonic()
                    if now < deadline or (self._starting > 0 and now < start_deadline):
                        continue
                    self.stats["busy"] += 1
                    raise SandboxBusy("every analysis worker is busy; try again shortly",
                                      self.limits.retry_after_s) from None
            if w.proc.is_alive():
                return w
            self._replace(w)  # died while idle: replaced, and the job takes another

    def pids(self) -> list[int]:
        """Process ids of the live workers (for tests and benches)."""
        with self._lock:
            return sorted(w.pid for w in self._workers if w.pid is not None and w.proc.is_alive())

    # -- jobs ---------------------------------------------------------------------------------------------
    def run(self, fn: Callable[..., Any], *args: Any, timeout_s: float | None = None, cpu_s: int | None = None,
            **kwargs: Any) -> Any:
        """Run ``fn(*args, **kwargs)`` in a worker and return its result; raises a :class:`SandboxError`.

        ``timeout_s`` is the wall-clock limit (default ``limits.timeout_s``); ``cpu_s`` the CPU-time limit, by
        default a little more than the wall-clock one (it is the backstop for a worker whose parent is gone).
        ``fn`` and its arguments are pickled (``fn`` must be a module-level function).  Blocking: call it from a
        thread (:meth:`run_async` does)."""
        if self._closed:
            raise SandboxBusy("the service is shutting down", self.limits.retry_after_s)
        timeout = float(timeout_s if timeout_s is not None else self.limits.timeout_s)
        if cpu_s is None:
            cpu_s = max(self.limits.cpu_s, int(math.ceil(timeout)) + 1)
        payload = pickle.dumps((fn, args, kwargs, cpu_s), protocol=pickle.HIGHEST_PROTOCOL)
        if not self._slots.acquire(blocking=False):
            self.stats["busy"] += 1
            raise SandboxBusy("every analysis worker is busy and the queue is full; try again shortly",
                              self.limits.retry_after_s)
        try:
            deadline = time.monotonic() + self.limits.queue_wait_s
            for _ in range(self.limits.workers + 2):
                w = self._acquire(deadline)
                if self._begin(w, payload):
                    return self._finish(w, timeout, cpu_s)
            raise SandboxBusy("no analysis worker could take the job; try again shortly", self.limits.retry_after_s)
        finally:
            self._slots.release()

    async def run_async(self, fn: Callable[..., Any], *args: Any, timeout_s: float | None = None,
                        **kwargs: Any) -> Any:
        """:meth:`run` from a worker thread, so that the event loop never waits for the job."""
        import functools

        import anyio.to_thread

        return await anyio.to_thread.run_sync(functools.partial(self.run, fn, *args, timeout_s=timeout_s,
                                                                **kwargs))

    def _begin(self, w: _Worker, payload: bytes) -> bool:
        """Hand the job over; False (worker replaced) if it died before it acknowledged the job."""
        try:
            w.conn.send_bytes(payload)
            if w.conn.poll(10.0) and w.conn.recv() == ("started",):
                w.jobs += 1
                return True
        except (EOFError, OSError):
            pass
        self._replace(w)
        return False

    def _finish(self, w: _Worker, timeout: float, cpu_s: int) -> Any:
        try:
            ready = w.conn.poll(timeout)
            msg = w.conn.recv() if ready else None
        except (EOFError, OSError):
            code = self._replace(w)
            if code == -signal.SIGXCPU:
                self.stats["timeouts"] += 1
                raise SandboxTimeout(f"the computation used more than {cpu_s} s of CPU time and was "
                                     "stopped", self.limits.retry_after_s) from None
            self.stats["crashed"] += 1
            raise SandboxCrashed(f"the input crashed the analysis worker ({_signal_name(code)}); nothing else "
                                 "was affected") from None
        if msg is None:
            self._replace(w)
            self.stats["timeouts"] += 1
            raise SandboxTimeout(f"the computation took longer than {timeout:g} s and was stopped",
                                 self.limits.retry_after_s)
        if w.jobs >= self.limits.max_jobs_per_worker:
            self._replace(w)
        else:
            self._idle.put(w)
        kind, value = msg
        if kind == "ok":
            return value
        if kind in ("invalid", "numeric", "memory"):
            raise JobRejected(str(value))
        message, remote = value
        raise JobFailed(message, remote)

    def close(self) -> None:
        """Stop every worker (a running job's caller gets :class:`SandboxCrashed` or :class:`SandboxBusy`)."""
        with self._lock:
            self._closed = True
            workers = list(self._workers)
        for w in workers:
            self._forget(w)


# ---------------------------------------------------------------------------------------------------------
# the process-wide pool and small job helpers
# ---------------------------------------------------------------------------------------------------------
_default: Sandbox | None = None
_default_lock = threading.Lock()


def default_sandbox() -> Sandbox:
    """The web process's pool (created on first use, closed at exit); an app may set ``app.state.sandbox``."""
    global _default
    with _default_lock:
        if _default is None:
            _default = Sandbox()
            atexit.register(_default.close)
        return _default


def call_to_dict(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs).to_dict()`` inside the worker: the design functions return dataclasses whose plain
    dict is all the caller needs (smaller to send back than the dataclass with its arrays)."""
    return fn(*args, **kwargs).to_dict()

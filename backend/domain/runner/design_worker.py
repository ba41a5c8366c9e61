"""A session's design process: isolated design steps (``ctx.design(..., isolate=True)``) run here, under RealClock.

Why a process: the session's worker *thread* shares the loop's GIL, and a design's C code (slycot's Riccati solvers
in the rope force-loop design) holds it for milliseconds at a time; the loop then waits (5 ms on a quiet machine,
85 ms at load average 6.6, measured before phase B with ``bench/bench_tick_phase_changes.py``).  Here the design
has its own interpreter, at ordinary priority.

Why not ``multiprocessing``/``ProcessPoolExecutor``: a realtime session already runs in a daemonic
``multiprocessing`` process (``backend/services/process_runner.py``), and those may not have children.  So this is
a plain ``subprocess`` speaking length-prefixed pickles over its stdin/stdout: ``(fn, args)`` in, ``("ok",
result)`` or ``("error", exception)`` out, one job at a time.  ``fn`` must be a module-level function (pickled by
reference) and ``args`` small: they are pickled in a helper thread, not the loop's.

Run as ``python -m backend.domain.runner.design_worker MODULE`` (the protocol's module, imported first).
"""

from __future__ import annotations

import importlib
import os
import pickle
import struct
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from typing import IO, Any, Callable, TypeVar

T = TypeVar("T")
_HEADER = struct.Struct("<Q")


def _send(stream: IO[bytes], obj: object) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _receive(stream: IO[bytes]) -> Any:
    head = stream.read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise EOFError("the design process closed its pipe")
    (n,) = _HEADER.unpack(head)
    data = stream.read(n)
    if len(data) < n:
        raise EOFError("the design process closed its pipe mid-answer")
    return pickle.loads(data)


class DesignProcess:
    """The parent's side: one child process, jobs in submission order, each a :class:`Future`."""

    def __init__(self, protocol_module: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "backend.domain.runner.design_worker", protocol_module],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        #: one thread talks to the child: jobs go one at a time, in submission order
        self._pipe = ThreadPoolExecutor(max_workers=1, thread_name_prefix="design-process-pipe")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def submit(self, fn: Callable[..., T], *args: Any) -> "Future[T]":
        return self._pipe.submit(self._call, fn, args)

    def _call(self, fn: Callable[..., T], args: tuple[Any, ...]) -> T:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        _send(self.proc.stdin, (fn, args))
        status, value = _receive(self.proc.stdout)
        if status == "error":
            raise value
        return value

    def close(self) -> None:
        self._pipe.shutdown(wait=False, cancel_futures=True)
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
            self.proc.wait(timeout=2.0)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()


def main() -> None:
    """The child: ordinary priority, the protocol's module imported, then jobs until stdin closes."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    if len(sys.argv) > 1:
        importlib.import_module(sys.argv[1])
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # a job that prints must not corrupt the answers
    while True:
        try:
            fn, args = _receive(stdin)
        except EOFError:
            return
        try:
            answer: tuple[str, Any] = ("ok", fn(*args))
        except Exception as exc:  # noqa: BLE001 - handed back to the session as the design's failure
            answer = ("error", exc)
        try:
            _send(stdout, answer)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:  # a result that cannot travel
            _send(stdout, ("error", RuntimeError(f"the design's result cannot be sent back: {exc}")))


if __name__ == "__main__":
    main()

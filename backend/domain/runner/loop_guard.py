"""No design or fit on the control loop's thread: a thread-local mark and the ``@off_loop`` decorator.

A design or model fit (ARX, N4SID, RST, loop shaping, nu-gap, fractional design, model order reduction, the
passive force model, the gait detector's calibration, force-profile learning) takes milliseconds to seconds:
run inside a tick of the 250 Hz loop, it makes that tick late by several control periods (the rope force-loop
design in aba_gait's B start measured 8.6-31.6 ms).  Such work belongs in ``ctx.offload`` (a worker thread
under RealClock), awaited by the phase that needs it (``phase_may_end``).

This module makes the rule checkable:

* the runner marks its thread while the loop runs (:func:`loop_thread`), from the first tick to the loop's
  end, phase transitions included (results, computed after the loop, are not marked);
* ``ctx.offload`` clears the mark while its job runs (:func:`offloaded`): under SimClock the job runs at once
  in the loop's thread, and still counts as off the loop because it went through ``offload``;
* every design and fit entry point is decorated with :func:`off_loop`.  In strict mode (env
  ``REHABLOOP_STRICT_LOOP=1``, or :func:`set_strict`; the test suite turns it on in ``tests/conftest.py``) a
  call on the marked thread raises :class:`LoopThreadViolation` and is also kept in :data:`violations`,
  because the runner catches a protocol's exceptions (it faults the session) and an offloaded job's exception
  goes into its future: a test asserts on the list, not only on the session's state.  Off strict mode the
  decorator costs one attribute read and a branch.
"""

from __future__ import annotations

import functools
import os
import threading
from contextlib import contextmanager
from typing import Callable, Iterator, ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")

_ENV = "REHABLOOP_STRICT_LOOP"


class LoopThreadViolation(RuntimeError):
    """A design or fit was called on the control loop's thread, not through ``ctx.offload``."""


class _Mark(threading.local):
    on_loop: bool = False


_mark = _Mark()
_strict: bool = os.environ.get(_ENV, "").strip().lower() in ("1", "true", "yes", "on")
#: every violation seen in strict mode (qualified function names), for tests to assert on
violations: list[str] = []


def set_strict(on: bool) -> None:
    """Turn strict mode on or off (tests; the service reads ``REHABLOOP_STRICT_LOOP`` at import)."""
    global _strict
    _strict = bool(on)


def is_strict() -> bool:
    return _strict


def on_loop_thread() -> bool:
    """Whether the calling thread is a runner's loop thread outside an offloaded job."""
    return _mark.on_loop


@contextmanager
def loop_thread() -> Iterator[None]:
    """Mark the calling thread as a control loop's for the block (the runner's ``_loop``)."""
    previous = _mark.on_loop
    _mark.on_loop = True
    try:
        yield
    finally:
        _mark.on_loop = previous


def loop_ended() -> None:
    """Clear the mark for the rest of the marked block: the loop is over (the results and ``on_stop`` that
    follow run after the last tick, at an ordinary priority, and may fit models)."""
    _mark.on_loop = False


@contextmanager
def offloaded() -> Iterator[None]:
    """Clear the mark for the block: a job handed to ``ctx.offload`` (run at once under SimClock)."""
    previous = _mark.on_loop
    _mark.on_loop = False
    try:
        yield
    finally:
        _mark.on_loop = previous


def off_loop(fn: Callable[P, R]) -> Callable[P, R]:
    """Decorate a design or fit entry point: in strict mode, calling it on a loop thread raises
    :class:`LoopThreadViolation` (and is recorded in :data:`violations`)."""
    name = f"{fn.__module__}.{fn.__qualname__}"

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        if _strict and _mark.on_loop:
            violations.append(name)
            raise LoopThreadViolation(
                f"{name} called on the control loop's thread: run it through ctx.offload and await it in "
                "phase_may_end (backend/domain/runner/loop_guard.py)")
        return fn(*args, **kwargs)

    wrapper.__off_loop__ = True  # type: ignore[attr-defined]
    return wrapper

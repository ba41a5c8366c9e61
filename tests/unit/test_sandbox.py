"""The sandbox pool (backend/services/sandbox.py): a crash, a spin in C with the GIL held, a worker killed while
idle, a full pool and an over-large allocation each cost one job, and the pool goes on serving."""

from __future__ import annotations

import ctypes
import os
import signal
import threading
import time
from typing import Iterator

import pytest

from backend.domain.design.loopshaping import design_loopshaping
from backend.services.sandbox import (
    JobFailed,
    JobRejected,
    Sandbox,
    SandboxBusy,
    SandboxCrashed,
    SandboxLimits,
    SandboxTimeout,
    call_to_dict,
)

# issue 11, finding 3: this request made slycot's td04ad spin with the GIL held, in the web process, for good
TD04AD_PLANT = {"num": [1e308], "den": [1e-308, 1]}
TD04AD_WEIGHT = {"num": [1e308], "den": [1, 1]}


@pytest.fixture(scope="module")
def sandbox() -> Iterator[Sandbox]:
    sb = Sandbox(SandboxLimits(workers=2, max_queued=2, queue_wait_s=60.0))
    yield sb
    sb.close()


def _wait_for_pids(sb: Sandbox, n: int, timeout_s: float = 60.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while len(sb.pids()) < n:
        assert time.monotonic() < deadline, "the pool did not start its workers"
        time.sleep(0.05)
    return sb.pids()


def test_result_and_rejection(sandbox: Sandbox) -> None:
    assert sandbox.run(pow, 2, 10) == 1024
    assert sandbox.run(os.getpid) != os.getpid()  # not in this process
    with pytest.raises(JobRejected, match="invalid literal"):
        sandbox.run(int, "not a number")  # ValueError: the input's fault, 422
    with pytest.raises(JobFailed) as info:
        sandbox.run(os.listdir, 12345)  # an unexpected exception type: a bug, 500, with the worker's traceback
    assert "Traceback" in info.value.remote_traceback


def test_a_crash_costs_one_job(sandbox: Sandbox) -> None:
    with pytest.raises(SandboxCrashed, match="SIGSEGV"):
        sandbox.run(ctypes.string_at, 0)  # reads address 0: a segfault, as ezc3d on a mutated C3D
    assert sandbox.run(pow, 3, 3) == 27
    _wait_for_pids(sandbox, 2)
    assert sandbox.stats["crashed"] >= 1


def test_a_spin_with_the_gil_held_is_killed_at_its_timeout(sandbox: Sandbox) -> None:
    sandbox.run(pow, 1, 1)
    t0 = time.monotonic()
    with pytest.raises(SandboxTimeout, match="longer than 2 s"):
        sandbox.run(call_to_dict, design_loopshaping, TD04AD_PLANT, TD04AD_WEIGHT, timeout_s=2.0)
    elapsed = time.monotonic() - t0
    assert 2.0 <= elapsed < 6.0
    assert sandbox.run(pow, 2, 5) == 32  # the pool goes on serving


def test_the_cpu_time_limit_stops_a_spin(sandbox: Sandbox) -> None:
    with pytest.raises(SandboxTimeout, match="CPU time"):
        sandbox.run(sum, range(10**12), timeout_s=60.0, cpu_s=1)  # a C loop holding the GIL; SIGXCPU ends it
    assert sandbox.run(pow, 2, 2) == 4


def test_a_worker_killed_by_a_signal_is_replaced(sandbox: Sandbox) -> None:
    _wait_for_pids(sandbox, 2)
    before = sandbox.pids()
    victim = sandbox.run(os.getpid)
    os.kill(victim, signal.SIGKILL)  # e.g. the kernel's OOM killer, while the worker is idle
    for _ in range(4):  # every job succeeds: one sent to the dead worker goes to another
        assert sandbox.run(pow, 2, 3) == 8
    after = _wait_for_pids(sandbox, 2)
    assert victim not in after and len(after) == 2 and after != before


def test_memory_limit(sandbox: Sandbox) -> None:
    with pytest.raises(JobRejected, match="more memory"):
        sandbox.run(bytearray, 4 * 1024**3)
    assert sandbox.run(len, bytearray(50 * 1024**2)) == 50 * 1024**2  # an ordinary allocation still works


def test_a_full_pool_refuses_at_once() -> None:
    sb = Sandbox(SandboxLimits(workers=1, max_queued=0, queue_wait_s=60.0, retry_after_s=7, preload=()))
    try:
        sb.run(pow, 1, 1)  # the worker is up
        busy = threading.Thread(target=sb.run, args=(time.sleep, 3.0))
        busy.start()
        time.sleep(0.5)
        t0 = time.monotonic()
        with pytest.raises(SandboxBusy) as info:
            sb.run(pow, 2, 2)
        assert time.monotonic() - t0 < 0.5
        assert info.value.answer(["body"]) == (503, info.value.message, {"Retry-After": "7"})
        busy.join()
        assert sb.run(pow, 2, 2) == 4
    finally:
        sb.close()

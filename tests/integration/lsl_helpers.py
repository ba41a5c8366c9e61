"""Helpers of the LSL bridge tests: a device emulator process, an LSL station, a realtime runner over it.

Every LSL use goes through ``backend.drivers.lsl._pylsl`` (the loopback-only configuration); the emulator is the
real ``rehabloop device-emulator`` command in its own process.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import RealClock
from backend.domain.runner.documents import Document
from backend.domain.runner.runner import SessionRunner
from backend.drivers.lsl.config import emulator_config
from backend.drivers.lsl.station import LslStation
from sim_devices import presets as sim_presets

ROOT = Path(__file__).resolve().parents[2]
_names = iter(range(1_000_000))


def unique_name(kind: str) -> str:
    """A source id no other test (or engineer's run) on this machine uses."""
    return f"test-{kind}-{os.getpid()}-{next(_names)}"


class ScaledClock(RealClock):
    """A RealClock whose session time runs ``scale`` times faster than the wall (accelerated bridge tests: the
    emulator runs with the same ``--time-scale``, so both ends agree on session time)."""

    def __init__(self, scale: float) -> None:
        super().__init__()
        self.scale = scale

    def now(self) -> float:
        return super().now() * self.scale

    def sleep_until(self, t_s: float) -> float:
        return super().sleep_until(t_s / self.scale) * self.scale


def start_emulator(kind: str, preset: str, seed: int = 1, *flags: str, name: str | None = None,
                   time_scale: float = 1.0) -> tuple[str, subprocess.Popen[str]]:
    """Start ``rehabloop device-emulator`` in its own process (not yet ready: :func:`wait_ready`)."""
    name = name or unique_name(kind)
    cmd = [sys.executable, "-m", "backend.cli", "device-emulator", kind, "--preset", preset, "--seed", str(seed),
           "--name", name, "--time-scale", str(time_scale), "--duration", "120", *flags]
    return name, subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def wait_ready(proc: subprocess.Popen[str]) -> None:
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert "ready" in line, f"emulator did not start: {line!r}"
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # keep its pipe drained


def stop_emulators(procs: Sequence[subprocess.Popen[str]], *, kill: bool = False) -> None:
    """SIGTERM (the app closes its outlets) or, ``kill``, SIGKILL (a pulled plug: no waiting for liblsl)."""
    for proc in procs:
        if proc.poll() is None:
            proc.kill() if kill else proc.terminate()
    for proc in procs:
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def emulator(kind: str, preset: str, seed: int = 1, *flags: str, name: str | None = None,
             time_scale: float = 1.0) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    """``rehabloop device-emulator`` in its own process, ready when this yields ``(name, process)``."""
    name, proc = start_emulator(kind, preset, seed, *flags, name=name, time_scale=time_scale)
    try:
        wait_ready(proc)
        yield name, proc
    finally:
        stop_emulators([proc])


@contextlib.contextmanager
def emulators(specs: Mapping[str, tuple[str, str, int, tuple[str, ...]]]) -> Iterator[dict[str, str]]:
    """Several emulators started at once: ``{key: (kind, preset, seed, flags)}`` -> ``{key: name}``."""
    started = {key: start_emulator(kind, preset, seed, *flags) for key, (kind, preset, seed, flags) in specs.items()}
    try:
        for _, proc in started.values():
            wait_ready(proc)
        yield {key: name for key, (name, _) in started.items()}
    finally:
        stop_emulators([proc for _, proc in started.values()], kill=True)


def lsl_station(kind: str, name: str, **options: Any) -> LslStation:
    info = sim_presets.get(_preset_of(kind)).make_station(0, {}).info
    return LslStation(emulator_config(kind, name, options), info, {})


def _preset_of(kind: str) -> str:
    return next(p.id for p in sim_presets.all_presets() if p.station == kind)


def run_over_lsl(protocol: str, station: LslStation, params: Mapping[str, Any],
                 patient: Mapping[str, Any] | None = None, *, time_scale: float = 1.0,
                 timeout_s: float = 60.0, during: Any = None,
                 during_at_s: float = 1.0) -> tuple[SessionRunner, list[Document]]:
    """One realtime session of ``protocol`` on ``station`` (its loop in a thread), to its end; ``during()`` is
    called from this thread ``during_at_s`` (wall) after the start, while the session runs."""
    definition = default_registry().get(protocol)
    docs: list[Document] = []
    clock = RealClock() if time_scale == 1.0 else ScaledClock(time_scale)
    runner = SessionRunner(session_id=1, definition=definition, params=definition.parse_params(dict(params)),
                           station=station, clock=clock, patient=dict(patient or {}), seed=1,
                           subscribers=[docs.append], live_fps=0)
    runner.command("start")
    if during is not None:
        time.sleep(during_at_s)
        during()
    assert runner.wait(timeout_s), "the session did not end"
    return runner, docs


def alarms(docs: Sequence[Document]) -> list[str]:
    return [getattr(d, "message", "") for d in docs if getattr(d, "kind", None) == "alarm"]


def wait_until(pred: Any, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False

"""CPU per control tick of the runner's own path (everything but the station), in fast simulated time (issue 19).

A SimClock session's CPU is the station's (``read``, ``write``: the simulated plant) plus the runner's own path
(commands, supervisor observe and limit, buffers, the protocol's step, controllers, force governor, flushes).  To
measure the second apart from the first without a clock call per tick (``time.process_time`` costs ~1 us, as much
as a part of the path), each session runs twice:

1. on the simulated station, through a proxy that keeps what each ``read`` returned (total CPU measured);
2. on a replay station that hands the same samples back in the same order and ignores writes (the runner is
   deterministic: it computes the same commands from the same samples, so the replay is the same session; the
   simulator's hooks are those of the first station).  Its CPU is the runner's own path, less the work done once
   off the loop (``offload``, inline under SimClock: fits and designs; the results computed at the end), which is
   measured around those calls and taken off.

``live_fps`` 0 (nobody watches, as in ``rehabloop simulate``).

    .venv/bin/python -m bench.bench_runner_tick [aba_gait,set,...] [--a1 30 --b 60 --a2 30] [--repeat 3]

Compare two trees side by side: run it from each tree's directory in one shell line (``cd /tmp/old && python -m
bench.bench_runner_tick; cd - && ...``: the current directory comes first on ``sys.path``), and quote the load
average it prints.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any, Sequence

from backend.domain.devices.base import Sample
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets


def _default_preset(protocol: str) -> str:
    return next(p.id for p in presets.all_presets() if protocol in p.protocols)


class _Recording:
    """The simulated station, keeping what each ``read`` returned."""

    def __init__(self, station: Any) -> None:
        self._station = station
        self.info = station.info
        self.sim = getattr(station, "sim", None)
        self.reads: list[Sequence[Sample]] = []

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        out = self._station.read(t_s, period_s)
        self.reads.append(out)
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self._station, name)


class _Replay:
    """The recorded samples again, read after read; writes go nowhere."""

    def __init__(self, rec: _Recording, sim: Any) -> None:
        self.info = rec.info
        self.sim = sim
        self._reads = iter(rec.reads)

    def start(self, t_s: float) -> None:
        pass

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        return next(self._reads, ())

    def write(self, t_s: float, period_s: float, commands: Any) -> None:
        pass

    def safe(self) -> None:
        pass

    def stop(self) -> None:
        pass


def _session(protocol: str, params: dict[str, Any], seed: int, station: Any, patient: dict[str, Any],
             off: list[float]) -> SessionRunner:
    d = default_registry().get(protocol)
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(params), station=station,
                      clock=SimClock(), patient=patient, seed=seed, live_fps=0)
    pt = time.process_time
    offload, results = r.offload, r._results

    def timed_offload(fn: Any, *args: Any) -> Any:
        c = pt()
        try:
            return offload(fn, *args)
        finally:
            off[0] += pt() - c

    def timed_results(*args: Any) -> Any:
        c = pt()
        try:
            return results(*args)
        finally:
            off[0] += pt() - c

    r.offload = timed_offload  # type: ignore[method-assign]
    r._results = timed_results  # type: ignore[method-assign]
    return r


def run(protocol: str, params: dict[str, Any], seed: int) -> tuple[float, float, float, int, float]:
    """(total CPU s, the runner's own CPU s (replay), its off-loop CPU s, ticks, simulated s) of one session."""
    preset = presets.get("ndt_patient_1" if protocol == "aba_gait" else _default_preset(protocol))
    pt = time.process_time
    patient = dict(preset.patient)
    rec = _Recording(preset.make_station(seed, patient))
    off1 = [0.0]
    r1 = _session(protocol, params, seed, rec, patient, off1)
    c0 = pt()
    r1.run_blocking()
    total = pt() - c0
    spare = preset.make_station(seed, dict(preset.patient))  # its hooks for the replay (the therapist's pull)
    off = [0.0]
    r2 = _session(protocol, params, seed, _Replay(rec, getattr(spare, "sim", None)), dict(preset.patient), off)
    c0 = pt()
    r2.run_blocking()
    own = pt() - c0 - off[0]
    if r2.results_data != r1.results_data:
        print(f"  (note: the replay's results differ from the session's: {protocol})")
    return total, own, off[0], len(rec.reads), r1.t_s


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("protocols", nargs="?", default="aba_gait")
    ap.add_argument("--a1", type=float, default=30.0)
    ap.add_argument("--b", type=float, default=60.0)
    ap.add_argument("--a2", type=float, default=30.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    for protocol in a.protocols.split(","):
        params = {"a1_s": a.a1, "b_s": a.b, "a2_s": a.a2} if protocol == "aba_gait" else {}
        best: tuple[float, float, float, int, float] | None = None
        for _ in range(a.repeat):
            res = run(protocol, params, a.seed)
            if best is None or res[1] < best[1]:
                best = res
        assert best is not None
        total, own, off, n, sim_s = best
        print(f"{protocol:20s} {sim_s:6.0f} s simulated, {n} ticks: CPU total {total:6.2f} s, runner's per-tick "
              f"path {own:6.2f} s = {own / n * 1e6:6.1f} us/tick (off-loop work {off:5.2f} s not counted; best of "
              f"{a.repeat}; load average {os.getloadavg()[0]:.1f}; {os.getcwd()})", flush=True)


if __name__ == "__main__":
    main()

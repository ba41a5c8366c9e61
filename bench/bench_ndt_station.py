"""The simulated NDT station alone (issue 19): its CPU per simulated second, and whether a change kept it bit-identical.

Runs one ``aba_gait`` session in fast simulated time (SimClock, 250 Hz, ``ndt_patient_1``) and records every call
the runner and the protocol make on the station (``start``, ``read``, ``write``, ``safe``, ``stop``, the
simulator hooks ``rest``/``truth`` and the virtual therapist's ``engage``/``release``/``pull_lb``) with what each
returned.  It prints the station's share of the session's CPU (``read`` + ``write`` against the whole run), then
replays the recorded calls on a fresh station of the same seed, several rounds, and prints the CPU of the station
alone per simulated second.  ``--old DIR`` replays the same calls, side by side in the same run, on another copy of
the station package (e.g. the tree's HEAD: ``mkdir -p /tmp/old/ndt_old && for f in __init__ rope_drive station
therapist walker; do git show HEAD:sim_devices/ndt/$f.py | sed 's/sim_devices\\.ndt\\./ndt_old./g'
> /tmp/old/ndt_old/$f.py; done``, then ``--old /tmp/old``) and checks that every value it returns is bit-identical
(``repr`` of each float, NaN gaps included) to the current station's, ``truth()`` included.

    .venv/bin/python -m bench.bench_ndt_station [--guide trainer|therapist] [--visit single|therapist_then_trainer]
        [--minutes 12] [--seed 1] [--rounds 3] [--old DIR]
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from typing import Any, Callable

from backend.domain.devices.sim_hooks import SimHooks
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets

Call = tuple[Any, ...]


class _TherapistProxy:
    """What the protocol sees as ``ctx.sim.therapist``: the station's therapist, its calls recorded (the station's
    own calls of ``pull_lb`` inside ``read`` are not: they go to the therapist itself)."""

    def __init__(self, therapist: Any, log: list[Call]) -> None:
        self._t, self._log = therapist, log

    @property
    def engaged(self) -> bool:
        return bool(self._t.engaged)

    def engage(self, t_s: float) -> None:
        self._log.append(("engage", t_s))
        self._t.engage(t_s)

    def release(self) -> None:
        self._log.append(("release",))
        self._t.release()

    def pull_lb(self, t_s: float) -> tuple[float, float]:
        self._log.append(("pull_lb", t_s))
        out: tuple[float, float] = self._t.pull_lb(t_s)
        return out


def record(seed: int, params: dict[str, Any]) -> tuple[list[Call], float, float, float]:
    """(calls, session CPU s, station read + write CPU s, simulated s) of one aba_gait session."""
    preset = presets.get("ndt_patient_1")
    patient = dict(preset.patient)
    station: Any = preset.make_station(seed, patient)
    log: list[Call] = []
    spent = [0.0]
    read, write, start, safe, stop = station.read, station.write, station.start, station.safe, station.stop
    pt = time.process_time

    def rec_read(t_s: float, period_s: float) -> Any:
        log.append(("read", t_s, period_s))
        c0 = pt()
        out = read(t_s, period_s)
        spent[0] += pt() - c0
        return out

    def rec_write(t_s: float, period_s: float, commands: Any) -> None:
        log.append(("write", t_s, period_s, dict(commands)))
        c0 = pt()
        write(t_s, period_s, commands)
        spent[0] += pt() - c0

    def rec(name: str, f: Callable[..., Any]) -> Callable[..., Any]:
        def g(*args: Any) -> Any:
            log.append((name, *args))
            return f(*args)
        return g

    station.read, station.write = rec_read, rec_write
    station.start, station.safe, station.stop = rec("start", start), rec("safe", safe), rec("stop", stop)
    station.sim = SimHooks(truth=rec("truth", station.sim.truth), therapist=_TherapistProxy(station.therapist, log),
                           rest=rec("rest", station.sim.rest))
    d = default_registry().get("aba_gait")
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(params), station=station, clock=SimClock(),
                      patient=patient, seed=seed, live_fps=0)
    c0 = pt()
    r.run_blocking()
    return log, pt() - c0, spent[0], r.t_s


def make_station(module: str, seed: int) -> Any:
    """A station of package ``module`` (``sim_devices.ndt`` or a copy) with ``ndt_patient_1``'s parameters."""
    from sim_devices.ndt.presets import PATIENT_1

    st = importlib.import_module(f"{module}.station")
    return st.NdtStation(seed, st.NdtStationParams.model_validate(PATIENT_1.model_dump()))


def replay(module: str, seed: int, calls: list[Call], keep: bool = False) -> tuple[float, list[Any]]:
    """(CPU s, what each call returned if ``keep``) of the recorded calls on a fresh station.  Timed without
    ``keep``: the runner does not keep the samples either (holding 180 000 of them makes the collector's passes,
    and so the figures, grow)."""
    return _replay_on(make_station(module, seed), calls, keep)


def _replay_on(s: Any, calls: list[Call], keep: bool) -> tuple[float, list[Any]]:
    """The replay loop on station ``s`` (one loop for the station and for :func:`replay_overhead`'s null one, so
    that the overhead subtracted is this loop's own)."""
    th = s.therapist
    out: list[Any] = []
    put = out.append if keep else _discard
    read, write = s.read, s.write
    c0 = time.process_time()
    for c in calls:
        name = c[0]
        if name == "read":
            put(read(c[1], c[2]))
        elif name == "write":
            write(c[1], c[2], c[3])
        elif name == "pull_lb":
            put(th.pull_lb(c[1]))
        elif name == "engage":
            th.engage(c[1])
        elif name == "release":
            th.release()
        elif name == "truth":
            put(s.truth())
        else:
            getattr(s, name)(*c[1:])
    return time.process_time() - c0, out


def _discard(x: Any) -> None:
    return None


class _Null:
    """A station (and its therapist) whose every method does nothing: :func:`replay_overhead`'s."""

    def __init__(self) -> None:
        self.therapist = self

    def __getattr__(self, name: str) -> Any:
        return _nothing


def _nothing(*args: Any) -> None:
    return None


def replay_overhead(calls: list[Call]) -> float:
    """CPU s of the replay loop itself (a station whose methods do nothing), subtracted from the figures."""
    return _replay_on(_Null(), calls, False)[0]


def fingerprint(out: list[Any]) -> str:
    """Every returned value as text (``repr`` of a float is exact; NaN reads ``nan``)."""
    parts: list[str] = []
    for o in out:
        if isinstance(o, (list, tuple)) and o and hasattr(o[0], "stream"):
            parts.extend(f"{s.stream} {s.t_s!r} {list(s.values.items())!r}" for s in o)
        else:
            parts.append(repr(o))
    return "\n".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--guide", default="trainer", choices=["trainer", "therapist"])
    ap.add_argument("--visit", default="single", choices=["single", "therapist_then_trainer"])
    ap.add_argument("--minutes", type=float, default=12.0, help="A1 + B + A2 (1:2:1)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--old", help="a directory holding a copy of the station package as ndt_old")
    a = ap.parse_args()
    q = a.minutes * 60.0 / 4.0
    params = {"guide": a.guide, "visit": a.visit, "a1_s": q, "b_s": 2 * q, "a2_s": q, "loop_rate_hz": 250.0}
    calls, cpu, st_cpu, sim_s = record(a.seed, params)
    n_read = sum(1 for c in calls if c[0] == "read")
    print(f"aba_gait ({a.guide}, {a.visit}, {a.minutes:g} min, 250 Hz, seed {a.seed}): {sim_s:.0f} s simulated, "
          f"{n_read} reads; session {cpu:.2f} s CPU, of it station read + write {st_cpu:.2f} s "
          f"({100 * st_cpu / cpu:.0f} %); load average {os.getloadavg()[0]:.1f}")
    modules = ["sim_devices.ndt"]
    if a.old:
        sys.path.insert(0, a.old)
        modules.insert(0, "ndt_old")
    over = min(replay_overhead(calls) for _ in range(3))
    best: dict[str, float] = {}
    prints: dict[str, str] = {}
    for m in modules:  # what each returns, compared below (not timed)
        prints[m] = fingerprint(replay(m, a.seed, calls, keep=True)[1])
    for _ in range(a.rounds):
        for m in modules:
            t, _ = replay(m, a.seed, calls)
            best[m] = min(best.get(m, t), t)
    for m in modules:
        c = best[m] - over
        print(f"  station {m:16s}: {c:.3f} s CPU for {sim_s:.0f} s simulated ({1e3 * c / sim_s:.2f} ms CPU per "
              f"simulated s, {sim_s / c:.0f} x real time; best of {a.rounds}, replay loop's own {over:.3f} s "
              f"subtracted)")
    if a.old:
        same = prints["ndt_old"] == prints["sim_devices.ndt"]
        print(f"  {(best['ndt_old'] - over) / (best['sim_devices.ndt'] - over):.2f} x less CPU than ndt_old "
              f"({best['ndt_old'] / best['sim_devices.ndt']:.2f} x with the replay loop's own time); every returned "
              f"value bit-identical: {same}")
        if not same:
            old_l, new_l = prints["ndt_old"].splitlines(), prints["sim_devices.ndt"].splitlines()
            i = next((k for k, (x, y) in enumerate(zip(old_l, new_l)) if x != y), min(len(old_l), len(new_l)))
            a_i, b_i = (old_l[i][:300] if i < len(old_l) else ""), (new_l[i][:300] if i < len(new_l) else "")
            print(f"    first difference at line {i} of {len(old_l)}/{len(new_l)}:\n    old {a_i}\n    new {b_i}")
    print(f"  load average at the end: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()

"""SCKAFO at 1 kHz (issue 17): ``.venv/bin/python bench/bench_sckafo.py [minutes]``.

1. The cost of one step of each knee controller as it runs (``sckafo_knee.make_controller``: I^alpha(PD) and
   PI^lambda with the order-6 Oustaloup filter, the same with Grunwald-Letnikov, 300 samples, and the integer
   PID), and of the decision law for both legs on a fixed gait estimate: best of 5 runs, microseconds per step,
   against the 1000 us of a 1 kHz period.
2. A fast (SimClock) ``sckafo_walk`` session of about ``minutes`` (default 10) minutes of walking: the
   protocol's phases scaled to it, CPU and wall time, and the real-time factor.
3. The runner's floor in the same run (issue 19: "where the platform itself prevents it, the floor is measured
   in the same run"): a do-nothing protocol (no controller, no estimator, ``step`` returns nothing) on a
   do-nothing station (one 1 kHz stream of one channel, one actuator) at 1 kHz under SimClock, and the same
   protocol on a station with SCKAFO's streams and actuators (16 + 16 channels, 5 actuators) that hands back
   constant samples: CPU per tick, and the real-time factor that alone allows (150x at 1 kHz needs
   1000 / 150 = 6.7 us per tick for everything).

``python bench/bench_sckafo.py 10`` (the docs' figures); ``--floor-only`` runs part 3 alone.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.domain.control.sckafo_knee import DecisionKneeLaw, ReferenceBounds, make_controller
from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import (
    Phase,
    ProtocolDefinition,
    ProtocolParams,
    ProtocolResults,
    ProtocolRun,
    RunContext,
)
from backend.domain.protocols.sckafo_walk import SckafoWalk, SckafoWalkParams, design_controllers
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.record import RunRecord
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets
from sim_devices.sckafo.station import INFO as SCKAFO_INFO

N = 20000


def best_us(fn: Callable[[int], Any]) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for i in range(N):
            fn(i)
        best = min(best, (time.perf_counter() - t0) / N)
    return best * 1e6


class _NullStation:
    """A station that does nothing: each ``read`` hands back one constant sample per stream, writes are dropped."""

    def __init__(self, info: StationInfo) -> None:
        self.info = info
        self.sim = None
        self._values = {s.name: {c.name: 0.0 for c in s.channels} for s in info.streams}

    def start(self, t_s: float) -> None:
        pass

    def read(self, t_s: float, period_s: float) -> list[Sample]:
        return [Sample(name, t_s, dict(v)) for name, v in self._values.items()]

    def write(self, t_s: float, period_s: float, commands: Any) -> None:
        pass

    def safe(self) -> None:
        pass

    def stop(self) -> None:
        pass


class _NullRun(ProtocolRun[ProtocolParams]):
    control_rate_hz = 1000.0

    def step(self, t_s: float, samples: Any, ctx: RunContext) -> dict[str, float]:
        return {}


class _NullProtocol(ProtocolDefinition[ProtocolParams]):
    """One phase of ``seconds``, nothing in it."""

    id = "null_floor"
    title = "do nothing (the runner's floor)"
    Params = ProtocolParams
    seconds = 60.0

    def phases(self, params: ProtocolParams) -> list[Phase]:
        return [Phase("run", "Run", self.seconds)]

    def create_run(self, params: ProtocolParams, station: StationInfo, patient: Any) -> ProtocolRun[ProtocolParams]:
        return _NullRun()

    def compute(self, record: RunRecord) -> ProtocolResults:
        return ProtocolResults()


NULL_INFO = StationInfo("null", "do-nothing station", (StreamSpec("s", 1000.0, (ChannelSpec("x", "", -1.0, 1.0),)),),
                        (ActuatorSpec("a", "", -1.0, 1.0, safe_value=0.0),))


def floor(seconds: float = 60.0) -> dict[str, float]:
    """CPU per tick (us) of the do-nothing protocol at 1 kHz on the do-nothing station and on SCKAFO's shape."""
    out = {}
    for label, info in (("null station", NULL_INFO), ("SCKAFO-shaped null station", SCKAFO_INFO)):
        d = _NullProtocol()
        d.seconds = seconds
        r = SessionRunner(session_id=1, definition=d, params=ProtocolParams(), station=_NullStation(info),
                          clock=SimClock(), subscribers=[], live_fps=0, seed=1, patient={})
        c0 = time.process_time()
        r.run_blocking()
        cpu = time.process_time() - c0
        out[label] = 1e6 * cpu / (seconds * 1000.0)
        print(f"runner floor, do-nothing protocol at 1 kHz on the {label}: {out[label]:.1f} us CPU per tick "
              f"({seconds:.0f} s simulated in {cpu:.2f} s CPU: at most {1000.0 / out[label]:.0f}x real time)")
    return out


def main(minutes: float) -> None:
    designs = design_controllers(3.58, 0.01, 100.0, 40.0, 0.68)
    print("controller step at 1 kHz (us per step, best of 5; budget 1000 us):")
    for kind in ("i_alpha_pd", "pi_lambda", "pid"):
        for method in (("oustaloup", "gl") if kind != "pid" else ("-",)):
            c = make_controller(kind, designs[kind], 12.0, "gl" if method == "gl" else "oustaloup")
            print(f"  {kind:11s} {method:9s} {best_us(lambda i, c=c: c.step(0.5, 0.001 * (i % 97))):7.2f}")  # type: ignore[misc]
    g = {"part": 6.0, "fault": 0.0, "calibrated": 1.0, "part_elapsed_s": 0.05, "part_expected_s": 0.25,
         "stance_right": 0.0, "stance_left": 1.0, "loaded_right": 0.0, "loaded_left": 1.0,
         "knee_right_deg": 20.0, "knee_left_deg": 5.0}
    law = DecisionKneeLaw(lambda: g, "i_alpha_pd", designs["i_alpha_pd"], ReferenceBounds())
    print(f"  decision law, both legs (I^alpha(PD) Oustaloup): {best_us(lambda i: law.step(i * 1e-3)):7.2f}")
    walk_s = minutes * 60.0 / 3.0
    params = SckafoWalkParams(walk_s=min(600.0, walk_s), rest_s=5.0)
    pr = presets.get("sckafo_asia_d")
    runner = SessionRunner(session_id=1, definition=SckafoWalk(), params=params,
                           station=pr.make_station(1, dict(pr.patient)), clock=SimClock(), subscribers=[],
                           live_fps=0, seed=1, patient=dict(pr.patient))
    c0, w0 = time.process_time(), time.perf_counter()
    runner.run_blocking()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    res = runner.results_data or {}
    sim_s = sum(p.duration_s or 0.0 for p in SckafoWalk().phases(params))
    print(f"session: {sim_s:.0f} s simulated ({3 * params.walk_s:.0f} s walking, 1 kHz), state "
          f"{runner.state.value}: CPU {cpu:.1f} s, wall {wall:.1f} s, {sim_s / wall:.1f}x real time "
          f"({sim_s / cpu:.1f}x per CPU second, {1e3 * cpu / sim_s:.0f} us CPU per tick)")
    print("  knee RMSE (deg):", {k: v["knee_rmse_deg"] for k, v in res.get("controllers", {}).items()},
          "phase detection:", res.get("phase_detection", {}).get("accuracy"),
          res.get("phase_detection", {}).get("latency_ms"), "ms")


if __name__ == "__main__":
    import os

    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    if "--floor-only" in sys.argv:
        floor()
    else:
        main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
        floor()

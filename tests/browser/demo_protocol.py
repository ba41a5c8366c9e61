"""``display_demo``: a small protocol for the browser tests of the patient display and of alarms.

A "phase" warm-up, a "target" phase whose target ramps (20 W + 5 W/s) and whose estimate is the target scaled by
the left load cell (1 +- 0.05), and a "relax" phase that keeps publishing numbers the patient must not see.  It runs
on the simulated bench.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from pydantic import Field

from backend.domain.devices.base import Sample, StationInfo
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext
from sim_devices import presets as sim_presets
from sim_devices.bench_station.station import BenchStation

PRESET_ID = "display_demo_bench"


class DisplayDemoParams(ProtocolParams):
    warmup_s: float = Field(1.5, ge=0.5, le=30, description="warm-up phase (s)")
    work_s: float = Field(4.0, ge=1, le=60, description="target phase (s)")
    relax_s: float = Field(3.0, ge=1, le=60, description="passive phase, feedback hidden (s)")


class DisplayDemoRun(ProtocolRun):
    control_rate_hz = 100.0

    def __init__(self) -> None:
        self.phase = "warmup"
        self.gain = 1.0

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self.phase = phase.name
        self.t0 = ctx.t_s

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        for s in samples:
            if s.stream == "load_cells":
                self.gain = 1.0 + 0.05 * math.tanh(s.values.get("left_force_lb", 0.0))
        if self.phase == "warmup":
            ctx.set_live("display", {"message": "Walk with the machine"})
        elif self.phase == "work":
            target = 20.0 + 5.0 * (t_s - self.t0)
            ctx.set_live("display", {"kind": "work_rate", "label": "Work rate", "unit": "W", "target": target,
                                     "estimate": target * self.gain, "band": [0.9 * target, 1.1 * target]})
        else:
            ctx.set_live("display", {"kind": "work_rate", "unit": "W", "target": 99.0, "estimate": 98.0})
        return {}


class DisplayDemo(ProtocolDefinition):
    id = "display_demo"
    title = "Display demo (tests)"
    description = "Warm-up, a target phase, a relax phase: exercises the patient display."
    Params = DisplayDemoParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        assert isinstance(params, DisplayDemoParams)
        return [Phase("warmup", "Warm-up", params.warmup_s, "phase"),
                Phase("work", "Follow the target", params.work_s, "target"),
                Phase("relax", "Passive walking", params.relax_s, "relax")]

    def create_run(self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        return DisplayDemoRun()


def register_preset() -> None:
    """The bench as a virtual patient offering display_demo (once per process)."""
    try:
        sim_presets.register(sim_presets.Preset(
            id=PRESET_ID, title="Bench for the display demo", protocols=("display_demo",), station="bench",
            make_station=lambda seed, patient: BenchStation(seed)))
    except ValueError:
        pass  # registered already

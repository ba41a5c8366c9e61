"""The loop guard catches a design or fit called on the runner's loop thread, and lets an offloaded one
through.

These are the tests that show ``tests/integration/test_no_design_on_loop.py`` can fail: the same guard, a
protocol that designs in ``step`` (or in ``on_phase_start``) directly is caught; through ``ctx.offload`` it is
not, under SimClock (run at once, in the loop's thread) and RealClock (the worker thread).
"""

from __future__ import annotations

import importlib
from concurrent.futures import Future
from typing import Any, Iterator, Literal, Mapping, Sequence

import pytest

from backend.domain.devices.base import Sample, StationInfo
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext
from backend.domain.runner import loop_guard
from backend.domain.runner.clocks import RealClock, SimClock
from backend.domain.runner.runner import SessionRunner
from tests.unit.runner.motor_station import MotorStation

ARX_U = [0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0] * 4


def _design() -> Any:
    from backend.domain.design.rst_design import RiseTimeSpec, design_rst

    return design_rst([1.0, -0.8], [0.2], 1, RiseTimeSpec(200.0, 1.0), RiseTimeSpec(50.0, 1.0), 20.0)


class DesignParams(ProtocolParams):
    where: Literal["step", "phase_start", "offload"] = "step"


class DesignRun(ProtocolRun):
    """Designs an RST controller once, at 0.1 s into phase ``b``: in ``step``, in ``on_phase_start`` or
    through ``ctx.offload`` (and then waits for it in ``phase_may_end``)."""

    control_rate_hz = 100.0

    def __init__(self, where: str) -> None:
        self.where = where
        self.job: Future[Any] | None = None
        self.designed: Any = None

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "b" and self.where == "phase_start":
            self.designed = _design()

    def phase_may_end(self, phase: Phase, ctx: RunContext) -> bool:
        if phase.name != "a" or self.where != "offload":
            return True
        if self.job is None:
            self.job = ctx.offload(_design)
        if not self.job.done():
            return False
        self.designed = self.job.result()
        return True

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        if self.where == "step" and ctx.phase is not None and ctx.phase.name == "b" and self.designed is None:
            self.designed = _design()
        return {"voltage_v": 0.0}

    def results(self, ctx: RunContext) -> dict[str, Any]:
        # after the loop: a fit here is allowed (the results are computed after the last tick)
        from backend.domain.design.arx import estimate_arx

        y = [0.0] + [0.5 * u for u in ARX_U[:-1]]
        return {"designed": self.designed is not None, "arx_a": list(estimate_arx(ARX_U, y, 1, 1, 1).A)}


class DesignProtocol(ProtocolDefinition):
    id = "design_in_loop"
    title = "design in the loop"
    Params = DesignParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        return [Phase("a", "A", 0.2), Phase("b", "B", 0.2)]

    def create_run(self, params: ProtocolParams, station: StationInfo,
                   patient: Mapping[str, Any]) -> ProtocolRun:
        assert isinstance(params, DesignParams)
        return DesignRun(params.where)


@pytest.fixture(autouse=True)
def _clean() -> Iterator[None]:
    assert loop_guard.is_strict()
    loop_guard.violations.clear()
    yield
    loop_guard.violations.clear()


def _run(where: str, clock: Any) -> SessionRunner:
    d = DesignProtocol()
    r = SessionRunner(session_id=3, definition=d, params=d.parse_params({"where": where}),
                      station=MotorStation(),
                      clock=clock, live_fps=0)
    if clock.realtime:
        r.command("start")
        assert r.wait(10.0)
    else:
        r.run_blocking()
    return r


@pytest.mark.parametrize("where", ["step", "phase_start"])
def test_a_design_called_on_the_loop_thread_is_caught(where: str) -> None:
    r = _run(where, SimClock())
    assert loop_guard.violations == ["backend.domain.design.rst_design.design_rst"]
    assert r.state.value == "faulted" and "control loop's thread" in (r.reason or "")


@pytest.mark.parametrize("clock", [SimClock, RealClock])
def test_an_offloaded_design_is_allowed(clock: type) -> None:
    r = _run("offload", clock())
    assert loop_guard.violations == []
    assert r.state.value == "completed" and r.results_data is not None
    assert r.results_data["designed"] is True
    assert r.results_data["arx_a"][1] == pytest.approx(0.0, abs=1e-9)  # y = 0.5 u(k-1): no autoregression


def test_the_guard_checks_only_in_strict_mode_and_only_on_a_marked_thread() -> None:
    _design()  # not on a loop thread
    with loop_guard.loop_thread():
        with pytest.raises(loop_guard.LoopThreadViolation):
            _design()
        with loop_guard.offloaded():
            _design()
        loop_guard.set_strict(False)
        try:
            _design()
        finally:
            loop_guard.set_strict(True)
    assert loop_guard.violations == ["backend.domain.design.rst_design.design_rst"]
    assert not loop_guard.on_loop_thread()


#: the design and fit entry points (issue 12): identification, synthesis, margins, reduction, model fits
ENTRY_POINTS = {
    "backend.domain.design.arx": ["estimate_arx", "arx_order_table", "identify_arx"],
    "backend.domain.design.subspace": ["n4sid"],
    "backend.domain.design.rst_design": ["design_rst", "vector_margin"],
    "backend.domain.design.loopshaping": ["ncf_synthesis", "design_loopshaping", "reduce_controller",
                                          "stability_margin_b"],
    "backend.domain.design.nugap": ["nu_gap", "nominal_of_family", "perturbed_family"],
    "backend.domain.design.fractional": ["design_ipd", "design_fopi"],
    "backend.domain.design.sckafo_model": ["reduce_to_eq4"],
    "backend.domain.design.static_maps": ["fit_fourier_map", "fit_polynomial_map", "fit_piecewise_linear_map",
                                          "fit_map", "evaluate_candidates", "select_map"],
    "backend.domain.analysis.passive_force_model": ["calibrate_passive_model", "cross_validation_table"],
    "backend.domain.analysis.gait_events": ["detect_gait_events", "find_axes"],
    "backend.domain.analysis.force_profile": ["dominant_frequency_hz", "extract_profile",
                                              "build_expert_profiles"],
}


def test_every_design_and_fit_entry_point_is_guarded() -> None:
    missing = [f"{mod}.{name}" for mod, names in ENTRY_POINTS.items() for name in names
               if not getattr(getattr(importlib.import_module(mod), name), "__off_loop__", False)]
    assert missing == []

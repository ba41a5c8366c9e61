"""The live gait detection of an ``aba_gait`` run: motion capture in, gait cycles and their asymmetry out.

From the start of the first A (``start_walking``) the run hands every motion-capture frame to
:class:`LiveGait`.  After ``CALIBRATION_S`` of walking it fits the detector's axes off the loop
(``ctx.offload(calibrate)``: the Zeni axes and the foot-speed settings, a few tens of ms); from then on each frame
feeds the live gait-event detector (``LiveFootSpeedEvents``: the foot-speed rules validated against force plates,
the same as ``/gait/analyze``; issue 14), and each completed cycle's step-period and step-length asymmetry
(Asym_SP, Asym_SL; the NDT paper's gait indices) is recorded (``gait_cycles``) and shown (live fields ``cycles``,
``last_cycle`` and the patient display).  The heel strikes it finds re-time a phase-locked rope profile and gate a
trainer B (:meth:`not_ready`: a calibrated detector and ``MIN_STRIDES_FOR_B`` plausible strides).  The results
detect the gait again from the record (``aba_gait_results``); nothing here feeds them.
"""

from __future__ import annotations

import math
from concurrent.futures import Future
from typing import Any

from backend.domain.analysis.gait_events import GaitEvents
from backend.domain.analysis.gait_live_speed import LiveFootSpeedEvents, LiveSpeedAxes, calibrate
from backend.domain.devices.base import Sample, Side
from backend.domain.protocols.aba_gait_analysis import SampleBuffer
from backend.domain.protocols.aba_gait_params import CALIBRATION_S, MIN_STRIDES_FOR_B, SIDES
from backend.domain.protocols.base import RunContext

#: a gait event of the live detector: (kind "hs"/"to", side, time)
GaitEvent = tuple[str, str, float]


class LiveGait:
    """See the module docstring.  ``mocap``: the run's buffer of the frames (the run adds them; the
    calibration fits on its window since the walking started)."""

    def __init__(self, markers: list[str], paretic: Side, mocap: SampleBuffer) -> None:
        self.markers = markers
        self.paretic = paretic
        self.mocap = mocap
        self.live: LiveFootSpeedEvents | None = None
        self.walk_t0: float | None = None
        self.n_cycles = 0
        self.recent_asym: list[float] = []
        self._fit: Future[tuple[GaitEvents, LiveSpeedAxes]] | None = None

    def start_walking(self, t_s: float) -> None:
        """The patient walks from now (the first A): calibration starts counting."""
        if self.walk_t0 is None:
            self.walk_t0 = t_s

    @property
    def walking(self) -> bool:
        return self.walk_t0 is not None

    @property
    def stride_period_s(self) -> float | None:
        """The calibrated stride period (None before the calibration)."""
        return self.live.axes.stride_period_s if self.live is not None else None

    def heel_strikes(self, last: int) -> dict[str, list[float]]:
        """The newest ``last`` heel strikes per side (none before the calibration)."""
        if self.live is None:
            return {s: [] for s in SIDES}
        return {s: list(self.live.hs[s][-last:]) for s in SIDES}

    def not_ready(self) -> str | None:
        """Why a trainer B cannot start yet (the detector's calibration, too few strides seen), or None."""
        if self.live is None:
            walked = 0.0
            if self.walk_t0 is not None and len(self.mocap.t):
                walked = self.mocap.t[-1] - self.walk_t0
            if self._fit is not None:
                return "phase B needs the gait detector's calibration: calibrating"
            return (f"phase B needs the gait detector's calibration: {min(walked, CALIBRATION_S):.0f} of "
                    f"{CALIBRATION_S:.0f} s of walking recorded")
        n = 0
        for s in SIDES:
            hs = self.live.hs[s][-(MIN_STRIDES_FOR_B + 1):]
            n += sum(1 for a, b in zip(hs, hs[1:]) if 0.5 < b - a < 4.0)
        if n < MIN_STRIDES_FOR_B:
            return f"phase B needs the gait detector's calibration: {n} of {MIN_STRIDES_FOR_B} strides seen"
        return None

    def feed(self, smp: Sample, phase: str | None, ctx: RunContext) -> list[GaitEvent]:
        """One motion-capture frame (already in ``mocap``) while walking: calibrate, or detect; the gait
        events it completed (the cycle they close is recorded and shown)."""
        walk_t0 = self.walk_t0
        if walk_t0 is None:
            return []
        if self.live is None:
            if self._fit is None and smp.t_s - walk_t0 >= CALIBRATION_S:
                t_m, markers = self.mocap.markers(self.markers, walk_t0, smp.t_s + 1e-9)
                self._fit = ctx.offload(calibrate, t_m, markers, tuple(self.markers))
            if self._fit is not None and self._fit.done():
                self._calibrated(smp.t_s, ctx)
            return []
        events = self.live.feed(smp.t_s, smp.values)
        if events:
            cycle = self.live.latest_cycle()
            if cycle is not None:
                self._on_cycle(cycle, phase, ctx)
        return events

    def _calibrated(self, t_s: float, ctx: RunContext) -> None:
        fut, self._fit = self._fit, None
        assert fut is not None
        try:
            ev, cal = fut.result()
        except ValueError as exc:
            self.walk_t0 = t_s  # try again on the next window
            ctx.alarm("medium", "gait_calibration", f"gait detection not calibrated yet: {exc}")
            return
        self.live = LiveFootSpeedEvents(cal, self.paretic)
        ctx.event("setting", "gait detection calibrated",
                  {"stride_period_s": round(cal.axes.stride_period_s, 3), "mode": ev.axes.mode,
                   "pelvis": ev.axes.pelvis_reference, "walking_speed_m_s": round(cal.walking_speed_mm_s / 1000, 3),
                   "method": "foot_speed"})

    def _on_cycle(self, cycle: Any, phase: str | None, ctx: RunContext) -> None:
        entry = {"t_end_s": cycle.t_end_s, "phase": phase, "asym_sp_pct": cycle.asym_sp_pct,
                 "asym_sl_pct": cycle.asym_sl_pct}
        self.n_cycles += 1
        ctx.record("gait_cycles", cycle.t_end_s, {
            "asym_sp_pct": cycle.asym_sp_pct, "asym_sl_pct": cycle.asym_sl_pct,
            "swing_paretic_s": cycle.swing_paretic_s, "swing_non_paretic_s": cycle.swing_non_paretic_s,
            "step_paretic_m": cycle.step_length_paretic_m, "step_non_paretic_m": cycle.step_length_non_paretic_m})
        self.recent_asym = (self.recent_asym + [cycle.asym_sp_pct])[-5:]  # the last five cycles' indices
        recent = [x for x in self.recent_asym if math.isfinite(x)]
        ctx.set_live("cycles", self.n_cycles)
        ctx.set_live("last_cycle", {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                                    for k, v in entry.items()})
        ctx.set_live("display", {
            "asymmetry_pct": sum(recent) / len(recent) if recent else None,
            "asymmetry_band_pct": [-10.0, 10.0],
            "paretic_side": self.paretic,  # the sign of eqs. 12-13: the display labels the bar's ends left/right
            "message": "Even steps" if recent and abs(sum(recent) / len(recent)) <= 10 else "Take longer steps "
            f"with your {self.paretic} leg",
        })

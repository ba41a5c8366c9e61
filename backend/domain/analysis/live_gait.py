"""Incremental gait events for the control loop: Zeni et al. (2008) coordinate method, one motion-capture frame
at a time, in plain Python.

The offline detector (:mod:`backend.domain.analysis.gait_events`) low-pass filters a whole trial and finds the axes
from it; a loop cannot wait for the whole trial.  So the axes (vertical, walking direction) and the stride period
are found once by the offline detector on a calibration window (the first seconds of walking), then each frame
updates, per side,

- the heel's anterior coordinate relative to the pelvis reference (``(HEE - pelvis) . walking``): its maxima are
  heel strikes (Zeni's rule);
- the toe's anterior coordinate relative to the pelvis: its minima are toe-offs.

Extrema are found with hysteresis (a maximum is confirmed once the signal has fallen ``hysteresis_mm`` below it,
which happens a few frames later: the event is reported with its own time, a little after the fact) and a minimum
spacing of 0.6 strides, as the offline detector uses.  A 3-frame moving average takes the edge off the 0.5 mm RMS
marker noise.  Frames with a missing marker are skipped (a gap delays, never invents, an event).  The step length at
a heel strike is the heel-to-heel distance along the walking direction at that frame (NDT section V).

The result of :meth:`LiveGaitEvents.latest_cycle` is the same :class:`GaitCycle` the offline analysis gives, from
the same event rules (:func:`cycles_from_events`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

from backend.domain.analysis.asymmetry import GaitCycle, Side, cycles_from_events
from backend.domain.analysis.gait_events import HEEL, PELVIS_MARKER_SETS, TOE, GaitAxes, GaitEvents

SIDES: tuple[Side, Side] = ("left", "right")
#: events older than this are dropped from the rolling lists (a cycle needs the last two strides)
KEEP_S = 12.0


class _Extremum:
    """Maxima of a sampled signal with hysteresis and a minimum spacing."""

    __slots__ = ("h", "min_gap_s", "seeking_max", "best_v", "best_t", "best_extra", "last_t")

    def __init__(self, hysteresis: float, min_gap_s: float) -> None:
        self.h = hysteresis
        self.min_gap_s = min_gap_s
        self.seeking_max = True
        self.best_v = -math.inf
        self.best_t = 0.0
        self.best_extra = math.nan
        self.last_t = -math.inf

    def feed(self, t: float, v: float, extra: float = math.nan) -> tuple[float, float] | None:
        """Feed one sample; returns ``(t_max, extra_at_max)`` when a maximum is confirmed."""
        if self.seeking_max:
            if v > self.best_v:
                self.best_v, self.best_t, self.best_extra = v, t, extra
            elif v < self.best_v - self.h:
                self.seeking_max = False
                self.best_v = v  # now tracking the minimum
                if self.best_t - self.last_t >= self.min_gap_s:
                    self.last_t = self.best_t
                    return self.best_t, self.best_extra
        else:
            if v < self.best_v:
                self.best_v = v
            elif v > self.best_v + self.h:
                self.seeking_max = True
                self.best_v, self.best_t, self.best_extra = v, t, extra
        return None


@dataclass(frozen=True)
class LiveAxes:
    vertical: tuple[float, float, float]
    walking: tuple[float, float, float]
    stride_period_s: float
    pelvis_markers: tuple[str, ...]

    @classmethod
    def from_events(cls, events: GaitEvents, available: Sequence[str]) -> "LiveAxes":
        """Axes and stride found by the offline detector on a calibration window."""
        pelvis: tuple[str, ...] = ()
        for names in PELVIS_MARKER_SETS:
            if all(n in available for n in names):
                pelvis = names
                break
        if not pelvis:
            raise ValueError("no pelvis markers: the live detector needs SACR, PSIS or ASIS markers")
        return cls(events.axes.vertical, events.axes.walking, events.stride_period_s, pelvis)


class LiveEventLog:
    """The recent events of a live detector (``hs``/``to``/``step_m`` per side, the last ``KEEP_S`` seconds) and the
    newest complete paretic cycle from them: shared by the extremum detector here and the foot-speed one
    (``gait_live_speed``).  The detector sets ``hs``, ``to``, ``step_m``, ``axes``, ``paretic_side`` and
    ``_last_cycle_end``."""

    hs: dict[str, list[float]]
    to: dict[str, list[float]]
    step_m: dict[str, list[float]]
    axes: LiveAxes
    paretic_side: Side
    _last_cycle_end: float

    def _trim(self, t_s: float) -> None:
        lo = t_s - KEEP_S
        for s in SIDES:
            while self.hs[s] and self.hs[s][0] < lo:
                del self.hs[s][0]
                del self.step_m[s][0]
            while self.to[s] and self.to[s][0] < lo:
                del self.to[s][0]

    def latest_cycle(self) -> GaitCycle | None:
        """The newest complete paretic cycle not returned before (None when there is none)."""
        ax = self.axes
        events = GaitEvents(
            left_hs=tuple(self.hs["left"]), right_hs=tuple(self.hs["right"]),
            left_to=tuple(self.to["left"]), right_to=tuple(self.to["right"]),
            left_step_length_m=tuple(self.step_m["left"]), right_step_length_m=tuple(self.step_m["right"]),
            axes=GaitAxes(ax.vertical, ax.walking, "treadmill", "+".join(ax.pelvis_markers)),
            stride_period_s=ax.stride_period_s,
        )
        cycles, _ = cycles_from_events(events, self.paretic_side)
        if not cycles or cycles[-1].t_end_s <= self._last_cycle_end:
            return None
        self._last_cycle_end = cycles[-1].t_end_s
        return cycles[-1]


class LiveGaitEvents(LiveEventLog):
    """Feed motion-capture frames (``{"LHEE_x_mm": ..., ...}``) with :meth:`feed`; read events and cycles."""

    def __init__(self, axes: LiveAxes, paretic_side: Side, hysteresis_mm: float = 15.0, smooth: int = 3) -> None:
        self.axes = axes
        self.paretic_side = paretic_side
        self._w = axes.walking
        gap = 0.6 * axes.stride_period_s
        self._hs = {s: _Extremum(hysteresis_mm, gap) for s in SIDES}
        self._to = {s: _Extremum(hysteresis_mm, gap) for s in SIDES}
        self._smooth = smooth
        self._hist: dict[str, list[float]] = {f"{k}_{s}": [] for k in ("heel", "toe") for s in SIDES}
        self.hs: dict[str, list[float]] = {s: [] for s in SIDES}
        self.to: dict[str, list[float]] = {s: [] for s in SIDES}
        self.step_m: dict[str, list[float]] = {s: [] for s in SIDES}
        self._last_cycle_end: float = -math.inf
        self.frames = 0
        self.skipped = 0

    def _ap(self, v: Mapping[str, float], marker: str, pelvis: tuple[float, float, float]) -> float:
        w = self._w
        return ((v[f"{marker}_x_mm"] - pelvis[0]) * w[0] + (v[f"{marker}_y_mm"] - pelvis[1]) * w[1]
                + (v[f"{marker}_z_mm"] - pelvis[2]) * w[2])

    def _smoothed(self, key: str, x: float) -> float:
        h = self._hist[key]
        h.append(x)
        if len(h) > self._smooth:
            del h[0]
        return sum(h) / len(h)

    def feed(self, t_s: float, values: Mapping[str, float]) -> list[tuple[str, str, float]]:
        """One frame; returns the events it confirmed as ``(kind, side, t_s)`` with kind ``"hs"`` or ``"to"``."""
        self.frames += 1
        names = self.axes.pelvis_markers
        try:
            px = sum(values[f"{n}_x_mm"] for n in names) / len(names)
            py = sum(values[f"{n}_y_mm"] for n in names) / len(names)
            pz = sum(values[f"{n}_z_mm"] for n in names) / len(names)
            heel = {s: self._ap(values, HEEL[s], (px, py, pz)) for s in SIDES}
            toe = {s: self._ap(values, TOE[s], (px, py, pz)) for s in SIDES}
            lh_rh = self._ap(values, "LHEE", (0.0, 0.0, 0.0)) - self._ap(values, "RHEE", (0.0, 0.0, 0.0))
        except KeyError:
            self.skipped += 1
            return []
        if any(math.isnan(x) for x in (px, py, pz, lh_rh, *heel.values(), *toe.values())):
            self.skipped += 1
            return []
        out: list[tuple[str, str, float]] = []
        for s in SIDES:
            sign = 1.0 if s == "left" else -1.0
            hit = self._hs[s].feed(t_s, self._smoothed(f"heel_{s}", heel[s]), sign * lh_rh / 1000.0)
            if hit is not None:
                self.hs[s].append(hit[0])
                self.step_m[s].append(hit[1])
                out.append(("hs", s, hit[0]))
            hit = self._to[s].feed(t_s, -self._smoothed(f"toe_{s}", toe[s]))
            if hit is not None:
                self.to[s].append(hit[0])
                out.append(("to", s, hit[0]))
        if out:
            self._trim(t_s)
        return out

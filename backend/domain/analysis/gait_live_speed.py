"""The foot-speed gait events of :mod:`backend.domain.analysis.gait_foot_speed`, one motion-capture frame at a time.

The same rules as the offline detector (Bonci et al. 2022: heel strike when the heel, or a forefoot marker, slows
below ``0.5 x walking speed``; toe off when the last forefoot marker speeds past ``0.8 x walking speed`` with the
heel moving; speeds relative to the belt; the same force-plate bias model), in plain Python for the control loop:

- the belt velocity, the walking speed, the walking direction and the stride period come from a calibration
  window analysed offline (:func:`calibrate`), as the Zeni live detector (:mod:`live_gait`) does;
- each marker's velocity is the derivative of a 5-point least-squares line (Savitzky-Golay, window 4 frames:
  ``(-2 x[i-4] - x[i-3] + x[i-1] + 2 x[i]) / (10 dt)``, centred on frame ``i-2``), so an event is known 2-3
  frames after it happened and is reported with its own (interpolated) time;
- a swing counts only if the heel moved faster than ``1.2 x walking speed`` for at least 0.1 s (as offline): the
  toe off that began it and the heel strike that ends it are confirmed together, at the heel strike;
- a frame with a missing heel or without any forefoot marker resets the side's state: a gap delays, never invents,
  an event.

The cycles come from the same rule (:func:`cycles_from_events`) as the offline analysis, via :meth:`latest_cycle`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from backend.domain.analysis.asymmetry import Side
from backend.domain.analysis.gait_events import GaitEvents, detect_gait_events
from backend.domain.analysis.gait_foot_speed import (HS_SPEED_FRACTION, MIN_SWING_PEAK_FRACTION, MIN_SWING_S,
                                                      PLATE_BIAS_S, TO_SPEED_FRACTION, detect_foot_speed_events)
from backend.domain.analysis.live_gait import LiveAxes, LiveEventLog
from backend.domain.runner.loop_guard import off_loop

SIDES: tuple[Side, Side] = ("left", "right")
_SG = (-2.0, -1.0, 0.0, 1.0, 2.0)  # 5-point first-derivative weights, divided by 10 dt
Vec = tuple[float, float, float]


@dataclass(frozen=True)
class LiveSpeedAxes:
    """What the live foot-speed detector needs from its calibration window."""

    axes: LiveAxes  # walking direction, stride period, pelvis markers (as the Zeni live detector)
    belt_mm_s: Vec  # the floor's velocity (zero overground)
    walking_speed_mm_s: float
    forefoot: dict[str, tuple[str, ...]]  # side -> forefoot marker names used


@off_loop
def calibrate(t: np.ndarray, markers: Mapping[str, np.ndarray],
              names: Sequence[str]) -> tuple[GaitEvents, LiveSpeedAxes]:
    """The offline detections of a calibration window and the live detector's settings (runs off the loop)."""
    zeni = detect_gait_events(t, dict(markers))
    fs = detect_foot_speed_events(t, dict(markers))
    axes = LiveAxes.from_events(zeni, list(names))
    belt = fs.floor_velocity_mm_s
    return fs.events, LiveSpeedAxes(axes, (float(belt[0]), float(belt[1]), float(belt[2])),
                                    fs.walking_speed_mm_s, {s: tuple(fs.forefoot_markers[s]) for s in SIDES})


class _Side:
    """One foot's state machine (see the module docstring)."""

    def __init__(self, heel: str, fore: tuple[str, ...], belt: Vec, v: float) -> None:
        self.heel, self.fore = heel, fore
        self.belt = belt
        self.hs_lvl, self.to_lvl, self.v = HS_SPEED_FRACTION * v, TO_SPEED_FRACTION * v, v
        self.buf: dict[str, deque[Vec]] = {m: deque(maxlen=5) for m in (heel, *fore)}
        self.t: deque[float] = deque(maxlen=5)
        self.state: str | None = None
        self.prev: tuple[float, float, float] | None = None  # (t, heel speed, min forefoot speed) at the last frame
        self.pending_to: float | None = None
        self.swing_peak = 0.0

    def reset(self) -> None:
        self.state, self.prev, self.pending_to = None, None, None
        for window in self.buf.values():
            window.clear()
        self.t.clear()

    def _speed(self, m: str, dt: float) -> float:
        b = self.buf[m]
        if len(b) < 5:
            return math.nan
        v = [sum(w * p[k] for w, p in zip(_SG, b)) / (10.0 * dt) - self.belt[k] for k in range(3)]
        return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])

    def feed(self, t_s: float, pos: Mapping[str, Vec | None]) -> list[tuple[str, float]]:
        """One frame; returns the events it confirmed as ``(kind, raw time)``."""
        if pos.get(self.heel) is None or not any(pos.get(m) is not None for m in self.fore):
            self.reset()
            return []
        self.t.append(t_s)
        for m, window in self.buf.items():
            p = pos.get(m)
            if p is None:
                window.clear()  # this forefoot marker restarts its window
            else:
                window.append(p)
        if len(self.t) < 5:
            return []
        dt = (self.t[-1] - self.t[0]) / 4.0
        tc = self.t[2]  # the frame the derivative belongs to
        h = self._speed(self.heel, dt)
        fs = [x for x in (self._speed(m, dt) for m in self.fore) if math.isfinite(x)]
        if not math.isfinite(h) or not fs:
            return []
        f = min(fs)
        prev, self.prev = self.prev, (tc, h, f)
        out: list[tuple[str, float]] = []
        if self.state is None or prev is None:
            if h < self.hs_lvl and f < self.hs_lvl:
                self.state = "stance"
            elif h > self.v and f > self.v:
                self.state, self.pending_to, self.swing_peak = "swing", None, h
            return out
        if self.state == "swing":
            self.swing_peak = max(self.swing_peak, h)
            if h < self.hs_lvl or f < self.hs_lvl:
                heel_first = h < self.hs_lvl and (f >= self.hs_lvl or prev[1] < prev[2])
                a, b = (prev[1], h) if heel_first else (prev[2], f)
                t_hs = _cross(prev[0], tc, a, b, self.hs_lvl)
                to = self.pending_to
                if to is not None and t_hs - to >= MIN_SWING_S and self.swing_peak >= MIN_SWING_PEAK_FRACTION * self.v:
                    out += [("to", to), ("hs", t_hs)]
                elif to is None and self.swing_peak >= MIN_SWING_PEAK_FRACTION * self.v:
                    out.append(("hs", t_hs))  # a swing seen from its middle (after a reset)
                self.state, self.pending_to = "stance", None
        elif self.state == "stance" and f > self.to_lvl and h > self.hs_lvl:
            crossed_fore = prev[2] <= self.to_lvl
            a, b, lvl = (prev[2], f, self.to_lvl) if crossed_fore else (prev[1], h, self.hs_lvl)
            self.pending_to = _cross(prev[0], tc, a, b, lvl)
            self.state, self.swing_peak = "swing", h
        return out


def _cross(t0: float, t1: float, a: float, b: float, level: float) -> float:
    if a == b:
        return t1
    return t0 + min(max((level - a) / (b - a), 0.0), 1.0) * (t1 - t0)


class LiveFootSpeedEvents(LiveEventLog):
    """Feed motion-capture frames (``{"LHEE_x_mm": ..., ...}``) with :meth:`feed`; read events and cycles.  The
    same interface as :class:`backend.domain.analysis.live_gait.LiveGaitEvents`."""

    def __init__(self, cal: LiveSpeedAxes, paretic_side: Side, bias_s: Mapping[str, float] | None = None) -> None:
        self.cal = cal
        self.axes = cal.axes
        self.paretic_side = paretic_side
        self.bias = dict(PLATE_BIAS_S if bias_s is None else bias_s)
        self._sides = {s: _Side(f"{'L' if s == 'left' else 'R'}HEE", cal.forefoot[s], cal.belt_mm_s,
                                cal.walking_speed_mm_s) for s in SIDES}
        self.hs: dict[str, list[float]] = {s: [] for s in SIDES}
        self.to: dict[str, list[float]] = {s: [] for s in SIDES}
        self.step_m: dict[str, list[float]] = {s: [] for s in SIDES}
        self._inter_heel: deque[tuple[float, float]] = deque(maxlen=8)
        self._last_cycle_end = -math.inf
        self.frames = 0
        self.skipped = 0

    @staticmethod
    def _pos(values: Mapping[str, float], m: str) -> Vec | None:
        try:
            p = (values[f"{m}_x_mm"], values[f"{m}_y_mm"], values[f"{m}_z_mm"])
        except KeyError:
            return None
        return None if any(math.isnan(x) for x in p) else p

    def _step_at(self, t: float, sign: float) -> float:
        """Heel-to-heel distance along the walking direction at ``t`` (m), from the last frames."""
        pts = list(self._inter_heel)
        for (ta, a), (tb, b) in zip(pts, pts[1:]):
            if ta <= t <= tb:
                return sign * (a + (b - a) * (t - ta) / (tb - ta if tb > ta else 1.0)) / 1000.0
        return math.nan

    def feed(self, t_s: float, values: Mapping[str, float]) -> list[tuple[str, str, float]]:
        """One frame; returns the events it confirmed as ``(kind, side, t_s)`` with kind ``"hs"`` or ``"to"``."""
        self.frames += 1
        names = {"LHEE", "RHEE", *self.cal.forefoot["left"], *self.cal.forefoot["right"]}
        pos = {m: self._pos(values, m) for m in names}
        lh, rh = pos.get("LHEE"), pos.get("RHEE")
        if lh is None or rh is None:
            self.skipped += 1
        else:
            w = self.axes.walking
            self._inter_heel.append((t_s, sum((lh[k] - rh[k]) * w[k] for k in range(3))))
        out: list[tuple[str, str, float]] = []
        for s in SIDES:
            for kind, t_raw in self._sides[s].feed(t_s, pos):
                t = t_raw + self.bias.get(kind, 0.0)
                if kind == "hs":
                    self.hs[s].append(t)
                    self.step_m[s].append(self._step_at(t_raw, 1.0 if s == "left" else -1.0))
                else:
                    self.to[s].append(t)
                out.append((kind, s, t))
        if out:
            self._trim(t_s)
        return out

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
        self._markers = (heel, *fore)  # the heel first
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
        """Speed of marker ``m`` relative to the belt at the window's centre frame (NaN before 5 frames).

        The 5-point derivative written out, in the order ``sum(w * p for w, p in zip(_SG, window))`` adds its terms
        (``0 + w0 p0 + w1 p1 + ...``, left to right: the same bits as that sum, without its generator)."""
        b = self.buf[m]
        if len(b) < 5:
            return math.nan
        p0, p1, p2, p3, p4 = b
        d = 10.0 * dt
        bx, by, bz = self.belt
        vx = (0.0 + -2.0 * p0[0] + -1.0 * p1[0] + 0.0 * p2[0] + 1.0 * p3[0] + 2.0 * p4[0]) / d - bx
        vy = (0.0 + -2.0 * p0[1] + -1.0 * p1[1] + 0.0 * p2[1] + 1.0 * p3[1] + 2.0 * p4[1]) / d - by
        vz = (0.0 + -2.0 * p0[2] + -1.0 * p1[2] + 0.0 * p2[2] + 1.0 * p3[2] + 2.0 * p4[2]) / d - bz
        return math.sqrt(vx * vx + vy * vy + vz * vz)

    def feed(self, t_s: float, pos: Mapping[str, Vec | None]) -> list[tuple[str, float]]:
        """One frame; returns the events it confirmed as ``(kind, raw time)``."""
        get = pos.get
        if get(self.heel) is None:
            self.reset()
            return []
        for m in self.fore:
            if get(m) is not None:
                break
        else:
            self.reset()
            return []
        tw = self.t
        tw.append(t_s)
        for m, window in self.buf.items():
            p = get(m)
            if p is None:
                window.clear()  # this forefoot marker restarts its window
            else:
                window.append(p)
        if len(tw) < 5:
            return []
        dt = (tw[-1] - tw[0]) / 4.0
        tc = tw[2]  # the frame the derivative belongs to
        # the heel's speed, then the smallest finite forefoot speed (the first of equal ones, as min() of them):
        # :meth:`_speed` written out for each marker (it runs for 6-8 markers per frame)
        d = 10.0 * dt
        bx, by, bz = self.belt
        buf = self.buf
        h = f = math.nan
        heel = True
        for m in self._markers:
            win = buf[m]
            if len(win) < 5:
                x = math.nan
            else:
                p0, p1, p2, p3, p4 = win
                vx = (0.0 + -2.0 * p0[0] + -1.0 * p1[0] + 0.0 * p2[0] + 1.0 * p3[0] + 2.0 * p4[0]) / d - bx
                vy = (0.0 + -2.0 * p0[1] + -1.0 * p1[1] + 0.0 * p2[1] + 1.0 * p3[1] + 2.0 * p4[1]) / d - by
                vz = (0.0 + -2.0 * p0[2] + -1.0 * p1[2] + 0.0 * p2[2] + 1.0 * p3[2] + 2.0 * p4[2]) / d - bz
                x = math.sqrt(vx * vx + vy * vy + vz * vz)
            if heel:
                if not math.isfinite(x):
                    return []
                h, heel = x, False
            elif math.isfinite(x) and not (f <= x):  # f NaN (none yet) or x < f
                f = x
        if f != f:
            return []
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
        #: the markers read per frame with their channel names (built once: no f-string or set per frame)
        names = {"LHEE", "RHEE", *cal.forefoot["left"], *cal.forefoot["right"]}
        self._keys = tuple((m, f"{m}_x_mm", f"{m}_y_mm", f"{m}_z_mm") for m in names)

    @staticmethod
    def _pos(values: Mapping[str, float], m: str) -> Vec | None:
        try:
            p = (values[f"{m}_x_mm"], values[f"{m}_y_mm"], values[f"{m}_z_mm"])
        except KeyError:
            return None
        return None if any(math.isnan(x) for x in p) else p

    def _positions(self, values: Mapping[str, float]) -> dict[str, Vec | None]:
        """:meth:`_pos` of every marker the detector reads (None: missing or a NaN coordinate)."""
        pos: dict[str, Vec | None] = {}
        for m, kx, ky, kz in self._keys:
            try:
                x, y, z = values[kx], values[ky], values[kz]
            except KeyError:
                pos[m] = None
                continue
            pos[m] = None if (x != x or y != y or z != z) else (x, y, z)
        return pos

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
        pos = self._positions(values)
        lh, rh = pos.get("LHEE"), pos.get("RHEE")
        if lh is None or rh is None:
            self.skipped += 1
        else:
            w = self.axes.walking
            # the terms in sum()'s order (0 + t0 + t1 + t2): the same bits, no generator
            self._inter_heel.append((t_s, 0.0 + (lh[0] - rh[0]) * w[0] + (lh[1] - rh[1]) * w[1]
                                     + (lh[2] - rh[2]) * w[2]))
        out: list[tuple[str, str, float]] = []
        sides = self._sides
        for s in SIDES:
            events = sides[s].feed(t_s, pos)
            if not events:
                continue
            for kind, t_raw in events:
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

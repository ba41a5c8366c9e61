"""SCKAFO gait-phase detection from four planar sensors per foot (SCKAFO paper, Tables 1-2), as an estimator.

Per sensor: a threshold with hysteresis (on above ``on``, off below ``off``, both set by the standing
calibration: ``off = lo + 0.25 (hi - lo)``, ``on = lo + 0.45 (hi - lo)`` of the sensor's unloaded ``lo`` and
loaded ``hi`` levels), then **debouncing**: a sensor's new state counts once it has held ``debounce_s``
(15 ms: a contact bounce of 5-20 ms is mostly rejected, at the price of that latency).  The eight debounced bits
form the pattern; a pattern in Table 1 names the part (``TABLE1``), a pattern of all sensors loaded on both feet
for 0.3 s is standing (part 0).

**Plausibility.**  The part advances only in the gait's order (to the next part, or the one after when one was
too short to see); a heel strike (entry into part 1, right, or part 5, left) counts as a step only if the
stride since that leg's previous heel strike lies within [0.6, 1.6] of the median of its last five strides
(within [0.7, 6] s before there are three; the parts' expected durations assume a 2 s cycle until two strides
are known): an earlier "heel strike" is a bounce or a misread and is ignored
(the part stays), a later one starts a new history (the gait had stopped).

**Fault.**  A sensor reading outside its physical range, or, while walking, a pattern outside Table 1 held for
more than ``fault_s`` (a dead or stuck sensor produces one at every stride), is a foot-sensor fault: ``fault``
is 1 from then on (latched: a person clears it by restarting), and the decision controller locks both knees.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from typing import Mapping, Sequence

from backend.domain.devices.base import ChannelSpec, Sample, StreamSpec

LEGS = ("right", "left")
#: Table 1: (right bits, left bits) -> part
TABLE1: dict[tuple[tuple[int, ...], tuple[int, ...]], int] = {
    ((1, 0, 0, 0), (0, 0, 0, 1)): 1, ((1, 1, 0, 0), (0, 0, 0, 0)): 2, ((1, 1, 1, 0), (0, 0, 0, 0)): 3,
    ((1, 1, 1, 1), (0, 0, 0, 0)): 4, ((0, 0, 0, 1), (1, 0, 0, 0)): 5, ((0, 0, 0, 0), (1, 1, 0, 0)): 6,
    ((0, 0, 0, 0), (1, 1, 1, 0)): 7, ((0, 0, 0, 0), (1, 1, 1, 1)): 8}
#: Table 2: the parts' share of the cycle (%) and the periods of (right, left)
PART_PCT = (10.0, 13.0, 12.0, 15.0, 10.0, 13.0, 12.0, 15.0)
PERIODS = ("loading_response", "mid_stance", "mid_stance", "terminal_stance", "pre_swing", "initial_swing",
           "mid_swing", "terminal_swing")


#: the foot sensors' channels (right PS1..4, left PS1..4) and, per leg, the estimate's channels
_SENSOR_NAMES = tuple(f"ps{k}_{leg}_n" for leg in LEGS for k in range(1, 5))
_LEG_OUT_NAMES = tuple((f"pattern_{leg}", f"stance_{leg}", f"loaded_{leg}", f"steps_{leg}", f"knee_{leg}_deg",
                        f"current_{leg}_a") for leg in LEGS)


def own_part(part: int, leg: int) -> int:
    """The part in the leg's own cycle (Table 2: the left leg's part i is the right leg's part i + 4)."""
    if part == 0:
        return 0
    return part if leg == 0 else (part + 3) % 8 + 1


def in_stance(part: int, leg: int) -> bool:
    """Whether the leg is in stance in (detected) ``part`` (own parts 1-5 stance, 6-8 swing; standing: yes)."""
    return own_part(part, leg) <= 5


GAIT_STREAM = StreamSpec("gait", 1000.0, tuple(
    [ChannelSpec("part", "", 0.0, 8.0, role="estimate"), ChannelSpec("fault", "", 0.0, 1.0, role="flag"),
     ChannelSpec("calibrated", "", 0.0, 1.0, role="flag"),
     ChannelSpec("part_elapsed_s", "s", 0.0, 1e4, role="status"),
     ChannelSpec("part_expected_s", "s", 0.0, 1e4, role="status")]
    + [c for leg in LEGS for c in (
        ChannelSpec(f"pattern_{leg}", "", 0.0, 15.0, side=leg, role="estimate"),  # type: ignore[arg-type]
        ChannelSpec(f"stance_{leg}", "", 0.0, 1.0, side=leg, role="flag"),  # type: ignore[arg-type]
        ChannelSpec(f"loaded_{leg}", "", 0.0, 1.0, side=leg, role="flag"),  # type: ignore[arg-type]
        ChannelSpec(f"steps_{leg}", "", 0.0, 1e6, side=leg, role="status"),  # type: ignore[arg-type]
        ChannelSpec(f"knee_{leg}_deg", "deg", -30.0, 130.0, side=leg, role="joint_angle", part="knee"),  # type: ignore[arg-type]
        ChannelSpec(f"current_{leg}_a", "A", -20.0, 20.0, side=leg, role="measured"))]))  # type: ignore[arg-type]


@dataclass
class Thresholds:
    """Per sensor (right PS1..4, left PS1..4): release and contact levels, N."""

    off_n: list[float] = field(default_factory=lambda: [40.0] * 8)
    on_n: list[float] = field(default_factory=lambda: [60.0] * 8)

    @classmethod
    def from_levels(cls, lo: Sequence[float], hi: Sequence[float]) -> "Thresholds":
        if any(h - lo_ < 20.0 for lo_, h in zip(lo, hi)):
            raise ValueError("a sensor's loaded level is within 20 N of its unloaded level: cannot calibrate")
        return cls([lo_ + 0.25 * (h - lo_) for lo_, h in zip(lo, hi)],
                   [lo_ + 0.45 * (h - lo_) for lo_, h in zip(lo, hi)])


def calibrate(values: Sequence[Sequence[float]]) -> Thresholds:
    """Thresholds from the standing calibration's readings (rows of 8 sensors; the patient stands and lifts each
    foot in turn): each sensor's unloaded level is its 5th percentile, its loaded level its 95th."""
    import numpy as np

    arr = np.asarray(values, dtype=float)
    return Thresholds.from_levels(np.percentile(arr, 5, axis=0).tolist(), np.percentile(arr, 95, axis=0).tolist())


class GaitPhaseDetector:
    """The estimator (``EstimatorSlot``): each tick's foot and joint samples -> part, patterns, flags."""

    def __init__(self, thresholds: Thresholds | None = None, debounce_s: float = 0.015, fault_s: float = 0.25,
                 range_n: tuple[float, float] = (-40.0, 1400.0), default_cycle_s: float = 2.0) -> None:
        self.th = thresholds or Thresholds()
        self.calibrated = thresholds is not None
        self.debounce_s, self.fault_s, self.range_n = debounce_s, fault_s, range_n
        #: the cycle the parts' expected durations assume until two strides are known (a slow gait on crutches)
        self.default_cycle_s = default_cycle_s
        self.raw = [1] * 8
        self.bits = [1] * 8
        self.raw_since = [0.0] * 8
        self.part = 0
        self.part_t0 = 0.0
        self.stand_since: float | None = 0.0
        self.invalid_since: float | None = None
        self.fault = False
        self.fault_reason = ""
        self.steps = [0, 0]
        self.last_hs: list[float | None] = [None, None]
        self.strides: list[list[float]] = [[], []]
        self.knee = [5.0, 5.0]
        self.current = [0.0, 0.0]
        self.out: dict[str, float] = {}
        self._median: float | None = None
        self._median_key: tuple[int, list[list[float]]] | None = None
        self._strides_version = 0

    def set_thresholds(self, th: Thresholds) -> None:
        self.th, self.calibrated = th, True

    def median_stride_s(self) -> float | None:
        allst = self.strides[0][-5:] + self.strides[1][-5:]
        return statistics.median(allst) if len(allst) >= 2 else None

    def _plausible_step(self, leg: int, t: float) -> bool | None:
        """True: a step; False: implausibly early (reject); None: too late (accept, restart the history)."""
        last = self.last_hs[leg]
        if last is None:
            return None
        d = t - last
        hist = self.strides[leg][-5:]
        if len(hist) >= 3:
            med = statistics.median(hist)
            if d < 0.6 * med:
                return False
            return True if d <= 1.6 * med else None
        if d < 0.7:
            return False
        return True if d <= 6.0 else None

    def _enter(self, part: int, t: float) -> bool:
        for leg, hs_part in ((0, 1), (1, 5)):
            if part == hs_part:
                ok = self._plausible_step(leg, t)
                if ok is False:
                    return False
                if ok is True:
                    self.strides[leg].append(t - (self.last_hs[leg] or t))
                    self.strides[leg] = self.strides[leg][-10:]
                    self.steps[leg] += 1
                else:
                    self.strides[leg] = []
                self.last_hs[leg] = t
                self._strides_version += 1
        self.part, self.part_t0 = part, t
        return True

    def _feet(self, s: Sample) -> None:
        t = s.t_s
        v = s.values
        vals = [v[n] for n in _SENSOR_NAMES]
        lo, hi = self.range_n
        for x in vals:
            if not (lo <= x <= hi):
                self._set_fault("a foot sensor reads outside its range")
                break
        on, off, raw, raw_since, bits = self.th.on_n, self.th.off_n, self.raw, self.raw_since, self.bits
        debounce = self.debounce_s - 1e-9
        for i, x in enumerate(vals):
            r = 1 if x > on[i] else 0 if x < off[i] else raw[i]
            if r != raw[i]:
                raw[i], raw_since[i] = r, t
            if bits[i] != r and t - raw_since[i] >= debounce:
                bits[i] = r
        pat = (tuple(bits[:4]), tuple(bits[4:]))
        if sum(bits) == 8:
            if self.stand_since is None:
                self.stand_since = t
            if t - self.stand_since >= 0.3 and self.part != 0:
                self.part, self.part_t0 = 0, t
                self.last_hs = [None, None]
            self.invalid_since = None
            return
        self.stand_since = None
        part = TABLE1.get(pat)
        if part is None:
            if self.calibrated and self.part != 0 and sum(self.bits) > 0:
                if self.invalid_since is None:
                    self.invalid_since = t
                elif t - self.invalid_since > self.fault_s:
                    self._set_fault(f"foot-sensor pattern {pat} outside Table 1 for {self.fault_s:g} s")
            return
        self.invalid_since = None
        if part == self.part:
            return
        if self.part == 0 or (part - self.part) % 8 in (1, 2):
            self._enter(part, t)

    def _set_fault(self, reason: str) -> None:
        if not self.fault:
            self.fault, self.fault_reason = True, reason

    def update(self, t_s: float, samples: Sequence[Sample]) -> Mapping[str, float] | None:
        for s in samples:
            if s.stream == "feet":
                self._feet(s)
            elif s.stream == "joints":
                self.knee = [s.values["knee_right_deg"], s.values["knee_left_deg"]]
                self.current = [s.values["current_right_a"], s.values["current_left_a"]]
        key = (self._strides_version, self.strides)
        if key != self._median_key:  # the median of the recent strides changes only when ``_enter`` adds one
            self._median = self.median_stride_s()
            self._median_key = (self._strides_version, [list(self.strides[0]), list(self.strides[1])])
        med = self._median or self.default_cycle_s
        part = self.part
        out = {"part": float(part), "fault": float(self.fault), "calibrated": float(self.calibrated),
               "part_elapsed_s": max(0.0, t_s - self.part_t0),
               "part_expected_s": (PART_PCT[part - 1] / 100.0 * med) if part else 0.0}
        bits = self.bits
        for i, (pattern_n, stance_n, loaded_n, steps_n, knee_n, current_n) in enumerate(_LEG_OUT_NAMES):
            b = bits[4 * i:4 * i + 4]
            out[pattern_n] = float(b[0] * 8 + b[1] * 4 + b[2] * 2 + b[3])
            out[stance_n] = float(in_stance(part, i))
            out[loaded_n] = float(any(b))
            out[steps_n] = float(self.steps[i])
            out[knee_n] = self.knee[i]
            out[current_n] = self.current[i]
        self.out = out
        return out

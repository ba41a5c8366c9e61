"""A virtual NDT therapist pulling the two ASIS ropes by hand (NDT paper section III, Figs. 3-4).

What the paper reports of the therapists: periodic pulls, similar to sinusoids at the gait's frequency (Fig. 4),
each applied on the ASIS *opposite* to the heel that strikes, "at about the time when the heel struck the ground"
(Fig. 3).  The model (all numbers chosen here, none published):

- the therapist watches the patient (the walker's true heel strikes, seen ``perception_delay_s`` late) and
  anticipates the next opposite heel strike from the last stride time; each pull is a raised-cosine pulse of
  one stride's width centred at that prediction plus a personal bias (per session) and a per-pull jitter, so the
  force looks like eq. 1's sinusoid with human irregularity;
- amplitude: a per-session preferred peak (``peak_lb``, varying between sessions), a per-pull variation, and
  fatigue (the peak falls by ``fatigue_per_min`` per minute of pulling; the paper: the trainer "did not become
  fatigued");
- a holding tension ``hold_lb`` keeps the rope taut between pulls.

The station applies the therapist's hands to the ropes while the therapist is *engaged* (the ropes are held by
hand instead of the motors); :meth:`pull_lb` gives the intended forces for display and records.  Protocols reach
it as ``ctx.sim.therapist`` (``backend.domain.devices.sim_hooks.SimTherapist``: the station's ``SimHooks``); on a
real station there is none, the therapist is a person.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel

_cos, _2PI = math.cos, 2.0 * math.pi

if TYPE_CHECKING:
    from sim_devices.ndt.walker import HemipareticWalker


class TherapistParams(BaseModel):
    peak_lb: float = 7.5
    peak_session_cv: float = 0.12
    peak_pull_cv: float = 0.15
    hold_lb: float = 1.5
    timing_bias_sd_s: float = 0.04
    timing_jitter_sd_s: float = 0.07
    perception_delay_s: float = 0.12
    fatigue_per_min: float = 0.02


class VirtualTherapist:
    """Seeded therapist bound to a walker.  ``pull_lb(t)`` -> ``(left_lb, right_lb)`` intended hand forces."""

    def __init__(self, walker: "HemipareticWalker", rng: np.random.Generator, params: TherapistParams) -> None:
        self.walker = walker
        self.rng = rng
        self.p = params
        self.engaged = False
        self.peak_lb = params.peak_lb * float(np.exp(rng.normal(0.0, params.peak_session_cv)))
        self.bias_s = float(rng.normal(0.0, params.timing_bias_sd_s))
        self._engaged_since: float | None = None
        # per rope side: scheduled pulses (t_peak, amplitude, width) and the opposite strikes already seen
        self._pulses: dict[str, list[tuple[float, float, float]]] = {"left": [], "right": []}
        self._seen: dict[str, int] = {"left": 0, "right": 0}
        self.log: list[tuple[str, float, float]] = []  # (side, t_peak, amplitude)

    def engage(self, t_s: float) -> None:
        """The therapist takes the ropes (start of a therapist-guided B phase)."""
        if not self.engaged:
            self.engaged = True
            self._engaged_since = t_s
            for side in ("left", "right"):  # only strikes from now on count
                hs = self.walker.hs_times["right" if side == "left" else "left"]
                self._seen[side] = sum(1 for x in hs if x <= t_s)
                self._pulses[side].clear()

    def release(self) -> None:
        """The therapist lets go of the ropes (end of B, e-stop)."""
        self.engaged = False
        self._engaged_since = None

    def _schedule(self, side: str, t_s: float) -> None:
        opp = "right" if side == "left" else "left"
        hs = self.walker.hs_times[opp]  # seen only once they happened (+ perception delay), below
        p = self.p
        while self._seen[side] < len(hs) and hs[self._seen[side]] + p.perception_delay_s <= t_s:
            i = self._seen[side]
            self._seen[side] += 1
            if i == 0 or hs[i] > t_s:
                continue
            stride = hs[i] - hs[i - 1]
            if not 0.5 < stride < 3.0:
                continue
            t_peak = hs[i] + stride + self.bias_s + float(self.rng.normal(0.0, p.timing_jitter_sd_s))
            minutes = 0.0 if self._engaged_since is None else max(0.0, t_s - self._engaged_since) / 60.0
            fatigue = max(0.5, 1.0 - p.fatigue_per_min * minutes)
            amp = max(0.0, (self.peak_lb - p.hold_lb) * fatigue * (1.0 + p.peak_pull_cv * float(self.rng.normal())))
            self._pulses[side].append((t_peak, amp, stride))
            self.log.append((side, t_peak, amp))
        # forget pulses that are over
        pulses = self._pulses[side]
        while pulses and pulses[0][0] + 0.5 * pulses[0][2] < t_s - 1.0:
            pulses.pop(0)

    def _force(self, side: str, t_s: float) -> float:
        f = self.p.hold_lb
        best = 0.0
        for t_peak, amp, width in self._pulses[side]:
            d = t_s - t_peak
            if -0.5 * width < d < 0.5 * width:
                v = amp * 0.5 * (1.0 + _cos(_2PI * d / width))
                if v > best:  # max(best, v)
                    best = v
        return f + best

    def pull_lb(self, t_s: float) -> tuple[float, float]:
        """Intended hand forces ``(left_lb, right_lb)`` at ``t_s`` (0 when not engaged).

        Called at every integration step while engaged: a side's pulses are (re)scheduled only when an opposite
        heel strike has become visible or its oldest pulse is over (the checks :meth:`_schedule` starts with)."""
        if not self.engaged:
            return 0.0, 0.0
        seen, pulses, hs_times, delay = self._seen, self._pulses, self.walker.hs_times, self.p.perception_delay_s
        for side, opp in (("left", "right"), ("right", "left")):
            hs, k, pl = hs_times[opp], seen[side], pulses[side]
            if (k < len(hs) and hs[k] + delay <= t_s) or (pl and pl[0][0] + 0.5 * pl[0][2] < t_s - 1.0):
                self._schedule(side, t_s)
        return self._force("left", t_s), self._force("right", t_s)

    def truth(self) -> dict[str, object]:
        return {"peak_lb": self.peak_lb, "bias_s": self.bias_s, "pulls": list(self.log), "engaged": self.engaged}

"""The VO2 protocols' heart-rate suspender, runner-owned (``backend.domain.runner.components.Suspender``).

Thesis 5.3.6 stops a test when the subject's heart rate or VO2 become too high.  The heart rate (the chest belt's
``heart_rate.hr_bpm``) is watched by the runner: :class:`HeldCeiling` is Bluesky's ``SuspendCeil`` with a hold
time, i.e. it trips only once the heart rate has stayed above the ceiling for ``hold_s`` (one noisy beat of the
belt, 1-3/min of sinus arrhythmia, does not stop a session), and lets go once it has stayed at or below the resume
level for ``resume_after_s`` (hysteresis, then the runner resumes by itself when ``auto_resume``).

The VO2 ceiling watches the run's own 20 s averages (``vo2_loop``), which are not a station stream the runner
could watch: the run asks for the pause itself (``ctx.request_pause``) and a person resumes (``vo2_loop.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from backend.domain.protocols.vo2_params import HR_CHANNEL, HR_STREAM, Vo2Params
from backend.domain.runner.components import Suspender

#: the heart-rate suspender's name (results ``suspender.pauses[].signal``)
HR_SUSPENDER = "hr"
#: the VO2 ceiling's name in its ``suspender`` events (the run's own, see the module docstring)
VO2_SUSPENDER = "vo2"


@dataclass
class HeldCeiling(Suspender):
    """A :class:`Suspender` that trips only after the signal has been beyond ``suspend_at`` for ``hold_s``."""

    hold_s: float = 0.0
    beyond_since_s: float | None = None

    def observe(self, t_s: float, x: float) -> Literal["trip", "clear", None]:
        if math.isnan(x):
            return None
        if not self.tripped:
            if not self.beyond(x):
                self.beyond_since_s = None
                self.value = x
                return None
            if self.beyond_since_s is None:
                self.beyond_since_s = t_s
            if t_s - self.beyond_since_s < self.hold_s - 1e-9:
                self.value = x
                return None
            self.beyond_since_s = None
        return super().observe(t_s, x)


def hr_suspender(params: Vo2Params) -> HeldCeiling:
    """The heart-rate suspender of these parameters."""
    return HeldCeiling(
        name=HR_SUSPENDER, signal=f"{HR_STREAM}.{HR_CHANNEL}", kind="ceil", suspend_at=params.hr_ceiling_bpm,
        resume_at=params.hr_resume_level_bpm, resume_after_s=params.hr_resume_after_s,
        auto_resume=params.hr_auto_resume, unit="1/min", hold_s=params.hr_ceiling_hold_s,
        message=f"heart rate above the ceiling {params.hr_ceiling_bpm:.0f} /min for {params.hr_ceiling_hold_s:g} s",
    )

"""The VO2 protocols' suspenders, both runner-owned (``backend.domain.runner.components.Suspender``).

Thesis 5.3.6 stops a test when the subject's heart rate or VO2 become too high.

* The heart rate (the chest belt's ``heart_rate.hr_bpm``): :class:`HeldCeiling` is Bluesky's ``SuspendCeil``
  with a hold time, i.e. it trips only once the heart rate has stayed above the ceiling for ``hold_s`` (one noisy
  beat of the belt, 1-3/min of sinus arrhythmia, does not stop a session), and lets go once it has stayed at or
  below the resume level for ``resume_after_s`` (hysteresis, then the runner resumes by itself when
  ``auto_resume``).
* The VO2 (:func:`vo2_suspender`): a plain ``SuspendCeil`` on the 20 s averages, the ``vo2_avg`` stream of the
  runner's estimator slot (``vo2_loop.Vo2WindowEstimator``; the average already smooths breath-to-breath noise, so
  no hold).  The runner runs that estimator while the session is paused too, so it sees the averages come back at
  or below the resume level (standing still in the paused Lokomat, VO2 falls towards its resting value) and
  resumes by itself after ``vo2_resume_after_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from backend.domain.protocols.vo2_params import HR_CHANNEL, HR_STREAM, Vo2Params
from backend.domain.runner.components import Suspender

#: the heart-rate suspender's name (results ``suspender.pauses[].signal``)
HR_SUSPENDER = "hr"
#: the VO2 suspender's name (results ``suspender.pauses[].signal``)
VO2_SUSPENDER = "vo2"
#: the estimator slot (and its stream) of the 20 s VO2 averages the VO2 suspender watches
VO2_ESTIMATE = "vo2_avg"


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


#: the heart-rate and VO2 ceilings resume by themselves at most this often in one session; then a person resumes
#: (a subject whose walking VO2 sits above the ceiling otherwise cycled through ~12 pauses in 1500 s)
MAX_AUTO_RESUMES = 3


def hr_suspender(params: Vo2Params) -> HeldCeiling:
    """The heart-rate suspender of these parameters."""
    return HeldCeiling(
        name=HR_SUSPENDER, signal=f"{HR_STREAM}.{HR_CHANNEL}", kind="ceil", suspend_at=params.hr_ceiling_bpm,
        resume_at=params.hr_resume_level_bpm, resume_after_s=params.hr_resume_after_s,
        auto_resume=params.hr_auto_resume, max_auto_resumes=MAX_AUTO_RESUMES, unit="1/min",
        hold_s=params.hr_ceiling_hold_s,
        message=f"heart rate above the ceiling {params.hr_ceiling_bpm:.0f} /min for {params.hr_ceiling_hold_s:g} s",
    )


def vo2_suspender(params: Vo2Params, ceiling_ml_min: float, resume_ml_min: float) -> Suspender:
    """The VO2 suspender: ``vo2_avg.vo2_ml_min`` above ``ceiling_ml_min`` pauses, at or below ``resume_ml_min``
    for ``vo2_resume_after_s`` resumes (``vo2_auto_resume``)."""
    return Suspender(
        name=VO2_SUSPENDER, signal=f"{VO2_ESTIMATE}.vo2_ml_min", kind="ceil", suspend_at=ceiling_ml_min,
        resume_at=resume_ml_min, resume_after_s=params.vo2_resume_after_s, auto_resume=params.vo2_auto_resume,
        max_auto_resumes=MAX_AUTO_RESUMES, unit="ml/min",
        message=f"20 s VO2 above the ceiling {ceiling_ml_min:.0f} ml/min "
        f"({100 * params.vo2_ceiling_fraction:.0f} % of the VO2 peak)",
    )

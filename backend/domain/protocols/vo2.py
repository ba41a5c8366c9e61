"""VO2 protocols of thesis chapter 5: ``vo2_identification`` and ``vo2_control`` (the package's overview).

The code is in ``vo2_params`` (parameters), ``work_rate_walk`` (the inner loop, shared with the work-rate tests),
``vo2_loop`` (the 20 s VO2), ``vo2_suspenders`` (the runner-owned heart-rate and VO2 ceilings), ``vo2_run`` (what
both runs share), ``vo2_identification``, ``vo2_control`` with ``vo2_control_results``, and ``vo2_results`` (the
results models); this module re-exports their public names.

The plant (thesis Fig. 5.3) is the subject following a reference work rate by biofeedback (the inner loop of
chapter 4, :mod:`.work_rate_feedback`) and their oxygen uptake responding to the work done; VO2 is measured
breath
by breath and averaged over 20 s periods in real time (5.3.3, Fig. 5.2; ``BreathAverager``).

``vo2_identification`` (5.3.4, 5.3.6): rest (baseline VO2), passive walking (the work-rate estimator's passive
model), then a PRBS reference work rate between 25 % and 50 % of the patient's maximum "such that the longest
time
between a change in work rate levels was approximately equal to the expected rise time" (200 s, 5.5); ARX
models
of the orders of Table 5.2 fitted on the first part and validated on the rest (eq. 2.15), one chosen by
``choose_model`` (fit minus 4 points per parameter, which picks arx111 as the thesis did); stored on the
patient.

``vo2_control`` (5.3.5-5.3.6, 5.4.4): rest, passive walking (calibration), then the controller is armed
"during
the last portion of the passive phase" with the reference at the passive VO2, so its work-rate output starts
near
zero; then the active phase with a square-wave VO2 reference whose levels correspond to work rates inside the
identified range; the RST controller (:mod:`.vo2_design`) sets the target work rate the subject follows,
saturated
to 0-50 % of the maximum with the anti-windup of eq. 2.41.  The ideal response is the nominal closed loop
(``q^-k lambda B^- / A_m``, eqs. 2.22-2.23; with the pre-filter, ``A_f``).

Both have two suspenders.  Heart rate above ``hr_ceiling_bpm`` for ``hr_ceiling_hold_s`` pauses the session (a
runner-owned suspender, ``vo2_suspenders.py``), which resumes by itself once the heart rate has stayed at or below
``hr_resume_bpm`` for ``hr_resume_after_s`` (hysteresis; ``hr_auto_resume = false``: a person resumes).  A 20 s VO2
average above ``vo2_ceiling_fraction`` of the patient's VO2 peak pauses it too (runner-owned as well, on the 20 s
averaging, a runner estimator slot that goes on while paused), and it resumes by itself once the averages have
stayed at or below ``vo2_resume_fraction`` for ``vo2_resume_after_s``.  While paused the station is safe (the
orthosis stops); on resume the control's 20 s grid restarts and the controller is re-enabled bumplessly from its
last output.

Sample convention (docs/vo2.md): ``u(k)`` is the reference work rate held over ``[t0 + kT, t0 + (k+1)T)``,
``y(k)``
the average over ``[t0 + (k-1)T, t0 + kT)``, available at ``t0 + kT``: the averaging is arx111's one sample of
delay, and at ``t0 + kT`` the controller computes ``u(k)`` from ``y(k)``.

Choices the thesis leaves open (all parameters, stated):

* durations: identification rest 300 s, passive 300 s, PRBS 2000 s with its first 200 s left out of the
  identification (the walk from 0 W to the PRBS levels); control rest 180 s, passive 300 s, armed 120 s,
  active
  1600 s (a square wave of period 800 s, two levels of 400 s, twice the rise time);
* PRBS holds drawn between 40 s and the rise time (``prbs_method="random"``), or a maximum-length sequence;
* the square wave's levels: the steady VO2 of work rates at 30 % and 45 % of the maximum under the design
  model,
  above the VO2 at arming;
* the arming reference: the passive VO2 measured in *this* session's passive phase (``arming_reference =
  "session"``, default, so that the output really starts near zero despite day-to-day variation) or the one
  stored by the identification (``"identification"``, the thesis's literal wording);
* the estimate is shown to the subject (``show_estimate``, default true): the thesis's inner loop is chapter
  4's
  volitional feedback (5.3.5: "the success of the overall control loop depends on the ability of the subject
  to
  match the reference work rate via the volitional feedback control method described in the previous chapter";
  Fig. 5.8 plots the estimated work rates).  With ``show_estimate = false`` the display shows the target only.
  Identification and control must use the same setting: it is part of the plant.
"""

from __future__ import annotations

from backend.domain.protocols.vo2_control import Vo2Control, Vo2ControlRun, Vo2RstLaw
from backend.domain.protocols.vo2_identification import Vo2Identification, Vo2IdentificationRun
from backend.domain.protocols.vo2_params import (
    BREATH_STREAM,
    DESIGN_MODEL_SOURCES,
    HR_CHANNEL,
    HR_STREAM,
    TABLE_5_2_ORDERS,
    VO2_CHANNEL,
    VO2_RECORD,
    ModelIn,
    Vo2ControlParams,
    Vo2IdentificationParams,
    Vo2Params,
)
from backend.domain.protocols.vo2_results import Vo2ControlResults, Vo2IdentificationResults

__all__ = [
    "BREATH_STREAM", "DESIGN_MODEL_SOURCES", "HR_CHANNEL", "HR_STREAM", "TABLE_5_2_ORDERS", "VO2_CHANNEL",
    "VO2_RECORD", "ModelIn", "Vo2Control", "Vo2ControlParams", "Vo2ControlResults", "Vo2ControlRun",
    "Vo2Identification", "Vo2IdentificationParams", "Vo2IdentificationResults", "Vo2IdentificationRun",
    "Vo2Params", "Vo2RstLaw",
]

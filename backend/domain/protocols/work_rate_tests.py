"""Lokomat work-rate protocols of thesis chapter 4: ``max_effort``, ``set`` (step exercise test), ``iet``
(incremental exercise test).

Thesis 4.3.11: "the experimental sessions consisted of 4 distinct phases ... a rest phase where the subject
simply stood in the Lokomat, a primary passive walking phase, an active walking phase, and a secondary passive
walking phase".  The primary passive phase calibrates the passive force model (4.3.5-4.3.8; first half fits,
second validates, model type and order chosen by validation fit as 4.5 recommends); in the active phase the
subject follows a target by biofeedback (Fig. 4.11) -- a step from 0 to 40 % of the maximal work rate (SET),
or a ramp that reaches the maximum in about 10 minutes (IET).  "The characteristics of the SETs and IETs were
determined using data from maximal effort tests conducted during initial familiarisation sessions where the
subjects performed brief periods of maximal volitional force production": ``max_effort``.  The estimate is
shown in the active phase only: 4.5 recommends hiding it in the final passive phase, where subjects seeing an
elevated reading pushed against the motion (the patient display shows "relax";
``show_estimate_in_final_passive`` reproduces the thesis's original set-up).

Choices the thesis leaves open (stated, all parameters):

* durations: rest 2 min, passive 4 min, active 10 min (SET), final passive 4 min; the thesis gives none;
* ``settle_s`` (15 s) at the start of the primary passive phase is not used for calibration (the treadmill
  accelerates, 0.1 m/s^2);
* which estimate the display shows: ``feedback_estimate`` (see :mod:`.work_rate_feedback`; default the
  rectification-corrected one, the thesis's one on request; both always reported);
* tracking statistics (results ``tracking``: RMSE, fraction within +-10 % of the target) over the active phase
  after ``tracking_settle_s`` (30 s: the subject's step response), on the *displayed* estimate, the quantity
  the subject controls; the same for the other estimate and, on a simulator, for the true active work rate;
* IET end: the clinician advances the phase, or the subject "can no longer follow": the displayed estimate
  stays below ``(1 - end_shortfall_fraction)`` of the target for ``end_after_s`` once the target is above
  ``end_min_target_fraction`` of the maximum; ``max_active_s`` bounds the phase;
* maximal effort: each bout's work rate is the mean displayed estimate over the bout after ``bout_settle_s``
  (the 1.8 s rise of the 1.2 rad/s filter plus the subject's reaction), the maximum is the best bout.

Results per API_CONTRACT.md (``max_work_rate_w``, ``passive_model {type, order, fit_pct}``, ``tracking
{rmse_w, within_10pct_fraction}``) plus the offset in the secondary passive phase, the Table 4.2
cross-validation against the passive models of earlier sessions stored on the patient
(:mod:`.passive_model_history`), a recalibration recommendation, the expected bias of the thesis's estimate
(eqs. 4.33-4.41) and, for a simulated station, the estimates against the simulator's ground truth (the
``simulator_truth`` block, named as in API_CONTRACT.md; never a measurement, and absent on a real station).
``patient_updates`` stores this session's passive model (and, for ``max_effort``, the maximal work rate).

Where it lives (issue 12: a protocol is a small plan): parameters and the SET/IET target
strategies in :mod:`.work_rate_params`, the shared run in :mod:`.work_rate_run`, SET and IET (one run class,
the strategy chosen by the params) in :mod:`.work_rate_exercise`, ``max_effort`` in
:mod:`.work_rate_max_effort`, the results computed from the record in :mod:`.work_rate_results` and
:mod:`.work_rate_calibration`.  This module keeps the names the registry and other modules import from it.
"""

from __future__ import annotations

from backend.domain.protocols.work_rate_exercise import (
    ExerciseResults,
    ExerciseTest,
    ExerciseTestRun,
    IetResults,
    IetTest,
    SetResults,
    SetTest,
)
from backend.domain.protocols.work_rate_max_effort import (
    MAX_EFFORT_MODEL_KEY,
    MaxEffort,
    MaxEffortResults,
    MaxEffortRun,
)
from backend.domain.protocols.work_rate_params import (
    LOKOMAT_STATIONS,
    IetParams,
    MaxEffortParams,
    RampTarget,
    SetParams,
    StepTarget,
    WorkRateParams,
    resolve_max_work_rate,
)
from backend.domain.protocols.work_rate_results import truth_note
from backend.domain.protocols.work_rate_run import CALIBRATION_DESIGN, WorkRateRun

__all__ = [
    "CALIBRATION_DESIGN",
    "LOKOMAT_STATIONS",
    "MAX_EFFORT_MODEL_KEY",
    "ExerciseResults",
    "ExerciseTest",
    "ExerciseTestRun",
    "IetParams",
    "IetResults",
    "IetTest",
    "MaxEffort",
    "MaxEffortParams",
    "MaxEffortResults",
    "MaxEffortRun",
    "RampTarget",
    "SetParams",
    "SetResults",
    "SetTest",
    "StepTarget",
    "WorkRateParams",
    "WorkRateRun",
    "resolve_max_work_rate",
    "truth_note",
]

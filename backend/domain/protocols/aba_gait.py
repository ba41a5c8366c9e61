"""``aba_gait``: A-B-A gait trials with the automatic NDT rope trainer (NDT paper sections II-V).

Phases: ``tare`` (ropes slack: the load cells' zero), ``A1`` (walking, no pulls), ``B`` (guided by the therapist's
hands or by the trainer's motors), ``A2`` (walking, no pulls).  A visit can run both guides with a rest between
(``visit="therapist_then_trainer"`` as in the paper, or the reverse): phases ``A1_th, B_th, A2_th, rest, A1_tr, B_tr,
A2_tr``, and the results compare the two as Table II does.  Each phase is typed (``role`` A1/B/A2, ``guide``
therapist/trainer, ``kind``): ``aba_gait_params``.

The protocol is a small plan over runner-owned parts:

- the run (``aba_gait_run.AbaGaitRun``): tare, live gait detection (per-cycle Asym_SP and Asym_SL, NDT eqs.
  12-13, for the live view and the patient display), the phase-B gating and the over-limit fault;
- the ropes' force control, the controller slot ``ropes`` (both motors): in a trainer B each rope follows its
  force profile (eq. 1 kept inside [F_min, F_max], ``force_profile``; phase-locked to the detected opposite heel
  strikes by default, ``aba_gait_trainer``) through the H-infinity loop (``backend.domain.control.ndt_force_loop``:
  ``RopeForceLaw``), ramped in over ``ramp_s`` at the start of B and out at its end, capped at the patient's rope
  force limit; the runner steps it at 250 Hz and records its terms (``ctrl_ropes``); outside B the motors idle;
- design steps off the loop (``ctx.design``): the trainer's plan and force loop design, held for by the phase
  before the trainer's B; the therapist's expert profile (section III) at the end of a therapist B;
- the simulator's hooks (``ctx.sim``): the virtual therapist and the simulated patient's rest; on a real station
  (``ctx.sim is None``) nothing is called: the therapist is a person;
- the results (``aba_gait_results.compute``), a pure function of the recorded run.

Safety: a trainer B cannot start before the live gait detector is calibrated and has seen ``MIN_STRIDES_FOR_B``
strides (started earlier, the profile switched on mid-B as a step that drove the ropes to 23.5-29 lb against a
20 lb limit): a person's "next phase" into it is refused with the reason (``advance_refusal``, the API's 409;
shown live as ``advance_blocked``), and A's end is held until then (at most ``B_HOLD_MAX_S``, then a fault).  The
rope force limit is declared to the runner's force governor (``patient_limits``: per rope, on its load cell,
minus the tare), which shrinks the motor command in a band below the limit and caps its contribution; the
actuators are rate- and range-limited by the supervisor; a rope force more than ``over_limit_margin_lb`` above
the limit for 0.25 s still faults the session (ropes released: the second line); a load cell at its 50 lb full
scale raises the overload flag, which the supervisor treats as out of range (fault, ropes released); the e-stop
and the load-cell watchdog release the ropes.

Results: per phase mean/SD/n of both indices from the offline Zeni detection of the whole block (the live
detector is for display), Table II layout with improvement marks, the Fig. 8 per-cycle series, force tracking
RMSE per side over the trainer's B after its ramp-in and before its ramp-out, the force profile used and learnt.
"""

from __future__ import annotations

from typing import Any, Mapping

from backend.domain.devices.base import StationInfo
from backend.domain.protocols.aba_gait_analysis import fit_live_axes
from backend.domain.protocols.aba_gait_params import (
    B_HOLD_MAX_S,
    CALIBRATION_S,
    MIN_STRIDES_FOR_B,
    AbaGaitParams,
    plan_phases,
)
from backend.domain.protocols.aba_gait_results import AbaGaitResults, compute
from backend.domain.protocols.aba_gait_run import ROPES, AbaGaitRun
from backend.domain.protocols.aba_gait_trainer import build_force_loops
from backend.domain.protocols.base import Phase, ProtocolDefinition
from backend.domain.runner.record import RunRecord

#: the force loop's design as the trainer's plan makes it (bench/bench_tick_phase_changes.py times it alone)
_build_force_loops = build_force_loops

__all__ = ["AbaGait", "AbaGaitParams", "AbaGaitResults", "AbaGaitRun", "B_HOLD_MAX_S", "CALIBRATION_S",
           "MIN_STRIDES_FOR_B", "ROPES", "compute", "fit_live_axes"]


class AbaGait(ProtocolDefinition[AbaGaitParams]):
    id = "aba_gait"
    title = "A-B-A gait trial with the NDT rope trainer"
    description = ("Walking before (A), during (B, guided by the therapist or the trainer) and after (A') "
                   "treatment; per-cycle swing-time and step-length asymmetry (NDT paper).")
    stations = ("ndt",)
    Params = AbaGaitParams
    Results = AbaGaitResults
    #: 2: the therapist's learnt profile is cut at the foot-speed heel strikes (issue 14), not Zeni's
    analysis_version = 2

    def phases(self, params: AbaGaitParams) -> list[Phase]:
        return plan_phases(params)

    def check_patient(self, params: AbaGaitParams, patient: Mapping[str, Any]) -> None:
        if patient.get("paretic_side") not in ("left", "right"):
            raise ValueError("the patient record needs a paretic side (left or right) for the asymmetry indices")

    def create_run(self, params: AbaGaitParams, station: StationInfo, patient: Mapping[str, Any]) -> AbaGaitRun:
        self.check_patient(params, patient)
        return AbaGaitRun(params, station, patient, self.phases(params))

    def compute(self, record: RunRecord) -> AbaGaitResults:
        return compute(record)

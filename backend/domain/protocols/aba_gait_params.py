"""``aba_gait``'s parameters, constants and typed phases (the plan; see ``aba_gait.py`` for the protocol).

Phases are typed (``Phase.kind``, ``role``, ``guide``) so that the results read the A-B-A blocks from the plan
stored with the session, not from phase names: ``role`` is ``"A1"``, ``"B"`` or ``"A2"`` (``None`` for the tare
and the rest), ``guide`` is the block's guide, ``"therapist"`` or ``"trainer"``, on all three phases of a
block (only B is guided: ``kind`` ``"guided_walk"``; A1 and A2 are walked without pulls: ``kind`` ``"walk"``).
"""

from __future__ import annotations

from typing import Any, Literal, Mapping

from pydantic import Field

from backend.domain.devices.base import Side
from backend.domain.protocols.base import SAFETY, Phase, ProtocolParams

SIDES: tuple[Side, ...] = ("left", "right")
OPPOSITE: dict[str, Side] = {"left": "right", "right": "left"}
Guide = Literal["therapist", "trainer"]
GUIDE_SUFFIX: dict[str, str] = {"therapist": "th", "trainer": "tr"}
ROLES = ("A1", "B", "A2")
#: markers the analysis needs (heels, toes, pelvis); the rest of the Helen Hayes set is not buffered
ANALYSIS_MARKERS = ("LHEE", "RHEE", "LTOE", "RTOE", "SACR", "LPSI", "RPSI", "LASI", "RASI")
CALIBRATION_S = 10.0  # walking needed before the live detector's axes are found
#: strides the live detector must have seen before a trainer B may start (the recent stride needs as many)
MIN_STRIDES_FOR_B = 6
#: the longest A is held on past its end waiting for that calibration; then the session faults
B_HOLD_MAX_S = 120.0
#: the longest A is held on for the therapist's profile being learnt (off the loop) before a trainer B; the
#: force loop's own design is held by the runner (``ctx.design(..., needed_by=B)``, ``DESIGN_TIMEOUT_S``)
PROFILE_WAIT_MAX_S = 10.0
DEFAULT_FORCE_LIMIT_LB = 15.0


class AbaGaitParams(ProtocolParams):
    guide: Guide = Field("trainer", description="who guides in B (single A-B-A)")
    visit: Literal["single", "therapist_then_trainer", "trainer_then_therapist"] = Field(
        "single", description="one A-B-A, or both guides with a rest between (the paper: therapist first)")
    tare_s: float = Field(3.0, ge=1.0, le=30.0, description="tare phase, ropes slack (s)")
    a1_s: float = Field(180.0, ge=20.0, le=1800.0, description="A (before treatment) duration (s)")
    b_s: float = Field(360.0, ge=20.0, le=3600.0, description="B (treatment) duration (s)")
    a2_s: float = Field(180.0, ge=20.0, le=1800.0, description="A' (after treatment) duration (s)")
    rest_s: float = Field(1800.0, ge=0.0, le=7200.0,
                          description="rest of the patient between the two A-B-A (s); the paper: about 30 min")
    rest_phase_s: float = Field(60.0, ge=5.0, le=7200.0,
                                description="length of the rest phase in the session (s); advance it by hand")
    force_limit_lb: float | None = Field(None, json_schema_extra=SAFETY, gt=0.5, le=40.0,
                                         description="rope force limit (lb); default: the patient's, else 15 lb")
    over_limit_margin_lb: float = Field(3.0, json_schema_extra=SAFETY, ge=0.5, le=10.0,
                                        description="fault above limit + margin (lb)")
    ramp_s: float = Field(5.0, json_schema_extra=SAFETY, ge=0.0, le=60.0,
                          description="ramp-in and ramp-out of the trainer's force (s)")
    profile: Literal["sinusoid", "phase_locked"] = Field(
        "phase_locked", description="re-timed at each detected opposite heel strike (default), or the paper's "
        "fixed-frequency sinusoid (drifts out of phase unless the patient entrains to it)")
    reference_path: Literal["paper", "two_dof"] = Field(
        "two_dof", description="paper: C_pre on the whole reference; two_dof: mean fed forward (see docs)")
    loop_rate_hz: float = Field(250.0, ge=200.0, le=1000.0, description="force loop rate (Hz)")
    default_f_max_lb: float = Field(6.0, json_schema_extra=SAFETY, gt=0.5, le=40.0,
                                    description="trainer profile when none is learnt (lb)")
    default_f_min_lb: float = Field(1.0, json_schema_extra=SAFETY, ge=0.5, le=20.0,
                                    description="trainer profile when none is learnt (lb)")
    default_pull_delay_pct: float = Field(5.0, ge=-30.0, le=60.0,
                                          description="force maximum after the opposite heel strike (% of cycle)")


def force_limit_lb(params: AbaGaitParams, patient: Mapping[str, Any]) -> float:
    """The rope force limit of this session: the parameter, else the patient's, else the default (lb)."""
    return float(params.force_limit_lb or patient.get("rope_force_limit_lb") or DEFAULT_FORCE_LIMIT_LB)


def main_guide(params: AbaGaitParams) -> Guide:
    """The guide whose block the results' top-level ``phases`` show (the trainer's in a two-guide visit)."""
    return "trainer" if params.visit != "single" else params.guide


def visit_guides(params: AbaGaitParams) -> tuple[Guide, ...]:
    """The guides of the A-B-A blocks, in the order they run."""
    if params.visit == "single":
        return (params.guide,)
    return ("therapist", "trainer") if params.visit == "therapist_then_trainer" else ("trainer", "therapist")


def block_phases(params: AbaGaitParams, guide: Guide, suffix: str) -> list[Phase]:
    """One A-B-A block: ``A1``, ``B``, ``A2`` (names suffixed ``_th``/``_tr`` in a two-guide visit)."""
    sfx = f"_{suffix}" if suffix else ""
    who = "therapist" if guide == "therapist" else "NDT trainer"
    return [
        Phase(f"A1{sfx}", f"A: walking before treatment ({who} block)", params.a1_s, "phase",
              kind="walk", role="A1", guide=guide),
        Phase(f"B{sfx}", f"B: walking guided by the {who}", params.b_s, "phase",
              kind="guided_walk", role="B", guide=guide),
        Phase(f"A2{sfx}", f"A': walking after treatment ({who} block)", params.a2_s, "phase",
              kind="walk", role="A2", guide=guide),
    ]


def plan_phases(params: AbaGaitParams) -> list[Phase]:
    """The phases of a session: the tare, then one A-B-A block, or two with a rest between."""
    tare = [Phase("tare", "Tare: ropes slack, patient standing", params.tare_s, "phase", manual_advance=False,
                  kind="tare", guide="none")]
    guides = visit_guides(params)
    if len(guides) == 1:
        return tare + block_phases(params, guides[0], "")
    rest = [Phase("rest", "Rest between the two A-B-A", params.rest_phase_s, "relax", kind="rest", guide="none")]
    return (tare + block_phases(params, guides[0], GUIDE_SUFFIX[guides[0]]) + rest
            + block_phases(params, guides[1], GUIDE_SUFFIX[guides[1]]))

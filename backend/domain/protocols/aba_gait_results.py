"""``aba_gait``'s results: a pure function of the recorded run (``compute(record)``, issue 12).

Read from the record only:

* the A-B-A blocks from the plan (the phases' ``role`` and ``guide``) and the times they ran (``record.phases``);
* per block, the gait analysis of ``/gait/analyze`` over the block's recorded ``mocap`` (Zeni et al. 2008
  coordinate method; swing-time and step-length asymmetry, NDT eqs. 12-13), split by phase
  (``aba_gait_analysis.block_analysis``), and NDT Table II from the per-block summaries;
* the therapist's expert profile (NDT section III), learnt again from the therapist B's recorded ``mocap`` and
  tared rope forces (``force_ref``) with the function the run used;
* what the trainer used, from the event the run emitted when its B started (``setting`` "trainer guiding ...":
  the profile, its source, the force loop's design, the B window and ramp), and the rope force tracking RMSE per
  side over that B after its ramp-in and before its ramp-out, from ``force_ref`` (the samples the trainer's law
  set a reference for);
* the simulator's truth (``record.sim_truth``, the ``sim_truth`` block; ``None`` on a real station).

The same record gives the same JSON, bit for bit (no clock, no randomness; blocks in plan order).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict

from backend.domain.analysis.asymmetry import table_ii
from backend.domain.analysis.force_profile import ForceProfile
from backend.domain.protocols.aba_gait_analysis import block_analysis, learn_expert_profiles
from backend.domain.protocols.aba_gait_params import (
    ANALYSIS_MARKERS,
    ROLES,
    SIDES,
    AbaGaitParams,
    force_limit_lb,
    main_guide,
    plan_phases,
)
from backend.domain.protocols.base import ProtocolResults
from backend.domain.runner.record import EventRecord, RunRecord

#: the message the run's trainer event starts with (``AbaGaitRun._start_trainer``)
TRAINER_EVENT = "trainer guiding"
METHOD = ("gait events: Zeni et al. 2008 coordinate method on heel/toe vs pelvis markers; indices NDT eqs. 12-13; "
          "RMSE over trainer B after ramp-in and before ramp-out")
SIM_NOTE = "from the simulator, never measured"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class IndexSummary(_Model):
    """Mean, sample SD and count of one index's finite per-cycle values (``None``: undefined)."""

    mean: float | None
    sd: float | None
    n: int


class PhaseIndices(_Model):
    asym_sp_pct: IndexSummary
    asym_sl_pct: IndexSummary


class BlockResult(_Model):
    """One A-B-A block: per phase (A1, B, A2) both indices; cycles the analysis rejected; its stride period."""

    phases: dict[str, PhaseIndices]
    rejected_cycles: int
    stride_period_s: float | None


class CycleRow(_Model):
    """One paretic gait cycle of a block (NDT Fig. 8's series)."""

    guide: str
    phase: str
    t_end_s: float
    asym_sp_pct: float | None
    asym_sl_pct: float | None


class ProfileInfo(_Model):
    """The trainer's profile: its mode, where it came from and the profile per side (None: no trainer B ran)."""

    mode: str
    source: str | None
    used: dict[str, ForceProfile] | None


class AbaGaitResults(ProtocolResults):
    """The results of an ``aba_gait`` session (the JSON the dashboard's gait page reads)."""

    paretic_side: str
    guide: str
    visit: str
    #: the main guide's block (the trainer's in a two-guide visit)
    phases: dict[str, PhaseIndices]
    force_tracking_rmse_lb: dict[str, float | None]
    force_tracking_samples: dict[str, int]
    by_guide: dict[str, BlockResult]
    table_ii: dict[str, Any] | None
    cycles: list[CycleRow]
    #: gait cycles the live detector found (the ``gait_cycles`` stream; for display only)
    live_cycles: int
    force_limit_lb: float
    profile: ProfileInfo
    #: the force loop's design the trainer used (``ForceLoopDesign.to_dict``), None without a trainer B
    force_loop: dict[str, Any] | None
    method: str
    analysis_errors: list[str]
    learned_profile: dict[str, ForceProfile] | None = None
    patient_updates: dict[str, Any] | None = None


def _blocks(record: RunRecord, p: AbaGaitParams) -> dict[str, dict[str, str]]:
    """guide -> role -> phase name, in plan order, from the plan stored with the session (the phases' own
    ``role``/``guide``); a plan stored without them is rebuilt from the parameters."""
    plan: list[Mapping[str, Any]] = list(record.plan)
    if not plan or any("role" not in ph for ph in plan):
        plan = [{"name": ph.name, "role": ph.role, "guide": ph.guide} for ph in plan_phases(p)]
    out: dict[str, dict[str, str]] = {}
    for ph in plan:
        if ph.get("role") in ROLES and ph.get("guide") in ("therapist", "trainer"):
            out.setdefault(str(ph["guide"]), {})[str(ph["role"])] = str(ph["name"])
    return out


def _ran(record: RunRecord, name: str) -> tuple[float, float] | None:
    """``(start, end)`` of a phase that ran to its end (None: it did not, or the session ended inside it)."""
    ph = record.phase(name)
    if ph is None or ph.t_end_s is None:
        return None
    return ph.t_start_s, ph.t_end_s


def _markers(record: RunRecord, t0: float, t1: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The analysis markers' coordinates recorded with ``t0 <= t < t1``: ``(t, {marker: (n, 3) mm})``."""
    w = record.stream("mocap").window(t0, t1)
    present = {n[: -len("_x_mm")] for n in w.names if n.endswith("_x_mm")}
    names = [m for m in ANALYSIS_MARKERS if m in present]
    return w.t_s, {m: np.stack([w.column(f"{m}_{a}_mm") for a in "xyz"], axis=1) for m in names}


def _trainer_event(record: RunRecord) -> EventRecord | None:
    found = [e for e in record.events_of("setting") if e.message.startswith(TRAINER_EVENT) and "loop" in e.data]
    return found[-1] if found else None


def _tracking(record: RunRecord, trainer: EventRecord | None) -> tuple[dict[str, float | None], dict[str, int]]:
    """RMSE of the tared rope force against the trainer's reference per side, over the trainer's B after its
    ramp-in and before its ramp-out (``force_ref`` samples with a reference: those the law was engaged for)."""
    rmse: dict[str, float | None] = {s: None for s in SIDES}
    count: dict[str, int] = {s: 0 for s in SIDES}
    if trainer is None or not record.has("force_ref"):
        return rmse, count
    a, b = (float(x) for x in trainer.data["window_s"])
    ramp = float(trainer.data["ramp_s"])
    fr = record.stream("force_ref")
    t = fr.t_s
    inside = (t >= a + ramp) & (t <= b - ramp)
    for s in SIDES:
        ref, y = fr.column(f"{s}_ref_lb"), fr.column(f"{s}_force_tared_lb")
        e = (y - ref)[inside & np.isfinite(ref) & np.isfinite(y)]
        count[s] = int(e.size)
        rmse[s] = math.sqrt(math.fsum((e * e).tolist()) / e.size) if e.size else None
    return rmse, count


def _learned(record: RunRecord, blocks: Mapping[str, Mapping[str, str]],
             errors: list[str]) -> dict[str, ForceProfile] | None:
    """The therapist's profile from the therapist B that ran to its end (None: none did, or no profile)."""
    name = blocks.get("therapist", {}).get("B")
    span = _ran(record, name) if name is not None else None
    if span is None or not (record.has("force_ref") and record.has("mocap")):
        return None
    t_m, markers = _markers(record, *span)
    fr = record.stream("force_ref").window(*span)
    try:
        return learn_expert_profiles(t_m, markers, fr.t_s, fr.column("left_force_tared_lb"),
                                     fr.column("right_force_tared_lb"))
    except ValueError as exc:
        errors.append(f"profile extraction: {exc}")
        return None


def compute(record: RunRecord) -> AbaGaitResults:
    """The results of a recorded ``aba_gait`` session (see the module docstring)."""
    p = AbaGaitParams.model_validate(record.params)
    patient = record.patient
    paretic = patient["paretic_side"]
    blocks = _blocks(record, p)
    errors: list[str] = []
    learned = _learned(record, blocks, errors)
    by_guide: dict[str, dict[str, Any]] = {}
    cycles: list[dict[str, Any]] = []
    for guide, names in blocks.items():
        spans = {role: _ran(record, names[role]) if role in names else None for role in ROLES}
        if any(span is None for span in spans.values()) or not record.has("mocap"):
            continue
        bounds = {role: span for role, span in spans.items() if span is not None}
        t, markers = _markers(record, bounds["A1"][0], bounds["A2"][1])
        try:
            summary, rows = block_analysis(t, markers, paretic, guide, bounds)
        except ValueError as exc:
            errors.append(f"{guide} block: {exc}")
            continue
        by_guide[guide] = summary
        cycles.extend(rows)
    trainer = _trainer_event(record)
    rmse, count = _tracking(record, trainer)
    guide = main_guide(p)
    code = str(patient.get("code") or "patient")
    sim = record.sim_truth
    learned_json = {s: learned[s].model_dump() for s in SIDES} if learned is not None else None
    return AbaGaitResults(
        partial=not record.completed,
        sim_truth={"note": SIM_NOTE, "plants": sim.get("plants"), "clipped_samples": sim.get("clipped_samples")}
        if sim is not None else None,
        paretic_side=paretic,
        guide=guide,
        visit=p.visit,
        phases=by_guide.get(guide, {}).get("phases", {}),
        force_tracking_rmse_lb=rmse,
        force_tracking_samples=count,
        by_guide={g: BlockResult.model_validate(r) for g, r in by_guide.items()},
        table_ii=table_ii({code: {g: r["phases"] for g, r in by_guide.items()}}) if by_guide else None,
        cycles=[CycleRow.model_validate(r) for r in cycles],
        live_cycles=len(record.stream("gait_cycles")) if "gait_cycles" in record.streams else 0,
        force_limit_lb=force_limit_lb(p, patient),
        profile=ProfileInfo(mode=p.profile, source=trainer.data.get("source") if trainer else None,
                            used=trainer.data.get("profile") if trainer else None),
        force_loop=trainer.data.get("loop") if trainer else None,
        method=METHOD,
        analysis_errors=errors,
        learned_profile=learned,
        patient_updates={"models": {"ndt_force_profile": learned_json}} if learned_json is not None else None,
    )

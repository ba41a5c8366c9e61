"""The session process's parent answers "next phase" from the child's latest live frame; a state document of a new
phase can arrive before that phase's first frame, and the previous phase's reason must not be given for it."""

from __future__ import annotations

import pytest

from backend.domain.runner.documents import LiveDoc, ProtocolLive, StateDoc
from backend.domain.runner.lifecycle import SessionState
from backend.domain.runner.runner import CommandRefused
from backend.services.process_runner import ProcessRunner


def _frame(phase: str, blocked: str | None) -> LiveDoc:
    return LiveDoc(session_id=1, t_s=1.0, sample_t_s=1.0, sample_wall_time_s=None, wall_time_s=0.0,
                   state="running", reason=None, phase=phase, phase_index=0, phase_elapsed_s=0.5,
                   phase_duration_s=2.0, patient_view="phase", values={}, series={},
                   live=ProtocolLive(advance_blocked=blocked))


def test_the_previous_phase_reason_is_not_given_for_a_new_phase() -> None:
    pr = ProcessRunner({"session_id": 1}, [])
    pr.state = SessionState.RUNNING
    pr._dispatch(_frame("tare", "the tare phase cannot be skipped"))
    with pytest.raises(CommandRefused, match="tare phase cannot be skipped"):
        pr.command("advance")
    pr._dispatch(StateDoc(1, "running", "A1", 2.0))  # A1 started; its first live frame not here yet
    with pytest.raises(CommandRefused, match="phase A1 has just started"):
        pr.command("advance")
    pr._dispatch(_frame("A1", "phase B needs the gait detector's calibration: 1 of 6 strides seen"))
    with pytest.raises(CommandRefused, match="phase B needs the gait detector's calibration"):
        pr.command("advance")

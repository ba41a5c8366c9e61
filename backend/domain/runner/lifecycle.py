"""Session lifecycle: ``created -> running <-> paused -> completed | aborted | faulted`` (+ ``interrupted``).

``interrupted`` is never entered by a runner: it marks a session found unfinished (running or paused) when the
service starts, e.g. after a crash or ``kill -9``.
"""

from __future__ import annotations

from enum import StrEnum


class SessionState(StrEnum):
    CREATED = "created"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    ABORTED = "aborted"
    FAULTED = "faulted"
    INTERRUPTED = "interrupted"

    @property
    def ended(self) -> bool:
        return self in ENDED


ENDED = frozenset({SessionState.COMPLETED, SessionState.ABORTED, SessionState.FAULTED, SessionState.INTERRUPTED})

#: user commands and the states they are allowed in
ALLOWED: dict[str, frozenset[SessionState]] = {
    "start": frozenset({SessionState.CREATED}),
    "pause": frozenset({SessionState.RUNNING}),
    "resume": frozenset({SessionState.PAUSED}),
    "advance": frozenset({SessionState.RUNNING, SessionState.PAUSED}),
    #: a live set point (``POST /sessions/{id}/setpoint``): while the run is there to take it
    "setpoint": frozenset({SessionState.RUNNING, SessionState.PAUSED}),
    "abort": frozenset({SessionState.CREATED, SessionState.RUNNING, SessionState.PAUSED}),
}


class LifecycleError(Exception):
    """A command the current state does not allow (the API answers 409)."""

    def __init__(self, command: str, state: SessionState) -> None:
        super().__init__(f"cannot {command} a session that is {state.value}")
        self.command = command
        self.state = state


def check(command: str, state: SessionState) -> None:
    if state not in ALLOWED[command]:
        raise LifecycleError(command, state)

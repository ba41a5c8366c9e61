"""fes_cadence's "throttle" reference (issue 16, thesis 3.3.3: the clinician's live cadence reference): the
protocol declares it (0 rpm to 80 % of the overspeed ceiling, from level_rpm), the RST tracks each move of it
from the next control step, every move is a step in the results, and results stay a pure function of the
record (the reference is recorded as the controller's term)."""

from __future__ import annotations

import json
from typing import Any, Sequence

import numpy as np
import pytest

from backend.domain.devices.base import Sample
from backend.domain.protocols.base import SetpointRejected, check_setpoint
from backend.domain.protocols.fes_cadence import THROTTLE_SETPOINT, FesCadence, FesCadenceParams
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import EventDoc
from backend.domain.runner.runner import SessionRunner
from sim_devices.fes_trike.station import FesTrikeStation


class ThrottledTrike(FesTrikeStation):
    """The empty trike, with a clinician moving the throttle at given session times (queued from the loop's read,
    so each move is applied at the next tick: deterministic under SimClock)."""

    def __init__(self, seed: int, moves: Sequence[tuple[float, float]]) -> None:
        super().__init__(seed)
        self.moves = list(moves)
        self.runner: SessionRunner | None = None

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        if self.moves and t_s >= self.moves[0][0] - 1e-9 and self.runner is not None:
            _, value = self.moves.pop(0)
            self.runner.command("setpoint", 5, setpoint=THROTTLE_SETPOINT, value=value)
        return super().read(t_s, period_s)


def test_the_throttle_mode_declares_its_set_point_and_the_others_none() -> None:
    d = FesCadence()
    (sp,) = d.setpoints(FesCadenceParams(reference="throttle", level_rpm=18.0, max_cadence_rpm=60.0))
    assert (sp.name, sp.unit, sp.low, sp.high, sp.initial) == ("reference_rpm", "rpm", 0.0, 48.0, 18.0)
    assert d.setpoints(FesCadenceParams(reference="square")) == ()
    with pytest.raises(SetpointRejected, match="within 0-48 rpm"):
        check_setpoint([sp], "reference_rpm", 50.0)
    # a level above the throttle's top starts at the top
    (sp,) = d.setpoints(FesCadenceParams(reference="throttle", level_rpm=60.0, max_cadence_rpm=60.0))
    assert sp.initial == 48.0


def test_the_rst_tracks_the_clinicians_throttle_and_each_move_is_a_step() -> None:
    p = FesCadenceParams(reference="throttle", level_rpm=20.0, rest_s=2.0, track_s=40.0)
    station = ThrottledTrike(1, [(17.0, 28.0), (32.0, 22.0)])
    runner = SessionRunner(session_id=1, definition=FesCadence(), params=p, station=station, clock=SimClock(),
                           subscribers=[], live_fps=0, seed=1)
    station.runner = runner
    docs: list[Any] = []
    runner.subscribers.append(docs.append)
    runner.run_blocking()
    assert runner.state.value == "completed", runner.reason
    res = runner.results_data
    assert res is not None
    # the reference moved at the next 5 Hz control step after each command (recorded as the controller's term)
    c = runner.record_data.stream("ctrl_cadence")  # type: ignore[union-attr]
    t, r, y = c.t_s, c.column("reference_rpm"), c.column("cadence_rpm")
    assert set(np.round(r[(t >= 2.0) & (t < 17.0)], 6)) == {20.0}
    first_28 = float(t[np.argmax(r == 28.0)])
    assert 17.0 < first_28 <= 17.2 + 1e-9
    assert set(np.round(r[(t > 17.2 + 1e-9) & (t < 32.0)], 6)) == {28.0}
    # ... and the cadence followed it (within 1 rpm at the end of each hold)
    for t_end, ref in ((31.8, 28.0), (41.8, 22.0)):
        assert abs(float(y[np.argmin(np.abs(t - t_end))]) - ref) < 1.0
    # each move is a step with its rise time (designed 2 s, 10-90 %) and a segment with its reference
    steps = [(s["from_rpm"], s["to_rpm"]) for s in res["steps"]]
    assert steps == [(20.0, 28.0), (28.0, 22.0)]
    assert all(1.2 <= s["rise_time_s"] <= 2.6 for s in res["steps"]), res["steps"]
    assert [s["reference_rpm"] for s in res["segments"]] == [20.0, 28.0, 22.0]
    # recorded with the user; the patient display's target is the throttle
    ev = [d for d in docs if isinstance(d, EventDoc) and d.message.startswith("setpoint")]
    assert [(e.message, e.user_id) for e in ev] == [("setpoint reference_rpm = 28 rpm", 5),
                                                    ("setpoint reference_rpm = 22 rpm", 5)]
    assert runner._live["display"]["target"] == 22.0
    assert runner._live["setpoints"][0]["value"] == 22.0
    # results are a pure function of the record
    again = FesCadence().compute(runner.record_data).model_dump(mode="json")  # type: ignore[arg-type]
    stored = dict(res)
    stored.pop("force_governor", None)  # the runner's, not the protocol's
    assert json.dumps(again, sort_keys=True) == json.dumps(stored, sort_keys=True)

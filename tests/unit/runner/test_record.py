"""RunRecord's helpers for compute functions: the intervals a phase ran (pauses cut out) and the samples a
stream delivered in them (``RunRecord.running``, ``delivered``, ``delivered_in``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from backend.domain.runner.documents import ChannelInfo
from backend.domain.runner.record import EventRecord, RunRecord, stream_record

RATE_HZ = 10.0  # the control rate: ticks every 0.1 s


def ev(t: float, kind: str, message: str, **data: Any) -> EventRecord:
    return EventRecord(t, kind, message, dict(data))


def record(events: list[EventRecord], t: np.ndarray, end_t_s: float = 10.0, state: str = "completed") -> RunRecord:
    st = stream_record([ChannelInfo("enc", "x", "1", 50.0, 0)], t, np.arange(len(t), dtype=float), "enc")
    return RunRecord(session_id=1, protocol="p", params={}, patient={}, station="s", seed=0,
                     control_rate_hz=RATE_HZ, plan=({"name": "a"}, {"name": "b"}), state=state, reason=None,
                     end_t_s=end_t_s, streams={"enc": st}, events=tuple(events))


#: phase a 0-4 s with a pause 1.0-2.5 s (ran 2.5 s), phase b from 4 s to the end at 6 s
EVENTS = [
    ev(0.0, "phase", "phase a started", phase="a", index=0),
    ev(1.0, "command", "pause"),
    ev(2.5, "command", "resume"),
    ev(4.0, "phase", "phase a ended: duration reached", phase="a", reason="duration reached", elapsed_s=2.5),
    ev(4.0, "phase", "phase b started", phase="b", index=1),
]


def test_running_cuts_pauses_out_and_takes_the_runners_running_time() -> None:
    rec = record(EVENTS, np.arange(0.0, 6.0, 0.5), end_t_s=6.0, state="aborted")
    intervals, ran_s = rec.running("a")
    assert intervals == [(0.0, 1.0), (2.5, 4.0)]
    assert ran_s == 2.5  # the runner's count (the end event's elapsed_s), not the sum (2.5 here too)
    # a phase the session ended inside: up to the end, its length the intervals' sum; the pause before it
    # started is not part of it
    assert rec.running("b") == ([(4.0, 6.0)], 2.0)
    assert rec.running("never") == ([], 0.0)


def test_running_trusts_the_runners_count_over_the_intervals() -> None:
    events = [*EVENTS[:3], ev(4.0, "phase", "phase a ended: advanced by user", phase="a", elapsed_s=2.4)]
    intervals, ran_s = record(events, np.arange(0.0, 4.0, 0.5)).running("a")
    assert intervals == [(0.0, 1.0), (2.5, 4.0)] and ran_s == 2.4


def test_delivered_is_what_each_tick_handed_the_protocol() -> None:
    # a sample is handed over by the first tick at or after its time (a time stamp jittered 1e-7 s past a tick
    # still counts at that tick)
    t = np.array([0.05, 0.95, 1.0, 1.02, 2.45, 2.50000005, 2.51, 3.95, 4.0, 4.05])
    rec = record(EVENTS, t, end_t_s=6.0)
    mask = rec.delivered("enc", rec.running("a")[0])
    # 0.95 and 1.0 come with the tick at 1.0, which is paused (a pause takes effect at the start of its tick);
    # 2.45 with the tick at 2.5, the resumed one; 3.95 with the tick at 4.0, phase b's first
    assert mask.tolist() == [True, False, False, False, True, True, True, False, False, False]
    assert rec.delivered_in("enc", "a").tolist() == mask.tolist()
    assert rec.delivered_in("enc", "b").tolist() == [False] * 7 + [True, True, True]
    with pytest.raises(KeyError, match="no stream"):
        rec.delivered("nope", [(0.0, 1.0)])

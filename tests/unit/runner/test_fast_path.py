"""The runner's fast-simulation paths (issue 19) keep what they replace: the supervisor's range check of a stream
whose channels share one range (min/max in C instead of a loop per value) trips on the same value with the same
message, a NaN gap passes; a runner nobody watches (``live_fps`` 0) keeps nothing for live frames."""

from __future__ import annotations

import math
import random

import pytest

from backend.domain.devices.base import ActuatorSpec, ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.runner.documents import Chunk, StateDoc
from backend.domain.runner.supervisor import SafetySupervisor
from tests.unit.runner.test_runner import make

WIDE = StreamSpec("mocap", 100.0, tuple(ChannelSpec(f"m{i}_mm", "mm", -5000.0, 5000.0) for i in range(12)))
MIXED = StreamSpec("cells", 100.0, (ChannelSpec("f_lb", "lb", -5.0, 55.0), ChannelSpec("flag", "flag", 0.0, 0.0)))
INFO = StationInfo("t", "t", (WIDE, MIXED), (ActuatorSpec("u", "V", -1.0, 1.0, 0.0),))


def _reference(samples: list[Sample]) -> str | None:
    """The check as a plain loop over every value (independent of the supervisor's code): the first value outside
    its channel's range, NaN passing; None when all pass."""
    ranges = {s.name: {c.name: (c.low, c.high) for c in s.channels} for s in INFO.streams}
    for smp in samples:
        for name, v in smp.values.items():
            lo, hi = ranges[smp.stream][name]
            if math.isnan(v) or lo <= v <= hi:
                continue
            return f"{smp.stream}.{name} = {v:g} outside [{lo:g}, {hi:g}]"
    return None


@pytest.mark.parametrize("seed", range(40))
def test_uniform_range_check_trips_like_the_loop(seed: int) -> None:
    rng = random.Random(seed)
    specials = [math.nan, math.inf, -math.inf, 5000.0, -5000.0, 5000.0001, -5000.5, 0.0]
    samples = []
    for k in range(3):
        values = {c.name: rng.uniform(-4999.0, 4999.0) for c in WIDE.channels}
        for name in rng.sample(list(values), rng.randint(0, 2)):
            values[name] = rng.choice(specials)
        samples.append(Sample("mocap", 0.01 * k, values))
    sup = SafetySupervisor(INFO, 0.004)
    sup.start(0.0)
    fault = sup.observe(samples, 0.02)
    expected = _reference(samples)
    assert (fault.message if fault else None) == expected


def test_nan_gaps_pass_and_a_value_after_them_is_caught() -> None:
    sup = SafetySupervisor(INFO, 0.004)
    sup.start(0.0)
    gap = {c.name: math.nan for c in WIDE.channels}
    assert sup.observe([Sample("mocap", 0.0, gap)], 0.0) is None  # a NaN first must not hide a later value
    bad = {**gap, "m11_mm": 6000.0}
    fault = sup.observe([Sample("mocap", 0.01, bad)], 0.01)
    assert fault is not None and fault.message == "mocap.m11_mm = 6000 outside [-5000, 5000]"


def test_a_sample_in_another_order_is_checked_too() -> None:
    sup = SafetySupervisor(INFO, 0.004)
    sup.start(0.0)
    values = dict(reversed([(c.name, 0.0) for c in WIDE.channels]))
    values["m3_mm"] = -7000.0
    fault = sup.observe([Sample("mocap", 0.0, values)], 0.0)
    assert fault is not None and "m3_mm = -7000" in fault.message


def test_unknown_actuator_still_refused() -> None:
    sup = SafetySupervisor(INFO, 0.004)
    sup.start(0.0)
    assert sup.limit({"u": 0.5}, 0.004) == {"u": 0.5}
    with pytest.raises(ValueError, match="unknown actuator"):
        sup.limit({"u": 0.5, "w": 1.0}, 0.004)


def test_nobody_watching_keeps_no_live_data() -> None:
    """live_fps 0 (the CLI's fast simulation): no sample is kept for live frames (before, the live buffers were
    emptied only every 4096 ticks, each sample copied twice); every sample is still recorded."""
    r, _, _, docs = make({"hold_s": 1.0}, live_fps=0, max_duration_s=3.0)
    kept: list[int] = []

    def at_end(doc: object) -> None:  # the end's state document comes before the last flush and live frame
        if isinstance(doc, StateDoc) and doc.state == "aborted":
            kept.append(sum(len(b.live_t) for b in r._buffers.values()))

    r.subscribers.append(at_end)
    r.run_blocking()
    assert kept == [0]
    encoder = [x for d in docs if isinstance(d, Chunk) and d.stream == "encoder" for x in d.t_s]
    assert len(encoder) >= 290  # 100 Hz for 3 s, all recorded

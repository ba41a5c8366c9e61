"""The runner's fast-simulation paths (issue 19) keep what they replace: the supervisor's range check of a stream
whose channels share one range (min/max in C instead of a loop per value) trips on the same value with the same
message, a NaN gap passes; a runner nobody watches (``live_fps`` 0) keeps nothing for live frames."""

from __future__ import annotations

import math
import random

import pytest

from typing import Mapping

from backend.domain.devices.base import ActuatorSpec, ChannelSpec, PatientLimit, Sample, StationInfo, StreamSpec
from backend.domain.runner.documents import Chunk, StateDoc
from backend.domain.runner.force_governor import ForceGovernor
from backend.domain.runner.supervisor import Fault, SafetySupervisor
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


# -- issue 19, second pass: the supervisor's limit and the force governor written out, buffers packed ------------

RATED = (
    ActuatorSpec("rope_l", "kHz", -10.0, 10.0, 0.0, 200.0, patient_channels=("cells2.l_lb",), patient_limit=40.0,
                 gain_per_unit=5.4, one_sided=True),
    ActuatorSpec("rope_r", "kHz", -10.0, 10.0, 0.0, 200.0, patient_channels=("cells2.r_lb", "cells2.l_lb"),
                 patient_limit=30.0, gain_per_unit=None, one_sided=True),
    ActuatorSpec("knee", "N m", -60.0, 60.0, 0.0, None, patient_channels=("cells2.r_lb",), patient_limit=50.0,
                 gain_per_unit=1.0, one_sided=False),
    ActuatorSpec("belt", "m/s", 0.0, 1.5, 0.2, 0.5),
    ActuatorSpec("free", "V", -1.0, 1.0, 0.0),
)
CELLS = StreamSpec("cells2", 60.0, (ChannelSpec("l_lb", "lb", -100.0, 100.0), ChannelSpec("r_lb", "lb", -100.0, 100.0)))
GOVERNED = StationInfo("g", "g", (WIDE, MIXED, CELLS), RATED)


def _ref_govern(gov: ForceGovernor, scale: dict[str, float], name: str, value: float,
                period_s: float) -> tuple[float, float]:
    """The governor's rule as it was written before (min/max calls, a helper for the reading), on ``gov``'s
    rules and readings with its own scale: (command, admitted fraction)."""
    rule = gov.rules.get(name)
    if rule is None:
        return value, 1.0
    d = value - rule.safe_value
    direction = -1.0 if d < 0.0 and not rule.one_sided else 1.0
    y = None
    for key in rule.channels:
        v = gov._latest.get(key)
        if v is None:
            continue
        v = abs(v - rule.offset) if rule.one_sided else (v - rule.offset) * direction
        if y is None or v > y:
            y = v
    if y is None:
        s = 0.0
    else:
        target = max(0.0, (rule.limit - y) / rule.band) if y > rule.limit - rule.band else 1.0
        s = scale[name]
        s = target if target <= s or s < 0.0 else min(target, s + 2.0 * period_s)
        scale[name] = s
    if d == 0.0 or (rule.one_sided and d < 0.0):
        return value, 1.0
    requested = d
    if rule.cap is not None and abs(d) > rule.cap:
        d = direction * rule.cap
    d *= s
    return rule.safe_value + d, d / requested


def _ref_limit(last: dict[str, float], gov: ForceGovernor, scale: dict[str, float], commands: dict[str, float],
               period_s: float) -> tuple[dict[str, float], dict[str, float]]:
    """The supervisor's limit as it was written before (range, governor, rate, in that order): (commands,
    admitted)."""
    out, admitted = {}, {}
    for spec in GOVERNED.actuators:
        prev = last[spec.name]
        value = commands.get(spec.name, prev)
        if not math.isfinite(value):
            value = spec.safe_value
        value = min(max(value, spec.low), spec.high)
        if spec.patient_channels:
            value, admitted[spec.name] = _ref_govern(gov, scale, spec.name, value, period_s)
        if spec.max_rate_per_s is not None:
            step = spec.max_rate_per_s * period_s
            value = min(max(value, prev - step), prev + step)
        out[spec.name] = value
    last.update(out)
    return out, admitted


def _bits(d: Mapping[str, float]) -> dict[str, str]:
    return {k: float(v).hex() for k, v in d.items()}  # -0.0 and 0.0 differ here, as in the record


@pytest.mark.parametrize("seed", range(12))
def test_limit_and_governor_give_the_same_bits_as_the_plain_rules(seed: int) -> None:
    """Random commands (NaN, infinities, out of range, exact limits, zeros of both signs, omitted actuators) and
    readings (up to past the limits, gaps) through the supervisor and through the rules as they were written
    before: every command and every admitted fraction the same, bit for bit, at every tick."""
    rng = random.Random(seed)
    sup = SafetySupervisor(GOVERNED, 0.004)
    sup.start(0.0)
    sup.declare_patient_limits([PatientLimit("rope_l", 20.0, offset=rng.uniform(-2.0, 2.0))])
    gov = sup.governor
    last = {a.name: a.safe_value for a in GOVERNED.actuators}
    scale = {n: -1.0 for n in gov.governed}
    specials = [math.nan, math.inf, -math.inf, 0.0, -0.0, 10.0, -10.0, 1e9, 0.2]
    for k in range(400):
        t = 0.004 * k
        samples = [Sample("mocap", t, {c.name: 0.0 for c in WIDE.channels}), Sample("cells", t, {"f_lb": 0.0})]
        if k % 3 == 0:  # 83 Hz: the watchdog stays quiet (a fault would make every command safe)
            samples.append(Sample("cells2", t, {"l_lb": rng.uniform(-5.0, 45.0),
                                                "r_lb": rng.choice([rng.uniform(0.0, 60.0), math.nan])}))
        assert sup.observe(samples, t) is None
        commands = {a.name: (rng.choice(specials) if rng.random() < 0.2 else rng.uniform(a.low - 3.0, a.high + 3.0))
                    for a in GOVERNED.actuators if rng.random() < 0.8}
        expected, admitted = _ref_limit(last, gov, scale, commands, 0.004)
        got = sup.limit(commands, 0.004)
        assert _bits(got) == _bits(expected), k
        assert _bits({n: gov.admitted[n] for n in admitted}) == _bits(admitted), k
    assert sup.fault is None


def test_every_limit_still_applies_on_every_actuator() -> None:
    """Each check of limit, one at a time, on each actuator: range, rate, a non-finite command, the governor's
    cap, a latched fault, an unknown name."""
    sup = SafetySupervisor(GOVERNED, 0.01)
    sup.start(0.0)
    sup.observe([Sample("cells2", 0.0, {"l_lb": 0.0, "r_lb": 0.0})], 0.0)
    for spec in GOVERNED.actuators:
        for _ in range(200):  # far above the range: the range first, the rate on the way
            prev = sup._last_cmd[spec.name]
            out = sup.limit({spec.name: spec.high + 100.0}, 0.01)[spec.name]
            assert spec.low <= out <= spec.high
            if spec.max_rate_per_s is not None:
                assert abs(out - prev) <= spec.max_rate_per_s * 0.01 + 1e-12
        top = sup._last_cmd[spec.name]
        if spec.patient_channels and spec.gain_per_unit:  # the cap: limit / gain from the safe value
            assert abs(top - spec.safe_value) <= (spec.patient_limit or 0.0) / spec.gain_per_unit + 1e-12
        elif spec.max_rate_per_s is None:
            assert top == spec.high
        sup.limit({spec.name: math.nan}, 0.01)  # a NaN command goes towards the safe value
        assert abs(sup._last_cmd[spec.name] - spec.safe_value) < abs(top - spec.safe_value) or \
            top == spec.safe_value
    with pytest.raises(ValueError, match="unknown actuator"):
        sup.limit({"rope_l": 0.0, "nope": 1.0}, 0.01)
    sup.trip(Fault("protocol", "test"))
    assert sup.limit({a.name: a.high for a in GOVERNED.actuators}, 0.01) == \
        {a.name: a.safe_value for a in GOVERNED.actuators}


@pytest.mark.parametrize("stream", [s.name for s in GOVERNED.streams])
def test_a_violation_is_caught_on_every_stream_and_channel(stream: str) -> None:
    """Out of range on any channel of any stream trips the supervisor (naming it), and so does a stream falling
    silent past its watchdog."""
    spec = GOVERNED.stream(stream)
    for ch in spec.channels:
        sup = SafetySupervisor(GOVERNED, 0.004)
        sup.start(0.0)
        good = {s.name: {c.name: 0.5 * (c.low + c.high) for c in s.channels} for s in GOVERNED.streams}
        assert sup.observe([Sample(s, 0.0, v) for s, v in good.items()], 0.0) is None
        bad = {**good[stream], ch.name: ch.high + 1.0}
        fault = sup.observe([Sample(s, 0.004, bad if s == stream else v) for s, v in good.items()], 0.004)
        assert fault is not None and fault.code == "out_of_range" and f"{stream}.{ch.name} = " in fault.message
    sup = SafetySupervisor(GOVERNED, 0.004)
    sup.start(0.0)
    t = 0.0
    while sup.fault is None and t < 1.0:
        t += 0.004
        sup.observe([Sample(s.name, t, {c.name: 0.5 * (c.low + c.high) for c in s.channels})
                     for s in GOVERNED.streams if s.name != stream], t)
    assert sup.fault is not None and sup.fault.code == "watchdog" and sup.fault.stream == stream
    assert t <= spec.watchdog_periods * spec.period_s + 0.004 + 0.004 + 1e-9


def test_stream_buffer_records_what_the_plain_loop_did() -> None:
    """A sample with every channel in order, in another order, with extra names, with some channel missing, and
    a one-channel stream: the recorded row is the spec's channels in order, NaN where missing (extra names
    dropped), bit for bit."""
    from backend.domain.runner.runner import _StreamBuffer

    rng = random.Random(3)
    for spec in (WIDE, MIXED, StreamSpec("one", 10.0, (ChannelSpec("x", "u", -1.0, 1.0),))):
        buf = _StreamBuffer(spec, live=True)
        names = [c.name for c in spec.channels]
        expected: list[float] = []
        for k in range(60):
            values = {n: rng.choice([rng.uniform(-1.0, 1.0), math.nan, -0.0]) for n in names}
            kind = k % 4
            if kind == 1:
                values = dict(reversed(list(values.items())))
            elif kind == 2:
                values["extra"] = 5.0
            elif kind == 3:
                del values[rng.choice(names)]
            expected += [values.get(n, math.nan) for n in names]
            buf.add(0.01 * k, values)
        t, v = buf.take()
        assert len(t) == 60
        assert [x.hex() for x in v] == [float(x).hex() for x in expected]

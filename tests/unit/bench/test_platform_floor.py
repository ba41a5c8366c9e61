"""The platform-floor helpers of the loop-lateness benchmark: cyclictest's histogram file, miss and stall counts,
and the attribution of the runner's stalls to the platform's."""

from __future__ import annotations

import math

from bench._platform_floor import attribute_stalls, count_misses, parse_histogram

# a cyclictest --histfile with a 5 us limit, as rt-tests 2.4 writes it (two threads)
HIST = """# Histogram
000000 000000	000000
000001 000003	000001
000002 000004	000002
000003 000001	000004
000004 000000	000001
# Total: 000000010 000000010
# Min Latencies: 00001 00001
# Avg Latencies: 00002 00003
# Max Latencies: 00150 00003
# Histogram Overflows: 00002 00002
# Histogram Overflow at cycle number:
# Thread 0: 00004 00005
# Thread 1: 00001 00007
"""


def test_histogram_gives_misses_stalls_and_percentiles_per_cpu() -> None:
    res = parse_histogram(HIST, 200_000.0, 1.0, steal_ms=30.0)
    cpu0, cpu1 = res.per_cpu[0], res.per_cpu[1]
    assert (cpu0["cycles"], cpu0["missed"], cpu0["stalls"]) == (10, 2, 1)  # cycles 4 and 5: one stall
    assert (cpu1["missed"], cpu1["stalls"]) == (2, 2)  # cycles 1 and 7: two
    assert cpu0["max_ms"] == 0.15 and cpu1["max_ms"] == 0.0
    assert cpu0["p50_ms"] == 0.002  # 3 at 1 us, 4 at 2 us: the 5th of 10 is at 2 us
    assert math.isinf(cpu0["p99_ms"])  # the 99th percentile lies in the overflow
    assert res.summary()["steal_ms"] == 30.0


def test_consecutive_late_ticks_are_one_stall() -> None:
    late = [0.1, 2.5, 1.6, 0.7, 0.2, 1.2, 0.1, 1.1]
    assert count_misses(late, 1.0) == (4, 3)
    assert count_misses([], 1.0) == (0, 0)


def test_a_runner_stall_is_the_platforms_only_if_a_probe_stalled_as_long() -> None:
    period = 0.001
    t0 = 100.0
    late = [0.0] * 10 + [0.009, 0.008] + [0.0] * 10 + [0.05] + [0.0] * 5
    # the probe saw an 8.5 ms pause around tick 10 and only a 2 ms one around tick 22
    platform = [(t0 + 0.0101, t0 + 0.0186), (t0 + 0.0225, t0 + 0.0245)]
    res = attribute_stalls(late, t0, period, 0, platform)
    assert res["shared_with_platform"] == 1
    assert res["own"] == 1
    assert res["own_stalls"][0]["t_s"] == 0.022 and res["own_stalls"][0]["late_ms"] == 50.0
    # with no probe stall at all, both are the runner's
    assert attribute_stalls(late, t0, period, 0, [])["own"] == 2


def test_a_stall_no_probe_watched_is_uncovered_not_the_runners() -> None:
    """The probes' spans (StallProbe.coverage) decide: a stall after the probes stopped is not proven the runner's
    (issue 19: a probe of fixed length ended before the 8 sessions' loops did, and every later stall counted as own)."""
    period = 0.005
    t0 = 100.0
    late = [0.0] * 100 + [0.008] + [0.0] * 99 + [0.007] + [0.0] * 10  # stalls due at 100.5 s and 101.0 s
    coverage = [(99.0, 100.8), (99.0, 100.9)]  # both probes stopped before the second stall
    res = attribute_stalls(late, t0, period, 0, [], coverage=coverage)
    assert (res["own"], res["uncovered"], res["shared_with_platform"]) == (1, 1, 0)
    assert res["own_stalls"][0]["t_s"] == 0.5
    # one probe missing the stall is enough: both CPUs must have been watched
    res = attribute_stalls(late, t0, period, 0, [], coverage=[(99.0, 102.0), (99.0, 100.9)])
    assert (res["own"], res["uncovered"]) == (1, 1)
    assert attribute_stalls(late, t0, period, 0, [], coverage=[(99.0, 102.0)] * 2)["own"] == 2


def test_the_stall_probe_watches_until_it_is_stopped() -> None:
    """StallProbe runs until stalls() (its seconds are only a cap) and reports the span each CPU's probe watched."""
    import os
    import time

    from bench._platform_floor import StallProbe

    probe = StallProbe(200.0, seconds=30.0)
    time.sleep(0.4)
    asked = time.perf_counter()
    probe.stalls()
    assert len(probe.coverage) == len(os.sched_getaffinity(0)) == len(probe.fifo)
    for start, end in probe.coverage:
        assert asked <= end + 0.05  # it watched up to the moment it was asked to stop (or began later: slow start)
        assert end - start < 20.0  # ... and stopped then, not at its 30 s cap
    assert probe.stalls() is probe.stalls()  # asked again: the same answer, the probes are not read twice


# perf script -F cpu,time,event,trace, as perf 6.1 prints it; CLOCK_MONOTONIC runs 4 ms behind perf's clock here
PERF = """[000] 1000.000000: sched:sched_switch: prev_comm=a prev_pid=1 prev_prio=120 prev_state=S ==> next_comm=b
[001] 1000.001000: timer:hrtimer_expire_entry: hrtimer=0xffff function=hrtimer_wakeup now=999997000000
[000] 1000.004000: timer:hrtimer_expire_entry: hrtimer=0xffff function=tick_nohz_handler now=1000000000000
[001] 1000.005000:         sched:sched_switch: prev_comm=b prev_pid=2 prev_prio=0 prev_state=S ==> next_comm=c
[001] 1000.014000:         sched:sched_switch: prev_comm=c prev_pid=3 prev_prio=120 prev_state=R ==> next_comm=d
not an event line
[000] 1000.015000:         sched:sched_switch: prev_comm=b prev_pid=2 prev_prio=120 prev_state=S ==> next_comm=a
"""


def test_silent_spans_are_where_a_cpu_recorded_nothing_on_the_monotonic_clock() -> None:
    from bench._platform_floor import silent_spans

    spans, traced = silent_spans(PERF.splitlines(), min_gap_s=0.005)
    # CPU 0 silent from 4 to 15 ms, CPU 1 from 5 to 14 ms (perf's clock): 4 ms earlier on the hrtimers' now= clock
    assert [(round(a, 6), round(b, 6)) for a, b in spans] == [(1000.0, 1000.011), (1000.001, 1000.01)]
    assert (round(traced[0], 6), round(traced[1], 6)) == (999.996, 1000.011)
    # the probes' rule: a 9 ms stall (due at 1000.000 s) inside CPU 0's 11 ms silence is explained by it
    late = [0.0] * 5 + [0.009] + [0.0] * 3
    res = attribute_stalls(late, 999.995, 0.001, 0, spans, coverage=[traced])
    assert (res["shared_with_platform"], res["own"], res["uncovered"]) == (1, 0, 0)
    assert attribute_stalls(late, 999.995, 0.001, 0, [], coverage=[traced])["own"] == 1

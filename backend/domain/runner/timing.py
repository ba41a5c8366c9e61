"""How well a RealClock loop kept its deadlines, from the lateness of every tick."""

from __future__ import annotations

from typing import Any, Sequence


def count_misses(lateness: Sequence[float], period: float) -> tuple[int, int]:
    """(missed deadlines, stalls): ticks later than one ``period`` (same unit as ``lateness``), and runs of them.

    The runner runs every tick, catching up after a stall, so one stall makes several consecutive ticks late."""
    missed = stalls = 0
    prev_late = False
    for x in lateness:
        is_late = x > period
        missed += is_late
        stalls += is_late and not prev_late
        prev_late = is_late
    return missed, stalls


def loop_timing(lateness_s: Sequence[float], period_s: float) -> dict[str, Any]:
    """The results' ``loop_timing``: lateness percentiles, missed deadlines and stalls of a RealClock session."""
    srt = sorted(lateness_s)
    n = len(srt)
    missed, stalls = count_misses(lateness_s, period_s)
    return {
        "ticks": n,
        "period_ms": round(period_s * 1e3, 4),
        "lateness_p50_ms": round(srt[n // 2] * 1e3, 4),
        "lateness_p99_ms": round(srt[min(n - 1, int(n * 0.99))] * 1e3, 4),
        "lateness_max_ms": round(srt[-1] * 1e3, 3),
        "missed_deadlines": missed,
        "stalls": stalls,
    }

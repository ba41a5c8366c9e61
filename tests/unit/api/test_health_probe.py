"""The /health database probe answers from a recent ping (stale-while-revalidate) and still reports a failure."""

from __future__ import annotations

import asyncio
import threading

import pytest
from sqlalchemy import create_engine

from backend.api.routes import health
from tests.async_helpers import run_async


def _probe(monkeypatch: pytest.MonkeyPatch) -> tuple[health.DbProbe, list[str], threading.Event]:
    probe = health.DbProbe(create_engine("sqlite://"))
    calls: list[str] = []
    broken = threading.Event()

    def ping() -> None:
        calls.append("ping")
        if broken.is_set():
            raise RuntimeError("database gone")

    monkeypatch.setattr(probe, "_ping", ping)
    return probe, calls, broken


def test_fresh_ping_is_the_answer_and_a_failure_shows_within_the_stale_window(monkeypatch) -> None:  # noqa: ANN001
    probe, calls, broken = _probe(monkeypatch)
    clock = [1000.0]
    probe.clock = lambda: clock[0]

    async def scenario() -> list[str]:
        out = [await probe.state()]  # no ping yet: waits for the first one
        await asyncio.sleep(0)
        out.append(await probe.state())  # fresh: no new ping
        n_fresh = len(calls)
        broken.set()
        clock[0] += health.FRESH_S + 0.01  # stale but usable: answers the last state, a new ping runs
        out.append(await probe.state())
        await asyncio.sleep(0.05)  # the new ping fails in its thread
        out.append(await probe.state())  # fresh again: the failure is the answer
        clock[0] += health.STALE_S + 0.01  # too old: waits for a new ping
        out.append(await probe.state())
        out.append(str(n_fresh))
        return out

    try:
        states = run_async(scenario)
    finally:
        probe.close()
    assert states[:5] == ["ok", "ok", "ok", "unavailable", "unavailable"]
    assert states[5] == "1"  # the fresh answer started no ping

"""Start to first recorded sample of a realtime session (issue 19: <= 250 ms): a fresh session process (spawned at
Start, its imports done after) against the warm spare (``SparePool``: spawned ahead, imports done, waiting for
its session), side by side in one run.

    .venv/bin/python -m bench.bench_session_start [--repeats 5]

"first sample" is the first ``Chunk`` document the parent receives: the station has been built, the loop has run,
the recorder could write it.  "first live frame" is the first ``LiveDoc`` (what a watching browser gets).
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import backend  # noqa: F401  (first: the service's BLAS threading)
from backend.domain.runner.documents import Chunk, Document, LiveDoc
from backend.services.process_runner import SPARES, ProcessRunner


def one(session_id: int) -> tuple[float, float, bool]:
    first: dict[str, float] = {}
    got = threading.Event()

    def sub(doc: Document) -> None:
        now = time.perf_counter()
        if isinstance(doc, Chunk) and "chunk" not in first:
            first["chunk"] = now
        if isinstance(doc, LiveDoc) and "live" not in first:
            first["live"] = now
        if "chunk" in first and "live" in first:
            got.set()

    spec = {"session_id": session_id, "protocol": "device_check", "params": {"tare_s": 0.5, "duration_s": 1.0},
            "preset": "bench", "seed": 1, "patient": {}, "station": "bench", "modes": {}, "batch_s": 0.05,
            "live_fps": 30.0, "priority": 99}
    runner = ProcessRunner(spec, [sub])
    t0 = time.perf_counter()
    runner.command("start")
    got.wait(30)
    runner.wait(30)
    return (first.get("chunk", float("nan")) - t0) * 1e3, (first.get("live", float("nan")) - t0) * 1e3, \
        runner.warm_start


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    rows: dict[str, list[tuple[float, float]]] = {"fresh process": [], "warm spare": []}
    for k in range(a.repeats):
        SPARES.enabled = False  # fresh: no spare
        SPARES.shutdown()
        c, live, warm = one(2 * k + 1)
        assert not warm
        rows["fresh process"].append((c, live))
        SPARES.enabled = True
        SPARES.prewarm()
        time.sleep(3.0)  # the spare's imports done (it waits for its spec)
        c, live, warm = one(2 * k + 2)
        assert warm
        rows["warm spare"].append((c, live))
    SPARES.shutdown()
    print(f"start -> first sample / first live frame, device_check, {a.repeats} starts each (ms)")
    for name, vals in rows.items():
        cs = [v[0] for v in vals]
        ls = [v[1] for v in vals]
        print(f"  {name:<14s} first sample median {statistics.median(cs):7.1f}  max {max(cs):7.1f}   "
              f"first live frame median {statistics.median(ls):7.1f}  max {max(ls):7.1f}")


if __name__ == "__main__":
    main()

"""Load test: request bursts and many WebSockets against the real service (uvicorn in its own process,
loopback), with a realtime session running and an E-STOP pressed in the middle of every burst.

    .venv/bin/python -m bench.bench_load             # 200 parallel requests x 3 rounds, 500 WebSockets
    .venv/bin/python -m bench.bench_load --requests 400 --ws 200 --rounds 1

Targets (issue 11): no request waits more than 2 s; /health under 100 ms throughout; the E-STOP answered and
acted on (the running realtime session aborted) within 100 ms; nothing lost: every request gets a real answer
(2xx, 4xx such as 429, or 503 with Retry-After; never a 500, never a hang) and every e-stop is recorded.
Of the WebSockets, ``--ws-live`` watch the running session (30 frames/s each) and the others an idle one.
The E-STOP and the /health sampler run in a probe process, the viewers in another: what they measure is the
service, not the load generator's busy event loop.  Each round also prints the service's CPU time and how long
its threads waited for a CPU (the machine's other load), and the service's garbage collections longer than
10 ms (each holds the GIL: nothing in the service runs meanwhile)"""

from __future__ import annotations

import argparse
import asyncio
import os
import time
from typing import Any

import httpx

from bench._loadgen import (
    GC_LOG_MS, BurstResult, Probe, ServerProcess, Viewers, async_client, burst, gc_pauses, request_mix,
)
from bench._service import percentiles

OK_STATUSES = {200, 201, 204, 409, 422, 429, 503}
#: computations, not waits: their time is the sandboxed design itself (reported apart from the 2 s target)
COMPUTE = {"design_rst"}


async def _press_later(probe: Probe, delay_s: float) -> dict[str, Any]:
    await asyncio.sleep(delay_s)
    return await asyncio.to_thread(probe.ask, "estop")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def runqueue_wait_s(pid: int) -> dict[str, float]:
    """Per thread, the seconds it was ready to run but waited for a CPU (Linux schedstat): how much of a
    figure is the machine's other load rather than the service.  Per thread, so that a difference counts only
    the threads alive at both ends (a thread that ended took its total with it: the sum went negative)."""
    out: dict[str, float] = {}
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            out[task] = int(open(f"/proc/{pid}/task/{task}/schedstat").read().split()[1]) / 1e9
        except (OSError, IndexError, ValueError):
            pass
    return out


def waited_between(before: dict[str, float], after: dict[str, float]) -> float:
    """CPU wait (s) added between two :func:`runqueue_wait_s` snapshots, over the threads in both or new."""
    return sum(w - before.get(t, 0.0) for t, w in after.items())


async def run(args: argparse.Namespace) -> int:
    svc = ServerProcess(**dict(kv.split("=", 1) for kv in args.setting))
    failures: list[str] = []
    try:
        idle_sid = svc.session("device_check", {"duration_s": 5})
        sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": 600})
        svc.start(sid)
        svc.wait_live(sid)
        async with async_client(20) as warm:  # first calls start the design sandbox's workers: not measured
            await burst(warm, request_mix(svc.base, sid, svc.patient_id, 10), svc.h)
        ws_root = svc.root.replace("http://", "ws://")
        urls = [f"{ws_root}/api/v1/ws/sessions/{sid if i < args.ws_live else idle_sid}?token={svc.token}&v={i}"
                for i in range(args.ws)]
        viewers = await asyncio.to_thread(Viewers, urls)  # in a process of their own
        op = viewers.opened
        print(f"WebSockets: {op['opened']}/{args.ws} open in {op['open_s']:.2f} s ({args.ws_live} on the running "
              f"session); handshake (connect to accept) ms {_fmt(op['handshake_ms'])}")
        if op["n_failed"]:
            failures.append(f"{op['n_failed']} WebSockets failed: {op['failed'][:3]}")

        # the e-stop is pressed by another user, from a process of its own that also samples /health
        probe = await asyncio.to_thread(Probe, svc.root, svc.login("bench2"))
        health_bad: list[int] = []
        results: list[BurstResult] = []
        round_sids = [sid]
        if True:  # a fresh client (fresh connections) per round: an idle keep-alive connection that the server
            # closes just as the client reuses it would show as a lost answer that the service never saw
            for rnd in range(args.rounds):
                if rnd:
                    await asyncio.to_thread(svc.rearm_all)
                    round_sid = await asyncio.to_thread(svc.session, "device_check",
                                                        {"tare_s": 0.5, "duration_s": 600})
                    await asyncio.to_thread(svc.start, round_sid)
                    await asyncio.to_thread(svc.wait_live, round_sid)
                    round_sids.append(round_sid)
                current = round_sids[-1]
                reqs = request_mix(svc.base, current, svc.patient_id, args.requests)
                await asyncio.to_thread(probe.ask, "health")  # samples before the burst are not counted
                t0, mono0 = time.perf_counter(), time.monotonic()
                cpu0, wait0, load0 = cpu_s(svc.pid), runqueue_wait_s(svc.pid), os.getloadavg()[0]
                estop_task = asyncio.create_task(_press_later(probe, args.estop_delay))
                async with async_client(args.requests) as client:
                    res = await burst(client, reqs, svc.h)
                wall = time.perf_counter() - t0
                cpu, waited = cpu_s(svc.pid) - cpu0, waited_between(wait0, runqueue_wait_s(svc.pid))
                es = await estop_task
                results.append(res)
                lat = [a.seconds * 1000 for a in res.answers]
                hs = await asyncio.to_thread(probe.ask, "health")
                h, health_bad = hs["ms"], health_bad + hs["bad"]
                print(f"\nround {rnd + 1}: {args.requests} parallel requests in {wall:.2f} s; statuses "
                      f"{res.by_status()}; latency ms {_fmt((lat))}")
                print(f"  server CPU {cpu:.2f} s in {wall:.2f} s ({cpu / wall:.0%} of one core; "
                      f"{cpu / len(reqs) * 1000:.1f} ms per request); its threads waited {waited:.2f} s for a CPU; "
                      f"machine load average {load0:.1f}")
                busy = [a for a in res.answers if a.status == 503]
                if busy:
                    print(f"  503 answers: {len(busy)}, all with Retry-After: {all(a.retry_after for a in busy)}")
                print(f"  /health during the burst: {_fmt((h))} ms ({len(h)} samples)")
                pauses = gc_pauses(svc.server_log(), mono0, time.monotonic())
                print(f"  service GC pauses over {GC_LOG_MS:.0f} ms during the burst: {len(pauses)}"
                      + (f", longest {max(ms for _, ms in pauses):.0f} ms (generations "
                         f"{sorted({g for g, _ in pauses})})" if pauses else ""))
                body = es["body"] if isinstance(es["body"], dict) else {}
                state_after = (await asyncio.to_thread(svc.wait_state, current, {"aborted"}, 10))["state"]
                print(f"  E-STOP: HTTP {es['status']} answered in {es['answer_ms']:.1f} ms; server acted_ms "
                      f"{body.get('acted_ms')}; session {current} states in the answer "
                      f"{body.get('session_states')}; state now {state_after}")
                for kind in sorted({a.what for a in res.answers}):
                    ks = [a for a in res.answers if a.what == kind]
                    print(f"    {kind:12s} max {max(a.seconds for a in ks) * 1000:7.1f} ms  statuses "
                          f"{BurstResult(ks).by_status()}")
                waits = [a.seconds * 1000 for a in res.answers if a.what not in COMPUTE]
                bad = [a for a in res.answers if a.status not in OK_STATUSES]
                if bad:
                    failures.append(f"round {rnd + 1}: {len(bad)} answers outside {sorted(OK_STATUSES)}: "
                                    f"{[(a.what, a.status, a.error) for a in bad[:5]]}")
                if max(waits) > 2000:
                    failures.append(f"round {rnd + 1}: slowest request {max(waits):.0f} ms > 2000 ms")
                if busy and not all(a.retry_after for a in busy):
                    failures.append(f"round {rnd + 1}: a 503 without Retry-After")
                if h and max(h) > 100:
                    failures.append(f"round {rnd + 1}: /health max {max(h):.1f} ms > 100 ms")
                if es["status"] != 200 or es["answer_ms"] > 100:
                    failures.append(f"round {rnd + 1}: e-stop HTTP {es['status']} in {es['answer_ms']:.1f} ms")
                if body.get("session_states", {}).get(str(current)) != "aborted" or state_after != "aborted":
                    failures.append(f"round {rnd + 1}: session {current} not aborted by the e-stop")
                await asyncio.sleep(0.5)
        await asyncio.to_thread(probe.close)
        if health_bad:
            failures.append(f"/health answered {health_bad[:5]} ({len(health_bad)} times not 200)")
        vs = await asyncio.to_thread(viewers.stop)
        print(f"\nWebSockets: {vs['closed_cleanly']} closed cleanly; frames received by the live viewers "
              f"{sum(vs['frames'].get(u, 0) for u in urls[:args.ws_live])}")
        if vs["n_failed"] > op["n_failed"]:
            failures.append(f"WebSockets dropped during the run: {vs['failed'][:3]}")
        await asyncio.sleep(1.0)
        for s in round_sids:  # nothing lost: every press recorded as a session event
            ev = httpx.get(f"{svc.base}/sessions/{s}/events", headers=svc.h, timeout=30).json()
            if not any(e["kind"] == "estop" for e in ev):
                failures.append(f"session {s}: no estop event recorded")
        log = svc.server_log()
        if "Traceback" in log or "internal error" in log:
            failures.append("tracebacks in the server log: " + log[log.find("Traceback"):][:800])
    finally:
        svc.close()
    print("\nresult:", "PASS" if not failures else "FAIL")
    for f in failures:
        print("  -", f)
    return 0 if not failures else 1


def _fmt(xs: list[float] | dict[str, float]) -> str:
    if not isinstance(xs, dict):
        if not xs:
            return "n=0"
        xs = percentiles(xs)
    p = xs
    return f"p50 {p['p50']:.1f}, p99 {p['p99']:.1f}, max {p['max']:.1f} (n={p['n']})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--requests", type=int, default=200, help="parallel requests per burst")
    ap.add_argument("--ws", type=int, default=500, help="WebSockets open during the bursts")
    ap.add_argument("--ws-live", type=int, default=20, help="how many of them watch the running session")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--setting", action="append", default=[], metavar="NAME=VALUE",
                    help="a service setting for this run, e.g. api_max_concurrent=8 (REHABLOOP_NAME)")
    ap.add_argument("--estop-delay", type=float, default=0.05, help="seconds into each burst to press E-STOP")
    raise SystemExit(asyncio.run(run(ap.parse_args())))


if __name__ == "__main__":
    main()

"""Soak test: mixed load on the real service for a long time, watching its resident memory, open file
descriptors and threads for growth.

    .venv/bin/python -m bench.bench_soak                 # one hour
    .venv/bin/python -m bench.bench_soak --seconds 300   # five minutes

The load, all at once: reads (``--rate`` requests/s over the usual GETs), a realtime device_check session
always running (a new one, in a new process, whenever one ends), ``--viewers`` WebSocket viewers of it (in a
process of their own), and a login + logout every ``--login-every`` seconds (auth cache entries made and
invalidated).  Every ``--interval`` seconds the service process's VmRSS, open descriptors (``/proc/PID/fd``)
and threads are sampled; the slope per hour of each is fitted (Theil-Sen, robust to transient peaks) after a
warm-up (the first 20 % of the run) and printed with a verdict.  Every answer is counted: a 500 or no answer
at all is a failure.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import time

import httpx
import numpy as np
from scipy.stats import theilslopes

from bench._loadgen import ServerProcess, Viewers, async_client

#: growth this small per hour is noise (allocator, caches filling), not a leak
RSS_MB_PER_H_OK = 20.0
FDS_PER_H_OK = 5.0
THREADS_PER_H_OK = 2.0


def sample(pid: int) -> tuple[float, int, int]:
    """(VmRSS MB, open descriptors, threads) of a process."""
    rss_kb, threads = 0, 0
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
        elif line.startswith("Threads:"):
            threads = int(line.split()[1])
    return rss_kb / 1024, len(os.listdir(f"/proc/{pid}/fd")), threads


def slope_per_hour(t_s: list[float], ys: list[float]) -> float:
    """Theil-Sen slope (the median of the pairwise slopes): a few transient peaks (a burst of threads, a big
    answer being built) do not tilt it the way they tilt a least-squares line."""
    if len(t_s) < 3:
        return float("nan")
    return float(theilslopes(np.asarray(ys, dtype=float), np.asarray(t_s))[0] * 3600)


async def reads(svc: ServerProcess, sid_box: list[int], rate: float, until: float, counts: dict[str, int]) -> None:
    paths = ["/users/me", "/patients", "/sessions", "/stations", "/protocols"]
    async with async_client(50) as c:
        pending: set[asyncio.Task] = set()

        async def one(path: str) -> None:
            try:
                r = await c.get(f"{svc.base}{path}", headers=svc.h, timeout=30)
                key = str(r.status_code)
            except httpx.HTTPError as exc:
                key = f"no answer ({type(exc).__name__})"
            counts[key] = counts.get(key, 0) + 1

        while time.monotonic() < until:
            sid = sid_box[0]
            path = random.choice(paths + [f"/sessions/{sid}", f"/sessions/{sid}/events"])
            task = asyncio.create_task(one(path))
            pending.add(task)
            task.add_done_callback(pending.discard)
            await asyncio.sleep(random.expovariate(rate))
        await asyncio.gather(*pending)


async def logins(svc: ServerProcess, every_s: float, until: float, counts: dict[str, int]) -> None:
    async with async_client(2) as c:  # keep-alive below the server's (see KEEPALIVE_EXPIRY_S)
        while time.monotonic() < until:
            try:
                r = await c.post(f"{svc.base}/auth/login", json={"username": "bench2",
                                                                  "password": "bench-password-1"}, timeout=30)
                tok = r.json()["access_token"]
                h = {"Authorization": f"Bearer {tok}"}
                await c.get(f"{svc.base}/users/me", headers=h, timeout=30)
                r2 = await c.post(f"{svc.base}/auth/logout", headers=h, timeout=30)
                r3 = await c.get(f"{svc.base}/users/me", headers=h, timeout=30)
                key = "login-logout ok" if (r.status_code, r2.status_code, r3.status_code) == (200, 204, 401) \
                    else f"login-logout {r.status_code}/{r2.status_code}/{r3.status_code}"
            except (httpx.HTTPError, KeyError, ValueError) as exc:
                key = f"login-logout failed ({type(exc).__name__})"
            counts[key] = counts.get(key, 0) + 1
            await asyncio.sleep(every_s)


async def keep_session_running(svc: ServerProcess, sid_box: list[int], until: float, started: list[int]) -> None:
    while time.monotonic() < until:
        body = await asyncio.to_thread(svc.wait_state, sid_box[0], {"completed", "aborted", "faulted"}, 5)
        if body.get("state") not in (None, "running", "created") and time.monotonic() < until:
            try:
                sid = await asyncio.to_thread(svc.session, "device_check", {"tare_s": 0.5, "duration_s": 600})
                await asyncio.to_thread(svc.start, sid)
            except httpx.HTTPError:  # a 503 under load: try again at the next round
                continue
            sid_box[0] = sid
            started.append(sid)


async def run(args: argparse.Namespace) -> int:
    svc = ServerProcess()
    failures: list[str] = []
    try:
        sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": 600})
        svc.start(sid)
        svc.wait_live(sid)
        sid_box, started = [sid], [sid]
        ws_root = svc.root.replace("http://", "ws://")
        viewers = await asyncio.to_thread(
            Viewers, [f"{ws_root}/api/v1/ws/sessions/{sid}?token={svc.token}&v={i}" for i in range(args.viewers)])
        t0 = time.monotonic()
        until = t0 + args.seconds
        counts: dict[str, int] = {}
        samples: list[tuple[float, float, int, int]] = []
        load = [asyncio.create_task(reads(svc, sid_box, args.rate, until, counts)),
                asyncio.create_task(logins(svc, args.login_every, until, counts)),
                asyncio.create_task(keep_session_running(svc, sid_box, until, started))]
        print(f"soak: {args.seconds:.0f} s, {args.rate:g} reads/s, {args.viewers} viewers, a login every "
              f"{args.login_every:g} s, service pid {svc.pid}", flush=True)
        next_print = t0
        while time.monotonic() < until:
            now = time.monotonic() - t0
            rss, fds, threads = sample(svc.pid)
            samples.append((now, rss, fds, threads))
            if time.monotonic() >= next_print:
                print(f"  t={now:7.0f} s  RSS {rss:7.1f} MB  fds {fds:4d}  threads {threads:3d}  answers "
                      f"{dict(sorted(counts.items()))}", flush=True)
                next_print += max(args.interval, args.seconds / 20)
            await asyncio.sleep(args.interval)
        await asyncio.gather(*load)
        vs = await asyncio.to_thread(viewers.stop)
    finally:
        svc.close()

    warm = [s for s in samples if s[0] >= 0.2 * args.seconds]
    t = [s[0] for s in warm]
    figures = {"RSS MB": ([s[1] for s in warm], RSS_MB_PER_H_OK), "open fds": ([s[2] for s in warm], FDS_PER_H_OK),
               "threads": ([s[3] for s in warm], THREADS_PER_H_OK)}
    print(f"\nafter the warm-up ({len(warm)} samples from t={t[0]:.0f} s):" if t else "\nno samples")
    for name, (ys, ok) in figures.items():
        if not ys:
            continue
        slope = slope_per_hour(t, ys)
        verdict = "no growth" if abs(slope) <= ok else ("GROWS" if slope > 0 else "shrinks")
        print(f"  {name:9s} first {ys[0]:8.1f}  last {ys[-1]:8.1f}  min {min(ys):8.1f}  max {max(ys):8.1f}  "
              f"slope {slope:+8.2f} per hour  -> {verdict} (noise bound +-{ok:g}/h)")
        if slope > ok:
            failures.append(f"{name} grows {slope:+.2f} per hour")
    print(f"  answers: {dict(sorted(counts.items()))}; sessions run: {len(started)}; viewers closed cleanly "
          f"{vs['closed_cleanly']}/{args.viewers}")
    bad = {k: v for k, v in counts.items() if k.startswith(("5", "no answer", "login-logout f"))
           or (k.startswith("login-logout") and k != "login-logout ok")}
    bad.pop("503", None)  # overload answers with Retry-After are allowed (there should be none at this rate)
    if bad:
        failures.append(f"bad answers: {bad}")
    print("\nresult:", "PASS" if not failures else "FAIL")
    for f in failures:
        print("  -", f)
    return 0 if not failures else 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=3600)
    ap.add_argument("--interval", type=float, default=5.0, help="seconds between samples")
    ap.add_argument("--rate", type=float, default=20.0, help="read requests per second")
    ap.add_argument("--viewers", type=int, default=20)
    ap.add_argument("--login-every", type=float, default=5.0)
    raise SystemExit(asyncio.run(run(ap.parse_args())))


if __name__ == "__main__":
    main()

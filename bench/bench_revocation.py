"""How long an ended credential keeps its live sockets open (issue 11: frames were still flowing 140 s after a
logout).  N clients watch a running realtime session; then, in turn: the user logs out (sockets by login token and
by ticket), and a display link expires in the database (found by the hub's 2 s re-check).  Prints, per case, the
time from the action to each socket's close (4401) and the frames a socket still got after the action.

    .venv/bin/python -m bench.bench_revocation --clients 10
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from datetime import datetime, timedelta, timezone

import httpx
import websockets
from sqlalchemy import update

from bench._service import PASSWORD, Service, percentiles
from backend.storage.models import DisplayToken


async def watch(url: str, ready: asyncio.Event, marks: dict[str, float], out: list[tuple[float, int, int]]) -> None:
    async with websockets.connect(url, max_size=2**22) as ws:
        ready.set()
        late = 0
        try:
            while True:
                msg = await ws.recv()
                if json.loads(msg).get("type") != "frame":
                    continue
                if "t" in marks:
                    late += 1
                else:
                    marks["frames"] = marks.get("frames", 0) + 1
        except websockets.ConnectionClosed as exc:
            code = exc.rcvd.code if exc.rcvd else 0
            out.append((time.perf_counter() - marks["t"], code, late))


async def case(name: str, urls: list[str], action, marks: dict[str, float]) -> None:  # noqa: ANN001
    out: list[tuple[float, int, int]] = []
    readies = [asyncio.Event() for _ in urls]
    tasks = [asyncio.create_task(watch(u, r, marks, out)) for u, r in zip(urls, readies)]
    await asyncio.gather(*(r.wait() for r in readies))
    deadline = time.monotonic() + 20  # until frames flow (a session process takes ~1 s to spawn)
    while marks.get("frames", 0) < 5 * len(urls) and time.monotonic() < deadline:
        await asyncio.sleep(0.1)
    marks["t"] = time.perf_counter()
    await asyncio.to_thread(action)
    await asyncio.wait_for(asyncio.gather(*tasks), 30)
    ms = [t * 1000 for t, _, _ in out]
    p = percentiles(ms, (50,))
    print(f"{name}: {len(out)} sockets closed with {sorted({c for _, c, _ in out})}; action -> close "
          f"p50 {p['p50']:.0f} ms, max {p['max']:.0f} ms; frames after the action: at most "
          f"{max(n for _, _, n in out)} per socket ({marks.pop('frames', 0)} frames before it)")
    marks.pop("t", None)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=10)
    args = ap.parse_args()
    svc = Service()
    try:
        sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": 120})
        svc.start(sid)
        ws = f"ws://127.0.0.1:{svc.port}/api/v1/ws/sessions/{sid}"
        marks: dict[str, float] = {}

        tickets = [httpx.post(f"{svc.base}/ws-ticket", headers=svc.h).json()["ticket"] for _ in range(args.clients)]
        urls = [f"{ws}?token={svc.token}"] * args.clients + [f"{ws}?ticket={t}" for t in tickets]
        logout = lambda: httpx.post(f"{svc.base}/auth/logout", headers=svc.h).raise_for_status()  # noqa: E731
        asyncio.run(case(f"logout ({args.clients} by token, {args.clients} by ticket)", urls, logout, marks))

        r = httpx.post(f"{svc.base}/auth/login", json={"username": "bench", "password": PASSWORD})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        tok = httpx.post(f"{svc.base}/sessions/{sid}/display-token", headers=h).json()["token"]

        def expire() -> None:
            with svc.app.state.session_factory() as db:
                db.execute(update(DisplayToken).values(expires_at=datetime.now(timezone.utc) - timedelta(seconds=1)))
                db.commit()

        asyncio.run(case(f"display link expired in the database ({args.clients} displays)",
                         [f"{ws}?token={tok}"] * args.clients, expire, marks))
        httpx.post(f"{svc.base}/sessions/{sid}/abort", headers=h)
    finally:
        svc.close()


if __name__ == "__main__":
    main()

"""WebSocket sensor-to-socket latency: N clients watch a realtime device_check; for every frame a client receives,
latency = receive wall time - wall time of the newest sample in the frame.  Then the same with one client, in the
same run, and each hop apart.

    .venv/bin/python -m bench.bench_ws_latency --clients 20 --seconds 20

The clients run in their own process (they were in the service's process before, sharing its GIL: each client's
``json.loads`` of a frame delayed the service's event loop and the next client's receive time).  A client takes
its receive time as soon as ``recv`` returns and decodes the frame after the run.

Hops, from the stamps the frame carries and the ones this bench takes in the service (wall clock, one machine):

* ``session``: frame built in the session process (``wall_time_s``) - newest sample's time (its tick's instant);
* ``pipe``: the web process has it (``LiveHub.publish``: pickled in the session process, sent over the pipe,
  unpickled, handed over by the session manager) - built;
* ``hub``: the event loop's fan-out ran (``call_soon_threadsafe``) - publish; then ``sent``: the last viewer's
  handler took the encoded text (one encoding for all) - fan-out;
* ``socket``: the client's receive - the last handler's send (the kernel, the client's event loop).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import threading
import time
from typing import Any

from bench._service import Service, percentiles


async def _client(url: str, until: float, got: list[tuple[float, str | bytes]]) -> None:
    import websockets

    async with websockets.connect(url, max_size=2**22) as ws:
        while time.time() < until:
            try:
                msg = await asyncio.wait_for(ws.recv(), 1.0)
            except asyncio.TimeoutError:
                continue
            got.append((time.time(), msg))


def _clients_main(url: str, n: int, seconds: float, out: Any) -> None:
    """The clients' process: ``n`` sockets for ``seconds``; sends back (receive time, sample time, frame built)."""
    got: list[list[tuple[float, str | bytes]]] = [[] for _ in range(n)]

    async def all_() -> None:
        until = time.time() + seconds
        await asyncio.gather(*(_client(url, until, g) for g in got))

    asyncio.run(all_())
    rows = []
    for g in got:
        for now, msg in g:
            frame = json.loads(msg)
            if frame.get("type") == "frame" and frame.get("sample_wall_time_s") and frame["state"] == "running":
                rows.append((now, frame["sample_wall_time_s"], frame["wall_time_s"]))
    out.send(rows)
    out.close()


class _Stamps:
    """Wall-clock stamps per frame in the service (keyed by the frame's ``wall_time_s``): publish, fan-out, and
    the last handler's take of the encoded text."""

    def __init__(self, hub: Any) -> None:
        self.publish: dict[float, float] = {}
        self.fanout: dict[float, float] = {}
        self.sent: dict[float, float] = {}
        stamps = self
        latest = hub.latest

        class _Latest(dict):  # LiveHub.publish stores each frame here first: the web process has it
            def __setitem__(self, key: int, frame: dict[str, Any]) -> None:
                stamps.publish.setdefault(frame.get("wall_time_s"), time.time())
                super().__setitem__(key, frame)

        hub.latest = _Latest(latest)
        fanout = hub._fanout

        def _fanout(session_id: int, frame: dict[str, Any]) -> None:
            stamps.fanout.setdefault(frame.get("wall_time_s"), time.time())
            fanout(session_id, frame)

        hub._fanout = _fanout
        text = hub.encoded.text

        def _text(message: dict[str, Any], *a: Any, **kw: Any) -> str:
            out = text(message, *a, **kw)
            stamps.sent[message.get("wall_time_s")] = time.time()  # the last viewer's handler wins
            return out

        hub.encoded.text = _text


def one(svc: Service, clients: int, seconds: float, in_process: bool = False) -> dict[str, Any]:
    sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": seconds + 5})
    stamps = _Stamps(svc.app.state.live_hub)
    svc.start(sid)
    time.sleep(1.5)
    url = f"ws://127.0.0.1:{svc.port}/api/v1/ws/sessions/{sid}?token={svc.token}"
    ctx = mp.get_context("spawn")
    rx, tx = ctx.Pipe(duplex=False)
    if in_process:  # as this bench did before: the clients share the service's process (and its GIL)
        th = threading.Thread(target=_clients_main, args=(url, clients, seconds, tx), daemon=True)
        th.start()
        rows = rx.recv()
        th.join(10)
    else:
        proc = ctx.Process(target=_clients_main, args=(url, clients, seconds, tx), daemon=True)
        proc.start()
        tx.close()
        rows = rx.recv()
        proc.join(10)
    runner = svc.app.state.manager.runners[sid]
    _abort(svc, sid)
    runner.wait(30)
    ms = 1e3
    total = [(now - sample) * ms for now, sample, _ in rows]
    hops: dict[str, list[float]] = {"session": [], "pipe": [], "hub": [], "sent": [], "socket": []}
    for now, sample, built in rows:
        pub, fan, sent = stamps.publish.get(built), stamps.fanout.get(built), stamps.sent.get(built)
        if pub is None or fan is None or sent is None:
            continue
        hops["session"].append((built - sample) * ms)
        hops["pipe"].append((pub - built) * ms)
        hops["hub"].append((fan - pub) * ms)
        hops["sent"].append((sent - fan) * ms)
        hops["socket"].append((now - sent) * ms)
    late = [x * ms for x in runner.lateness_s[200:]]
    return {"clients": clients, "total": percentiles(total), "hops": {k: percentiles(v) for k, v in hops.items() if v},
            "frames_per_client_s": len(rows) / clients / seconds,
            "loop_lateness": percentiles(late) if late else None}


def _fmt(st: dict[str, float]) -> str:
    return f"p50 {st['p50']:.2f} / p99 {st['p99']:.2f} / max {st['max']:.1f} ms"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20)
    args = ap.parse_args()
    svc = Service()
    try:
        print(f"load average at the start: {os.getloadavg()[0]:.1f}", flush=True)
        for n, inproc in ((args.clients, False), (args.clients, True), (1, False)):
            r = one(svc, n, args.seconds, inproc)
            where = "in the service's process" if inproc else "own process"
            print(f"sensor-to-socket latency, {n} clients ({where}), {args.seconds:g} s: {_fmt(r['total'])} over "
                  f"{r['total']['n']} frames ({r['frames_per_client_s']:.1f} frames/s per client); "
                  f"load average {os.getloadavg()[0]:.1f}", flush=True)
            for hop, st in r["hops"].items():
                print(f"  {hop:8s} {_fmt(st)}")
            if r["loop_lateness"]:
                print(f"  (the session's own loop lateness meanwhile: {_fmt(r['loop_lateness'])})")
    finally:
        svc.close()
    print("hops: session = frame built - newest sample; pipe = web process has it - built; hub = event-loop fan-out"
          " - publish; sent = last viewer's handler - fan-out; socket = client's receive - that send")


def _abort(svc: Service, sid: int) -> None:
    import httpx

    httpx.post(f"{svc.base}/sessions/{sid}/abort", headers=svc.h)


if __name__ == "__main__":
    main()

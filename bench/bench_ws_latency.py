"""WebSocket sensor-to-socket latency: N clients watch a realtime device_check; for every frame a client receives,
latency = receive wall time - wall time of the newest sample in the frame.  In one run: N clients on the current
live path, N clients on the old one (frames pickled to the web process and encoded there, each sent by its
viewer's handler task, on a server that compresses: ``--no-old`` skips it), N clients on a second server that
compresses every frame for every viewer (permessage-deflate: browsers and the websockets client offer it, uvicorn
accepts it by default, and the service did so before issue 19; ``rehabloop serve`` now declines it), one client on
the current path; each hop apart, the web process's CPU per frame (all its threads, and its event-loop
thread alone: CPU time, which the load from other work disturbs less than wall time), and the platform floor of an
ordinary process (below).

    .venv/bin/python -m bench.bench_ws_latency --clients 20 --seconds 20

Platform floor: during each run a bare asyncio loop in another ordinary process (the web process runs at ordinary
priority) sleeps to the next 1/30 s and records how late it woke (issue 19: "where the platform itself prevents
it, the platform floor is measured in the same run").  Whatever lateness it shows, the web process can have too
before it even starts on a frame.

The clients run in their own process (they were in the service's process before, sharing its GIL: each client's
``json.loads`` of a frame delayed the service's event loop and the next client's receive time).  A client takes
its receive time as soon as ``recv`` returns and decodes the frame after the run.

Hops, from the stamps the frame carries and the ones this bench takes in the service (wall clock, one machine):

* ``session``: frame built in the session process (``wall_time_s``) - newest sample's time; of it ``tick wait``:
  the tick that read the sample - the sample's instant (session time: a 200 Hz loop reads a sample up to 5 ms
  after it was taken), and ``to built``: built - that tick's instant (the loop's lateness, the tick's work);
* ``pipe``: the web process has it (``LiveHub.publish``: pickled in the session process, sent over the pipe,
  unpickled, handed over by the session manager) - built;
* ``hub``: the event loop's fan-out ran (``call_soon_threadsafe``) - publish; then ``sent``: the last viewer's
  text was taken for its send (by the fan-out itself, or by that viewer's handler) - fan-out;
* ``socket``: the client's receive - the last viewer's send (the kernel, the client's event loop).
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


async def _client(url: str, until: float, got: list[tuple[float, str | bytes]], deflate: bool) -> None:
    import websockets

    # deflate: the client offers permessage-deflate, as browsers and the websockets client do by default
    async with websockets.connect(url, max_size=2**22, compression="deflate" if deflate else None) as ws:
        while time.time() < until:
            try:
                msg = await asyncio.wait_for(ws.recv(), 1.0)
            except asyncio.TimeoutError:
                continue
            got.append((time.time(), msg))


def _clients_main(url: str, n: int, seconds: float, out: Any, deflate: bool = True) -> None:
    """The clients' process: ``n`` sockets for ``seconds``; sends back (receive time, sample time, frame built)."""
    got: list[list[tuple[float, str | bytes]]] = [[] for _ in range(n)]

    async def all_() -> None:
        until = time.time() + seconds
        await asyncio.gather(*(_client(url, until, g, deflate) for g in got))

    asyncio.run(all_())
    rows = []
    for g in got:
        for now, msg in g:
            frame = json.loads(msg)
            if frame.get("type") == "frame" and frame.get("sample_wall_time_s") and frame["state"] == "running":
                rows.append((now, frame["sample_wall_time_s"], frame["wall_time_s"],
                             frame["t_s"] - frame["sample_t_s"]))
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

        self.fanout_ms: dict[float, float] = {}  # the fan-out callback's duration per frame (keyed as above)

        def _fanout(session_id: int, frame: dict[str, Any]) -> None:
            stamps.fanout.setdefault(frame.get("wall_time_s"), time.time())
            t0 = time.perf_counter()
            fanout(session_id, frame)
            if frame.get("type") == "frame":
                stamps.fanout_ms.setdefault(frame.get("wall_time_s"), (time.perf_counter() - t0) * 1e3)

        hub._fanout = _fanout
        self.direct = 0
        send_direct = hub._send_direct

        def _send_direct(q: Any, text: str) -> None:
            self.direct += 1
            send_direct(q, text)

        hub._send_direct = _send_direct
        text = hub.encoded.text

        def _text(message: dict[str, Any], *a: Any, **kw: Any) -> str:
            out = text(message, *a, **kw)
            stamps.sent[message.get("wall_time_s")] = time.time()  # the last viewer's handler wins
            return out

        hub.encoded.text = _text


def _floor_main(seconds: float, fps: float, out: Any) -> None:
    """The platform floor: a bare asyncio loop in an ordinary process, waking at the frame rate; its lateness (ms)."""
    late: list[float] = []

    async def run() -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / fps
        t0 = loop.time()
        k = 1
        while loop.time() - t0 < seconds:
            due = t0 + k * period
            await asyncio.sleep(max(0.0, due - loop.time()))
            late.append((loop.time() - due) * 1e3)
            k += 1

    asyncio.run(run())
    out.send(late)
    out.close()


def one(svc: Service, clients: int, seconds: float, in_process: bool = False, old: bool = False,
        deflate: bool = True, rate_hz: float = 200.0) -> dict[str, Any]:
    hub, manager = svc.app.state.live_hub, svc.app.state.manager
    hub.direct = manager.live_encoded = not old
    sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": seconds + 60,  # aborted at the end
                                       "control_rate_hz": rate_hz})
    stamps = _Stamps(hub)
    svc.start(sid)
    deadline = time.monotonic() + 60  # a session process spawned under load takes seconds to its first frame
    while sid not in hub.latest and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # the tare phase is over
    url = f"ws://127.0.0.1:{svc.port}/api/v1/ws/sessions/{sid}?token={svc.token}"
    ctx = mp.get_context("spawn")
    frx, ftx = ctx.Pipe(duplex=False)
    floor = ctx.Process(target=_floor_main, args=(seconds, 30.0, ftx), daemon=True)
    floor.start()
    ftx.close()
    rx, tx = ctx.Pipe(duplex=False)
    loop_clock = time.pthread_getcpuclockid(svc.thread.ident)  # the service's event-loop thread (uvicorn's)
    cpu0, loop_cpu0, published0 = time.process_time(), time.clock_gettime(loop_clock), len(stamps.publish)
    if in_process:  # as this bench did before: the clients share the service's process (and its GIL)
        th = threading.Thread(target=_clients_main, args=(url, clients, seconds, tx, deflate), daemon=True)
        th.start()
        rows = rx.recv()
        th.join(10)
    else:
        proc = ctx.Process(target=_clients_main, args=(url, clients, seconds, tx, deflate), daemon=True)
        proc.start()
        tx.close()
        rows = rx.recv()
        proc.join(10)
    cpu = time.process_time() - cpu0
    loop_cpu = time.clock_gettime(loop_clock) - loop_cpu0
    published = len(stamps.publish) - published0
    floor_late = frx.recv()
    floor.join(10)
    runner = manager.runners[sid]
    _abort(svc, sid)
    runner.wait(30)
    ms = 1e3
    total = [(now - sample) * ms for now, sample, _, _ in rows]
    hops: dict[str, list[float]] = {"session": [], "tick wait": [], "to built": [], "pipe": [], "hub": [],
                                    "sent": [], "socket": []}
    for now, sample, built, wait_s in rows:
        pub, fan, sent = stamps.publish.get(built), stamps.fanout.get(built), stamps.sent.get(built)
        if pub is None or fan is None or sent is None:
            continue
        hops["session"].append((built - sample) * ms)
        hops["tick wait"].append(wait_s * ms)
        hops["to built"].append((built - sample - wait_s) * ms)
        hops["pipe"].append((pub - built) * ms)
        hops["hub"].append((fan - pub) * ms)
        hops["sent"].append((sent - fan) * ms)
        hops["socket"].append((now - sent) * ms)
    late = [x * ms for x in runner.lateness_s[200:]]
    # the frames the clients received (not those before they connected or after they left)
    fanout_ms = [stamps.fanout_ms[b] for b in {built for _, _, built, _ in rows} if b in stamps.fanout_ms]
    # from the tick that read the newest sample to the client: the part of the latency the loop's rate does not set
    after_tick = [(now - sample) * ms - wait_s * ms for now, sample, _, wait_s in rows]
    return {"clients": clients, "total": percentiles(total) if total else None, "after_tick": percentiles(after_tick)
            if after_tick else None, "hops": {k: percentiles(v) for k, v in hops.items() if v},
            "frames_per_client_s": len(rows) / clients / seconds,
            "cpu_per_frame_ms": cpu / max(published, 1) * ms, "published": published,
            "loop_cpu_per_frame_ms": loop_cpu / max(published, 1) * ms,
            "direct_share": stamps.direct / max(len(rows), 1),
            "fanout_ms": percentiles(fanout_ms) if fanout_ms else None,
            "floor": percentiles(floor_late) if floor_late else None,
            "loop_lateness": percentiles(late) if late else None}


def _fmt(st: dict[str, float]) -> str:
    return f"p50 {st['p50']:.2f} / p99 {st['p99']:.2f} / max {st['max']:.1f} ms"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20)
    ap.add_argument("--no-old", action="store_true", help="skip the run on the old live path")
    ap.add_argument("--rate", type=float, default=200.0, help="device_check's control rate (Hz): the loop reads a "
                    "sample up to one period after it was taken")
    ap.add_argument("--in-process", action="store_true",
                    help="also a run with the clients in the service's process (as this bench did once)")
    args = ap.parse_args()
    svc = Service()  # as `rehabloop serve` runs: permessage-deflate declined (backend.cli.uvicorn_options)
    compressing = Service(ws_per_message_deflate=True)  # uvicorn's default, the service's before issue 19's change
    # (clients, in the service's process, old path, server); the clients offer permessage-deflate, as browsers do
    runs = [(args.clients, False, False, svc)]
    if not args.no_old:
        runs.append((args.clients, False, True, compressing))
    runs.append((args.clients, False, False, compressing))
    if args.in_process:
        runs.append((args.clients, True, False, svc))
    runs.append((1, False, False, svc))
    results = {}
    try:
        print(f"load average at the start: {os.getloadavg()[0]:.1f}; device_check at {args.rate:g} Hz", flush=True)
        for n, inproc, old, server in runs:
            comp = server is compressing
            r = one(server, n, args.seconds, inproc, old, rate_hz=args.rate)
            results[(n, inproc, old, comp)] = r
            where = "in the service's process" if inproc else "own process"
            path = "OLD path (pickled documents, encoded in the web process, per-viewer handler sends)" if old \
                else "current path"
            path += (", server compressing every frame per viewer (permessage-deflate, as before)" if comp
                     else ", permessage-deflate declined (as the service runs)")
            if r["total"] is None:
                print(f"{n} clients, {path}: no frame received", flush=True)
                continue
            print(f"sensor-to-socket latency, {n} clients ({where}), {path}, {args.seconds:g} s: {_fmt(r['total'])} "
                  f"over {r['total']['n']} frames ({r['frames_per_client_s']:.1f} frames/s per client); "
                  f"load average {os.getloadavg()[0]:.1f}", flush=True)
            print(f"  after the tick that read the sample: {_fmt(r['after_tick'])}")
            for hop, st in r["hops"].items():
                print(f"  {hop:9s} {_fmt(st)}")
            print(f"  web process CPU per published frame: {r['cpu_per_frame_ms']:.3f} ms, of it its event-loop thread "
                  f"{r['loop_cpu_per_frame_ms']:.3f} ms ({r['published']} frames; the rest: pipe reader, recorder); "
                  f"frames sent by the fan-out itself: {100 * r['direct_share']:.0f} %")
            if r["fanout_ms"]:
                print(f"  the fan-out callback per frame (with the direct sends in it): {_fmt(r['fanout_ms'])}")
            if r["floor"]:
                print(f"  platform floor, a bare asyncio loop in an ordinary process waking at 30 Hz, its lateness: "
                      f"{_fmt(r['floor'])}")
            if r["loop_lateness"]:
                print(f"  (the session's own loop lateness meanwhile: {_fmt(r['loop_lateness'])})")
    finally:
        svc.close()
        compressing.close()
    new, old_r = results.get((args.clients, False, False, False)), results.get((args.clients, False, True, True))
    if new and old_r and new["total"] and old_r["total"]:
        print(f"old / current, {args.clients} clients: p50 {old_r['total']['p50'] / new['total']['p50']:.2f}x, "
              f"p99 {old_r['total']['p99'] / new['total']['p99']:.2f}x; the 'sent' hop p50 "
              f"{old_r['hops']['sent']['p50'] / max(new['hops']['sent']['p50'], 1e-6):.2f}x; web process CPU per "
              f"frame {old_r['cpu_per_frame_ms'] / new['cpu_per_frame_ms']:.2f}x, of its event loop "
              f"{old_r['loop_cpu_per_frame_ms'] / new['loop_cpu_per_frame_ms']:.2f}x")
    comp_r = results.get((args.clients, False, False, True))
    if new and comp_r and comp_r["total"] and new["total"]:
        print(f"compressing / not (permessage-deflate), {args.clients} clients, current path: p99 "
              f"{comp_r['total']['p99'] / new['total']['p99']:.2f}x, event-loop CPU per frame "
              f"{comp_r['loop_cpu_per_frame_ms'] / new['loop_cpu_per_frame_ms']:.2f}x, the 'sent' hop p50 "
              f"{comp_r['hops']['sent']['p50'] / max(new['hops']['sent']['p50'], 1e-6):.2f}x")
    print("hops: session = frame built - newest sample (= tick wait + to built); pipe = web process has it - built;"
          " hub = event-loop fan-out - publish; sent = last viewer's text taken for its send - fan-out; socket ="
          " client's receive - that send")


def _abort(svc: Service, sid: int) -> None:
    import httpx

    httpx.post(f"{svc.base}/sessions/{sid}/abort", headers=svc.h)


if __name__ == "__main__":
    main()

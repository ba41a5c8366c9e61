"""WebSocket sensor-to-socket latency: 20 clients watch a realtime device_check; for every frame a client receives,
latency = receive wall time - wall time of the newest sample in the frame.

    .venv/bin/python -m bench.bench_ws_latency --clients 20 --seconds 20
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time

import websockets

from bench._service import Service, percentiles


async def client(url: str, until: float, lat: list[float]) -> None:
    async with websockets.connect(url, max_size=2**22) as ws:
        while time.time() < until:
            try:
                msg = await asyncio.wait_for(ws.recv(), 1.0)
            except asyncio.TimeoutError:
                continue
            now = time.time()
            frame = json.loads(msg)
            if frame.get("type") == "frame" and frame.get("sample_wall_time_s") and frame["state"] == "running":
                lat.append((now - frame["sample_wall_time_s"]) * 1000)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20)
    args = ap.parse_args()
    svc = Service()
    try:
        sid = svc.session("device_check", {"tare_s": 0.5, "duration_s": args.seconds + 5})
        svc.start(sid)
        time.sleep(1.5)
        url = f"ws://127.0.0.1:{svc.port}/api/v1/ws/sessions/{sid}?token={svc.token}"
        lat: list[float] = []

        async def all_() -> None:
            until = time.time() + args.seconds
            await asyncio.gather(*(client(url, until, lat) for _ in range(args.clients)))

        asyncio.run(all_())
        st = percentiles(lat)
        print(f"sensor-to-socket latency, {args.clients} clients, {args.seconds:g} s: p50 {st['p50']:.1f} ms, "
              f"p99 {st['p99']:.1f} ms, max {st['max']:.1f} ms over {st['n']} frames "
              f"({st['n'] / args.clients / args.seconds:.1f} frames/s per client)")
        httpx_abort(svc, sid)
    finally:
        svc.close()


def httpx_abort(svc: Service, sid: int) -> None:
    import httpx

    httpx.post(f"{svc.base}/sessions/{sid}/abort", headers=svc.h)


if __name__ == "__main__":
    main()

"""The live WebSocket: authentication, frames with series and phase, bounded per-client queues."""

from __future__ import annotations

import asyncio
import json
import time

import pytest
from starlette.websockets import WebSocketDisconnect

from backend.api.live import ClientQueue, LiveHub
from tests.api.test_sessions import create


def test_ws_requires_auth(client, login, patient_id) -> None:  # noqa: ANN001
    s = create(client, login("clinician"), patient_id)
    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}") as ws:
            ws.receive_json()
    assert exc.value.code == 4401
    with pytest.raises(WebSocketDisconnect):
        with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token=forged") as ws:
            ws.receive_json()


def test_ws_streams_frames_of_a_realtime_session(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    token = h["Authorization"].split()[1]
    s = create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 2})
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={token}") as ws:
        client.post(f"/api/v1/sessions/{s['id']}/start", headers=h)
        frames = []
        while True:
            msg = ws.receive_json()
            if msg["type"] != "frame":
                continue
            frames.append(msg)
            if msg["state"] == "completed":
                break
    assert len(frames) >= 30  # ~2.5 s at <= 30 frames/s
    regular = frames[:-1]  # the final frame is sent at the end whatever the pacing
    gaps = [b["wall_time_s"] - a["wall_time_s"] for a, b in zip(regular, regular[1:])]
    assert min(gaps) > 0.02  # coalesced: never faster than ~30/s (1/30 s minus scheduling slack)
    phases = [f["phase"] for f in frames]
    assert "tare" in phases and "stream" in phases
    points = sum(len(f["series"].get("load_cells.left_force_lb", [[], []])[0]) for f in frames)
    assert 100 <= points <= 160  # ~2.5 s of the 60 Hz load cell, none duplicated
    newest = frames[-2]
    assert newest["sample_wall_time_s"] is not None
    assert newest["values"]["load_cells.left_force_lb"] is not None


def run_async(coro_fn):  # noqa: ANN001, ANN201
    """asyncio.run in a thread of its own: Playwright's sync API (browser tests in the same pytest process) leaves
    an event loop running in the main thread, where asyncio.run refuses to start."""
    import concurrent.futures

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(lambda: asyncio.run(coro_fn())).result()


def test_client_queue_keeps_only_newest() -> None:
    async def main() -> list[int]:
        q = ClientQueue(maxlen=2)
        for i in range(10):
            q.put({"i": i})
        return [(await q.get())["i"], (await q.get())["i"]]

    assert run_async(main) == [8, 9]


def test_hub_publish_from_another_thread_never_blocks() -> None:
    import threading
    import time

    async def main() -> tuple[int, float]:
        hub = LiveHub()
        hub.bind(asyncio.get_running_loop())
        slow = hub.subscribe(1)  # never read: a stalled viewer
        fast = hub.subscribe(1)
        got = []

        def producer() -> None:
            for i in range(1000):
                hub.publish(1, {"i": i})

        t0 = time.perf_counter()
        th = threading.Thread(target=producer)
        th.start()
        th.join()
        elapsed = time.perf_counter() - t0
        await asyncio.sleep(0.05)
        while fast.frames:
            got.append((await fast.get())["i"])
        assert len(slow.frames) == 2 and slow.dropped == 998
        return got[-1], elapsed

    last, elapsed = run_async(main)
    assert last == 999 and elapsed < 1.0


def _first_messages(ws, n: int) -> list[dict]:  # noqa: ANN001
    """The first ``n`` messages that are not heartbeats."""
    out: list[dict] = []
    while len(out) < n:
        msg = ws.receive_json()
        if msg["type"] != "heartbeat":
            out.append(msg)
    return out


def test_ws_sends_the_channel_descriptors_first(client, login, patient_id) -> None:  # noqa: ANN001
    """Issue 12: the units, sides and roles the producers declare reach every viewer before its first frame:
    a viewer connected before the start, and one that joins while the session runs."""
    h = login("clinician")
    token = h["Authorization"].split()[1]
    s = create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 2})
    url = f"/api/v1/ws/sessions/{s['id']}?token={token}"
    with client.websocket_connect(url) as early:
        client.post(f"/api/v1/sessions/{s['id']}/start", headers=h)
        first, second = _first_messages(early, 2)
        with client.websocket_connect(url) as late:  # joins a running session
            late_first, late_second = _first_messages(late, 2)
    for msg, then in ((first, second), (late_first, late_second)):
        assert msg["type"] == "channels" and msg["session_id"] == s["id"]
        assert then["type"] == "frame"
        by_key = {c["key"]: c for c in msg["channels"]}
        assert set(then["values"]) <= set(by_key)  # every value of a frame is described
    left = by_key["load_cells.left_force_lb"]
    assert left == {"key": "load_cells.left_force_lb", "stream": "load_cells", "name": "left_force_lb",
                    "unit": "lb", "side": "left", "role": "force", "part": "rope", "axis": None, "rate_hz": 60.0}
    assert by_key["mocap.RHEE_z_mm"]["role"] == "marker" and by_key["mocap.RHEE_z_mm"]["axis"] == "z"
    assert by_key["mocap.RHEE_z_mm"]["side"] == "right" and by_key["mocap.RHEE_z_mm"]["part"] == "RHEE"
    assert by_key["tared.right_force_lb_tared"]["role"] == "tared_force"


def test_client_queue_delivers_the_descriptors_first_and_never_drops_them() -> None:
    async def main() -> list[str]:
        q = ClientQueue(maxlen=2)
        q.put({"type": "frame", "i": 0})
        q.put_channels({"type": "channels", "channels": []})
        for i in range(1, 10):  # a slow viewer: old frames are dropped, the descriptors are not
            q.put({"type": "frame", "i": i})
        return [(await q.get())["type"] for _ in range(3)]

    assert run_async(main) == ["channels", "frame", "frame"]


def test_hub_hands_the_descriptors_to_a_new_subscriber_before_the_newest_frame() -> None:
    async def main() -> tuple[list[str], list[str]]:
        hub = LiveHub()
        hub.bind(asyncio.get_running_loop())
        before = hub.subscribe(5)  # subscribed before the run starts
        hub.publish(5, {"type": "channels", "session_id": 5, "channels": []})
        hub.publish(5, {"type": "frame", "session_id": 5})
        await asyncio.sleep(0.01)
        after = hub.subscribe(5)
        return ([(await before.get())["type"], (await before.get())["type"]],
                [(await after.get())["type"], (await after.get())["type"]])

    assert run_async(main) == (["channels", "frame"], ["channels", "frame"])
    hub = LiveHub()
    hub.publish(5, {"type": "channels", "session_id": 5, "channels": []})
    assert 5 not in hub.latest and hub.channels[5]["type"] == "channels"  # a frame is not replaced by it


def test_client_queue_get_times_out_without_a_task_and_loses_no_frame() -> None:
    """The heartbeat's timeout is a timer inside ``get`` (``wait_for`` in Python 3.11 made a task per frame)."""
    async def main() -> tuple[object, int, dict | None, int]:
        q = ClientQueue(maxlen=2)
        nothing = await q.get(timeout=0.02)
        waiter = asyncio.ensure_future(q.get(timeout=5.0))
        await asyncio.sleep(0.01)
        tasks_while_waiting = len(asyncio.all_tasks())  # main and the waiter: no task around the wait
        q.put({"i": 1})
        got = await waiter
        return nothing, tasks_while_waiting, got, len(q.frames)

    nothing, tasks, got, left = run_async(main)
    assert nothing is None and tasks == 2 and got == {"i": 1} and left == 0


def test_encoded_cache_encodes_each_message_once_per_variant() -> None:
    from backend.api.live import EncodedCache, encode_json

    cache = EncodedCache(keep=2)
    a, b, c = {"type": "frame", "i": 1, "s": "é"}, {"type": "frame", "i": 2}, {"type": "frame", "i": 3}
    assert cache.text(a) == encode_json(a) == '{"type":"frame","i":1,"s":"é"}'  # what send_json sends
    assert cache.text(a) is cache.text(a) and cache.encoded == 1
    assert cache.text(a, "display", lambda m: {"i": m["i"]}) == '{"i":1}' and cache.encoded == 2
    cache.text(b), cache.text(c)  # a is pushed out (keep=2)
    assert cache.text(a) == encode_json(a) and cache.encoded == 5
    assert cache.text(dict(a)) == cache.text(a) and cache.encoded == 6  # an equal copy is another message


def test_viewers_of_a_session_get_one_encoding_of_each_frame(client, login, patient_id) -> None:  # noqa: ANN001
    """Three sockets on one session: each frame is encoded once and the same text reaches all three."""
    h = login("clinician")
    token = h["Authorization"].split()[1]
    s = create(client, h, patient_id)
    hub = client.app.state.live_hub  # type: ignore[attr-defined]
    url = f"/api/v1/ws/sessions/{s['id']}?token={token}"
    with client.websocket_connect(url) as w1, client.websocket_connect(url) as w2, \
            client.websocket_connect(url) as w3:
        deadline = time.monotonic() + 5
        while len(hub.clients.get(s["id"], ())) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        before = hub.encoded.encoded
        frame = {"type": "frame", "session_id": s["id"], "t_s": 1.5, "values": {"x": 1.0}}
        hub.publish(s["id"], frame)
        texts = [w.receive_text() for w in (w1, w2, w3)]
    assert texts[0] == texts[1] == texts[2] == json.dumps(frame, separators=(",", ":"))
    assert hub.encoded.encoded - before == 1

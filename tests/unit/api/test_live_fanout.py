"""The live path of issue 19: frames encoded once in the session process (``EncodedFrame``), and the hub's direct
fan-out, which writes a frame to every idle viewer's socket itself while a slow viewer drops frames and never holds
up the others."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
from typing import Any

from backend.api.live import CLIENT_QUEUE_FRAMES, EncodedCache, LiveHub, encode_json
from backend.domain.runner.documents import LiveDoc, ProtocolLive
from backend.services.live_wire import EncodedFrame, from_wire, wire_payload
from backend.services.process_runner import ProcessRunner


def run_async(coro_fn):  # noqa: ANN001, ANN201
    """asyncio.run in a thread of its own (Playwright's sync API may leave a loop running in the main thread)."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(lambda: asyncio.run(coro_fn())).result()


def _doc(t: float = 1.0, phase: str = "stream", health: list[dict[str, Any]] | None = None) -> LiveDoc:
    return LiveDoc(session_id=3, t_s=t, sample_t_s=t - 0.002, sample_wall_time_s=100.0 + t, wall_time_s=100.1 + t,
                   state="running", reason=None, phase=phase, phase_index=1, phase_elapsed_s=t, phase_duration_s=9.0,
                   patient_view="relax", values={"s.a": 1.5, "s.b": None}, series={"s.a": [[t], [1.5]]},
                   live=ProtocolLive.of({"advance_blocked": "wait for it", "display": {"x": 1}, "k": "é"}),
                   station_health=health)


def test_an_encoded_frame_is_the_text_the_web_process_sent_and_reads_as_the_frame() -> None:
    doc = _doc()
    frame = from_wire(wire_payload(doc.to_json(), doc.live.advance_blocked))
    assert json.loads(frame.text) == json.loads(json.dumps(doc.to_json()))  # what the web process encoded before
    assert frame.text == encode_json(doc.to_json())
    assert frame.advance_blocked == "wait for it" and frame.station_health is None
    assert frame["state"] == "running" and frame.get("phase") == "stream" and frame._frame is None  # header only
    assert frame["live"]["display"] == {"x": 1} and dict(frame) == doc.to_json()  # anything else: decoded once
    assert EncodedCache().text(frame) is frame.text  # sent as it is, no encoding


def test_station_health_is_added_as_the_last_key_as_the_web_process_did() -> None:
    raw = [{"name": "encoder", "measured_rate_hz": 99.5}]
    doc = _doc(health=raw)
    frame = from_wire(wire_payload(doc.to_json(), None))
    assert frame.station_health == raw and "station_health" not in frame.text
    assessed = {"ready": True, "problems": [], "session_id": 3}
    full = frame.with_station_health(assessed)
    expected = {**doc.to_json(), "station_health": assessed}
    assert full.text == encode_json(expected) and list(json.loads(full.text))[-1] == "station_health"


def test_a_session_process_live_frame_updates_the_proxy_and_goes_to_its_sink() -> None:
    got: list[EncodedFrame] = []
    pr = ProcessRunner({"session_id": 3}, [], on_live=got.append)
    doc = _doc(t=2.5, phase="B")
    pr._handle("live", wire_payload(doc.to_json(), doc.live.advance_blocked), False)
    assert [f.head["t_s"] for f in got] == [2.5]
    st = pr.status()
    assert (st["t_s"], st["phase"], st["phase_elapsed_s"], st["phase_duration_s"]) == (2.5, "B", 2.5, 9.0)
    assert pr._advance_blocked == "wait for it" and pr._advance_blocked_phase == "B"


class _Socket:
    """A viewer's socket: ``send_text`` finishes at once, or (``slow``) waits until ``release`` is set."""

    def __init__(self, slow: bool = False) -> None:
        self.texts: list[str] = []
        self.slow = slow
        self.release = asyncio.Event()

    async def send_text(self, text: str) -> None:
        if self.slow:
            await self.release.wait()
        self.texts.append(text)


def _frame(i: int, state: str = "running") -> dict[str, Any]:
    return {"type": "frame", "session_id": 1, "i": i, "state": state}


def test_the_fan_out_writes_to_idle_sockets_itself_and_a_slow_one_drops_frames_without_holding_up_the_others(
) -> None:
    async def scenario() -> None:
        hub = LiveHub()
        fast, slow = _Socket(), _Socket(slow=True)
        qf, qs = hub.subscribe(1), hub.subscribe(1)
        qf.sender, qs.sender = fast.send_text, slow.send_text
        hub._fanout(1, _frame(0))
        # in this one callback: the fast socket has its text, no handler task was woken for it
        assert fast.texts == [encode_json(_frame(0))] and not qf.frames and not qf.event.is_set()
        assert qs.busy and not slow.texts  # the slow one's send waits (its socket buffer is full)
        for i in range(1, 6):
            hub._fanout(1, _frame(i))
        assert [json.loads(t)["i"] for t in fast.texts] == [0, 1, 2, 3, 4, 5]  # never held up
        assert [f["i"] for f in qs.frames] == [4, 5] and qs.dropped == 5 - CLIENT_QUEUE_FRAMES  # newest kept
        # its handler waits until the slow send is over, then gets the frames kept meanwhile, in order
        waiting = asyncio.ensure_future(qs.get(timeout=5.0))
        await asyncio.sleep(0.01)
        assert not waiting.done()
        slow.release.set()
        assert (await waiting)["i"] == 4
        assert [json.loads(t)["i"] for t in slow.texts] == [0] and not qs.busy
        assert qf.direct_sent == 6 and qs.direct_sent == 1

    run_async(scenario)


def test_the_final_frame_and_a_newcomers_first_messages_go_through_the_handler() -> None:
    async def scenario() -> None:
        hub = LiveHub()
        hub.publish(1, {"type": "channels", "session_id": 1, "channels": []})  # no loop bound: kept only
        hub.publish(1, _frame(0))
        sock = _Socket()
        q = hub.subscribe(1)  # the descriptors and the newest frame wait for its handler
        q.sender = sock.send_text
        hub._fanout(1, _frame(1))
        assert not sock.texts and [f["i"] for f in q.frames] == [0, 1]
        assert (await q.get())["type"] == "channels"
        assert [(await q.get())["i"], (await q.get())["i"]] == [0, 1]
        hub._fanout(1, _frame(2))
        assert len(sock.texts) == 1  # idle now: direct
        hub._fanout(1, _frame(3, "completed"))  # the handler sends it and the end message after it
        assert len(sock.texts) == 1 and (await q.get())["state"] == "completed"

    run_async(scenario)


def test_a_failed_direct_send_ends_the_viewers_connection() -> None:
    async def scenario() -> None:
        hub = LiveHub()
        q = hub.subscribe(1)

        async def gone(text: str) -> None:
            raise RuntimeError("disconnected")

        q.sender = gone
        hub._fanout(1, _frame(0))
        assert q.closed is not None and not q.busy

    run_async(scenario)


def test_with_direct_off_every_frame_goes_through_the_handler_as_before() -> None:
    async def scenario() -> None:
        hub = LiveHub()
        hub.direct = False
        sock = _Socket()
        q = hub.subscribe(1)
        q.sender = sock.send_text
        hub._fanout(1, _frame(0))
        assert not sock.texts and (await q.get())["i"] == 0

    run_async(scenario)

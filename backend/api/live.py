"""Live fan-out of session frames to WebSocket clients.

The runner publishes at most ``live_fps`` frames per second from its own thread; :meth:`LiveHub.publish` hands the
frame to the event loop with ``call_soon_threadsafe`` and returns at once.  Each client has its own bounded queue
that keeps only the newest frames (ARCHITECTURE.md: a slow viewer must never stall the loop or other viewers).
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import Any

CLIENT_QUEUE_FRAMES = 2


class ClientQueue:
    def __init__(self, maxlen: int = CLIENT_QUEUE_FRAMES) -> None:
        self.frames: deque[dict[str, Any]] = deque(maxlen=maxlen)
        self.event = asyncio.Event()
        self.dropped = 0

    def put(self, frame: dict[str, Any]) -> None:
        if len(self.frames) == self.frames.maxlen:
            self.dropped += 1
        self.frames.append(frame)
        self.event.set()

    async def get(self) -> dict[str, Any]:
        while not self.frames:
            self.event.clear()
            await self.event.wait()
        return self.frames.popleft()


class LiveHub:
    def __init__(self) -> None:
        self.loop: asyncio.AbstractEventLoop | None = None
        self.latest: dict[int, dict[str, Any]] = {}
        self.clients: dict[int, set[ClientQueue]] = {}
        self.listeners: list = []  # callables(session_id, frame) run on the event loop (e.g. the viser scene)

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop

    def publish(self, session_id: int, frame: dict[str, Any]) -> None:
        """Any thread.  Keeps the newest frame and schedules delivery; never blocks."""
        self.latest[session_id] = frame
        loop = self.loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._fanout, session_id, frame)
            except RuntimeError:  # loop closing
                pass

    def _fanout(self, session_id: int, frame: dict[str, Any]) -> None:
        for q in self.clients.get(session_id, ()):
            q.put(frame)
        for listener in self.listeners:
            listener(session_id, frame)

    def subscribe(self, session_id: int) -> ClientQueue:
        q = ClientQueue()
        self.clients.setdefault(session_id, set()).add(q)
        if session_id in self.latest:
            q.put(self.latest[session_id])
        return q

    def unsubscribe(self, session_id: int, q: ClientQueue) -> None:
        s = self.clients.get(session_id)
        if s is not None:
            s.discard(q)
            if not s:
                del self.clients[session_id]

"""Live fan-out of session frames to WebSocket clients, and the registry of open live connections.

The runner publishes at most ``live_fps`` frames per second from its own thread; :meth:`LiveHub.publish` hands the
frame to the event loop with ``call_soon_threadsafe`` and returns at once.  Each client has its own bounded queue
that keeps only the newest frames (ARCHITECTURE.md: a slow viewer must never stall the loop or other viewers).
Every viewer of a session gets the same frame object, and its JSON text is encoded once (:class:`EncodedCache`)
and the same text sent to each: with 20 viewers at 30 frames/s, encoding per viewer was 600 encodings a second
on the event loop that also answers /health and the e-stop (``bench/bench_load.py``).  A session process's frame
comes already encoded (:class:`~backend.services.live_wire.EncodedFrame`): the web process sends its text as is.

Direct fan-out (:attr:`LiveHub.direct`, issue 19): the event loop's fan-out callback writes a frame's text to
every idle viewer's socket itself, one after the other in that one callback, instead of waking each viewer's
handler task to do it (20 task wake-ups per frame, each through the queue's event and a timer).  A send that
cannot finish at once (the viewer's socket buffer is full: a slow viewer) goes on in a task of its own, and
that viewer is busy: its next frames wait in its queue (the newest :data:`CLIENT_QUEUE_FRAMES`, the older
dropped) for its handler, as all frames did before.  So a slow viewer still drops frames and never holds up the
others.  The channel descriptors, a viewer's first frame, the final frame (with its end message) and heartbeats
always go through the handler.  A viewer's wait for its
next frame has its timeout in :meth:`ClientQueue.get` itself (a timer, no task per frame as ``wait_for`` makes
in Python 3.11).

Channel descriptors: the runner's start document carries the descriptor of every channel (unit, side, role,
part, axis, rate); the session manager publishes them once as a ``{"type": "channels", ...}`` message.  The hub
keeps the newest per session and hands it to every subscriber *before* any frame: a viewer that subscribes to a
running session gets it first, and one that subscribes before the start gets it when the run starts, ahead of
the first frame (it has its own slot in the client queue, so the dropping of old frames never drops it).  Viewers read
what a channel is from these descriptors, never from its name (docs/frontend.md, "Live messages").

Revocation reaches open connections: every live socket is registered (:class:`LiveConnection`) with the credential
it was opened with (auth session and user, or display token).  Logout, a password change, a deactivation
(:meth:`LiveHub.end_auth_sessions`, :meth:`LiveHub.end_user`) close the affected sockets at once with close code
4401 and a reason; a watcher task re-checks every :data:`RECHECK_S` seconds, while sockets are open, the in-memory
deadlines (display-token expiry, absolute login expiry) and asks a validator (a database check supplied by the
WebSocket route, run off the event loop) about everything else, so a credential ended anywhere closes its sockets
within 5 s.  The hub also keeps the single-use WebSocket tickets (:class:`TicketStore`).
"""

from __future__ import annotations

import asyncio
import hashlib
import secrets
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any, Awaitable, Callable, Coroutine, Generator, Iterable, Mapping

from backend.services.live_wire import EncodedFrame, encode_json

CLIENT_QUEUE_FRAMES = 2
#: close code of a socket whose credential ended (logout, password change, deactivation, link expiry)
CLOSE_REVOKED = 4401
SESSION_ENDED = "session ended"
LINK_EXPIRED = "link expired"
#: how often open sockets are re-checked against their credentials (s); revocation through the API is immediate
RECHECK_S = 2.0
TICKET_TTL_S = 30.0
#: outstanding tickets per user at most (a script asking in a loop cannot grow the store without bound)
TICKETS_PER_USER = 32


#: a direct send to a viewer failed (it went away): its handler ends the connection
CLOSE_SEND_FAILED = 1011
#: states after which a session sends no more frames (its final frame carries one of them)
ENDED_STATES = frozenset({"completed", "aborted", "faulted", "interrupted"})


class _Resumed(Awaitable[Any]):
    """A coroutine that was run by hand until its first wait (``coro.send(None)`` returned ``first``), resumed in
    a task: awaiting this hands ``first`` to the task and the task's results back to the coroutine, as if the task
    had run it from the start (what Python 3.12's eager tasks do; this service runs on 3.11)."""

    def __init__(self, coro: Coroutine[Any, Any, Any], first: Any) -> None:
        self.coro = coro
        self.first = first

    def __await__(self) -> Generator[Any, Any, Any]:
        value = self.first
        while True:
            try:
                sent = yield value
            except GeneratorExit:
                self.coro.close()
                raise
            except BaseException as exc:  # noqa: BLE001 - a cancellation or the awaited future's error: to the coroutine
                try:
                    value = self.coro.throw(exc)
                except StopIteration as stop:
                    return stop.value
            else:
                try:
                    value = self.coro.send(sent)
                except StopIteration as stop:
                    return stop.value


class LiveClosed(Exception):
    """Raised by :meth:`ClientQueue.get` once the connection was ended by the server (code, reason)."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(code, reason)
        self.code = code
        self.reason = reason


def is_channels(message: Mapping[str, Any]) -> bool:
    """A channel-descriptor message (``type: "channels"``), not a frame."""
    return message.get("type") == "channels"


#: a viewer's send of one message's text (``websocket.send_text``)
Sender = Callable[[str], Coroutine[Any, Any, None]]


class ClientQueue:
    def __init__(self, maxlen: int = CLIENT_QUEUE_FRAMES) -> None:
        self.frames: deque[Mapping[str, Any]] = deque(maxlen=maxlen)
        #: channel descriptors not delivered yet: always delivered before the frames (never dropped)
        self.channels: Mapping[str, Any] | None = None
        self.event = asyncio.Event()
        self.dropped = 0
        self.closed: tuple[int, str] | None = None
        #: the viewer's socket, for the hub's direct fan-out (None: every frame through the handler)
        self.sender: Sender | None = None
        #: the variant of the text this viewer gets (:meth:`EncodedCache.text`)
        self.variant = "full"
        self.transform: Callable[[Mapping[str, Any]], Any] | None = None
        #: a send to this viewer is under way (the handler's, or a direct one that could not finish at once)
        self.busy = False
        #: when (monotonic s) a message last went to this viewer (its handler sends a heartbeat after a silence)
        self.last_sent = time.monotonic()
        #: frames the hub's fan-out sent to this viewer itself
        self.direct_sent = 0

    def idle(self) -> bool:
        """Open, nothing queued for the handler, no send under way: the fan-out may write to the socket now."""
        return self.closed is None and not self.busy and not self.frames and self.channels is None

    def put_channels(self, message: Mapping[str, Any]) -> None:
        """The session's channel descriptors: the next :meth:`get` returns them, before any frame."""
        self.channels = message
        self.event.set()

    def put(self, frame: Mapping[str, Any]) -> None:
        if len(self.frames) == self.frames.maxlen:
            self.dropped += 1
        self.frames.append(frame)
        self.event.set()

    def close(self, code: int, reason: str) -> None:
        """Event loop only: the next :meth:`get` raises :class:`LiveClosed` (pending frames are not delivered)."""
        if self.closed is None:
            self.closed = (code, reason)
        self.event.set()

    async def get(self, timeout: float | None = None) -> Mapping[str, Any] | None:
        """The next message: the descriptors first, then the oldest frame kept.  ``None`` once ``timeout`` s
        passed with nothing to deliver (the caller sends a heartbeat); :class:`LiveClosed` once closed.  The
        timeout is a timer that sets the event, not a task around the wait: cheap per frame, and a frame is
        never taken from the queue and then lost to a cancellation."""
        expired = False
        timer: asyncio.TimerHandle | None = None
        if timeout is not None:
            def expire() -> None:
                nonlocal expired
                expired = True
                self.event.set()

            timer = asyncio.get_running_loop().call_later(timeout, expire)
        try:
            # busy: a direct send the hub started is still under way (a slow viewer): wait for it to end
            while (not self.frames and self.channels is None) or self.closed is not None or self.busy:
                if self.closed is not None:
                    raise LiveClosed(*self.closed)
                if expired and not self.busy:
                    return None
                self.event.clear()
                await self.event.wait()
        finally:
            if timer is not None:
                timer.cancel()
        if self.channels is not None:
            message, self.channels = self.channels, None
            return message
        return self.frames.popleft()


class EncodedCache:
    """The JSON text of the newest messages, each encoded once per variant and sent as is to every viewer
    (event loop only).  Keyed by the message object itself (the hub hands the same dict to every viewer of a
    session) and the variant (``"full"``, ``"display"``), holding a reference so that the key stays valid;
    the ``keep`` newest are kept: a few per session (a viewer's queue holds at most
    :data:`CLIENT_QUEUE_FRAMES`)."""

    def __init__(self, keep: int = 64) -> None:
        self.keep = keep
        self._items: OrderedDict[tuple[int, str], tuple[Any, str]] = OrderedDict()
        self.encoded = 0  # how many encodings were made (a hit costs none)

    def text(self, message: Mapping[str, Any], variant: str = "full",
             transform: Callable[[Mapping[str, Any]], Any] | None = None) -> str:
        """``message`` (or ``transform(message)`` for a variant) as JSON text, encoded at most once (a frame the
        session process encoded is its text as is)."""
        if variant == "full" and isinstance(message, EncodedFrame):
            return message.text
        key = (id(message), variant)
        hit = self._items.get(key)
        if hit is not None and hit[0] is message:
            self._items.move_to_end(key)
            return hit[1]
        text = encode_json(transform(message) if transform is not None else message)
        self.encoded += 1
        self._items[key] = (message, text)
        self._items.move_to_end(key)
        while len(self._items) > self.keep:
            self._items.popitem(last=False)
        return text


@dataclass(eq=False)
class LiveConnection:
    """One open live socket and the credential it was opened with (what revocation is matched against)."""

    session_id: int
    queue: ClientQueue
    user_id: int | None = None
    auth_session_id: int | None = None
    display_token_id: int | None = None
    #: wall-clock time (epoch s) at which the credential ends whatever happens (display expiry, absolute timeout)
    expires_at: float | None = None
    opened_at: float = field(default_factory=time.time)

    @property
    def expiry_reason(self) -> str:
        return LINK_EXPIRED if self.display_token_id is not None else SESSION_ENDED


#: a validator gets a snapshot of the open connections and returns those to close, with their reasons
Validator = Callable[[list[LiveConnection]], list[tuple[LiveConnection, str]]]


@dataclass
class Ticket:
    user_id: int
    auth_session_id: int
    expires_monotonic: float


class TicketStore:
    """Short-lived single-use WebSocket tickets: the dashboard asks one (``POST /ws-ticket``) right before it opens
    a socket, so the long-lived login token never appears in a URL.  Only the SHA-256 of a ticket is kept.
    Thread-safe (routes run in the thread pool, the socket handler on the event loop)."""

    def __init__(self, ttl_s: float = TICKET_TTL_S) -> None:
        self.ttl_s = ttl_s
        self._lock = threading.Lock()
        self._tickets: dict[str, Ticket] = {}

    @staticmethod
    def _key(ticket: str) -> str:
        return hashlib.sha256(ticket.encode()).hexdigest()

    def issue(self, user_id: int, auth_session_id: int) -> str:
        ticket = secrets.token_urlsafe(32)
        now = time.monotonic()
        with self._lock:
            for k in [k for k, t in self._tickets.items() if t.expires_monotonic <= now]:
                del self._tickets[k]
            mine = sorted((t.expires_monotonic, k) for k, t in self._tickets.items() if t.user_id == user_id)
            for _, k in mine[: max(0, len(mine) - TICKETS_PER_USER + 1)]:
                del self._tickets[k]
            self._tickets[self._key(ticket)] = Ticket(user_id, auth_session_id, now + self.ttl_s)
        return ticket

    def redeem(self, ticket: str) -> Ticket | None:
        """The ticket's owner, once: a second use, an unknown or an expired ticket gives None."""
        with self._lock:
            t = self._tickets.pop(self._key(ticket), None)
        if t is None or t.expires_monotonic <= time.monotonic():
            return None
        return t

    def drop_auth_sessions(self, ids: Iterable[int]) -> None:
        wanted = set(ids)
        with self._lock:
            for k in [k for k, t in self._tickets.items() if t.auth_session_id in wanted]:
                del self._tickets[k]

    def drop_user(self, user_id: int) -> None:
        with self._lock:
            for k in [k for k, t in self._tickets.items() if t.user_id == user_id]:
                del self._tickets[k]


class LiveHub:
    def __init__(self) -> None:
        self.loop: asyncio.AbstractEventLoop | None = None
        self.latest: dict[int, Mapping[str, Any]] = {}
        #: the newest channel-descriptor message per session (sent first to every new subscriber)
        self.channels: dict[int, Mapping[str, Any]] = {}
        self.clients: dict[int, set[ClientQueue]] = {}
        self.listeners: list = []  # callables(session_id, frame) run on the event loop (e.g. the viser scene)
        self.connections: set[LiveConnection] = set()  # event loop only
        self.tickets = TicketStore()
        #: each message's JSON text, encoded once for all its viewers (event loop only)
        self.encoded = EncodedCache()
        self.recheck_s = RECHECK_S
        #: the fan-out writes each frame to idle viewers' sockets itself (False: every frame through the viewer's
        #: handler task, as before; bench_ws_latency compares the two)
        self.direct = True
        self._validator: Validator | None = None
        self._watcher: asyncio.Task | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop

    def publish(self, session_id: int, frame: Mapping[str, Any]) -> None:
        """Any thread.  Keeps the newest frame (or the descriptors) and schedules delivery; never blocks."""
        if is_channels(frame):
            self.channels[session_id] = frame
        else:
            self.latest[session_id] = frame
        loop = self.loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._fanout, session_id, frame)
            except RuntimeError:  # loop closing
                pass

    def _fanout(self, session_id: int, frame: Mapping[str, Any]) -> None:
        channels = is_channels(frame)
        # the final frame goes through the handlers, which send the end message after it
        direct = self.direct and not channels and frame.get("state") not in ENDED_STATES
        for q in self.clients.get(session_id, ()):
            if channels:
                q.put_channels(frame)
            elif direct and q.sender is not None and q.idle():
                self._send_direct(q, self.encoded.text(frame, q.variant, q.transform))
            else:
                q.put(frame)
        for listener in self.listeners:
            listener(session_id, frame)

    def _send_direct(self, q: ClientQueue, text: str) -> None:
        """Event loop only: ``text`` to ``q``'s socket now, in this callback.  The send runs until it has to wait
        (it does not while the socket takes the bytes); if it has to (a slow viewer), a task finishes it and the
        viewer is busy until then."""
        assert q.sender is not None
        q.busy = True
        coro = q.sender(text)
        try:
            first = coro.send(None)
        except StopIteration:
            q.busy = False
            q.last_sent = time.monotonic()
            q.direct_sent += 1
            return
        except Exception:  # noqa: BLE001 - the viewer went away: its handler ends the connection
            q.busy = False
            q.close(CLOSE_SEND_FAILED, "send failed")
            return
        asyncio.get_running_loop().create_task(self._finish_send(q, coro, first), name="live-slow-viewer-send")

    @staticmethod
    async def _finish_send(q: ClientQueue, coro: Coroutine[Any, Any, None], first: Any) -> None:
        try:
            await _Resumed(coro, first)
            q.direct_sent += 1
        except Exception:  # noqa: BLE001 - as in _send_direct
            q.close(CLOSE_SEND_FAILED, "send failed")
        finally:
            q.busy = False
            q.last_sent = time.monotonic()
            q.event.set()  # the handler waits for the send's end (then sends what queued up meanwhile)

    def subscribe(self, session_id: int) -> ClientQueue:
        """A new viewer's queue: the session's channel descriptors first (when known), then the newest frame."""
        q = ClientQueue()
        self.clients.setdefault(session_id, set()).add(q)
        if session_id in self.channels:
            q.put_channels(self.channels[session_id])
        if session_id in self.latest:
            q.put(self.latest[session_id])
        return q

    def unsubscribe(self, session_id: int, q: ClientQueue) -> None:
        s = self.clients.get(session_id)
        if s is not None:
            s.discard(q)
            if not s:
                del self.clients[session_id]

    # -- the registry of open connections (event loop) ----------------------------------------------------
    def register(self, conn: LiveConnection, validator: Validator | None = None) -> None:
        """Event loop only.  Registers an open socket; starts the watcher (it runs only while sockets are open)."""
        if validator is not None:
            self._validator = validator
        self.connections.add(conn)
        if self._watcher is None or self._watcher.done():
            self._watcher = asyncio.get_running_loop().create_task(self._watch(), name="live-revocation-watch")

    def unregister(self, conn: LiveConnection) -> None:
        self.connections.discard(conn)
        if not self.connections and self._watcher is not None:
            self._watcher.cancel()  # nothing to watch; the next register starts it again
            self._watcher = None

    def _close(self, pred: Callable[[LiveConnection], bool], reason: str | None) -> None:
        for conn in list(self.connections):
            if pred(conn):
                conn.queue.close(CLOSE_REVOKED, reason or conn.expiry_reason)

    def close_where(self, pred: Callable[[LiveConnection], bool], reason: str | None = None) -> None:
        """Any thread: close the open sockets ``pred`` selects (code 4401, ``reason`` or the credential's own)."""
        loop = self.loop
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is not None and running is loop:
            self._close(pred, reason)
        elif loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._close, pred, reason)
            except RuntimeError:  # loop closing: its sockets close with it
                pass

    def end_auth_sessions(self, ids: Iterable[int], reason: str = SESSION_ENDED) -> None:
        """Logout and the like: close every socket opened with one of these auth sessions; drop their tickets."""
        wanted = frozenset(ids)
        self.tickets.drop_auth_sessions(wanted)
        self.close_where(lambda c: c.auth_session_id in wanted, reason)

    def end_user(self, user_id: int, reason: str = SESSION_ENDED) -> None:
        """Password change, deactivation: close every socket of the user's logins; drop their tickets."""
        self.tickets.drop_user(user_id)
        self.close_where(lambda c: c.user_id == user_id and c.display_token_id is None, reason)

    def expire(self, now: float | None = None) -> int:
        """Event loop only: close the sockets whose credential's deadline has passed; how many."""
        now = time.time() if now is None else now
        due = [c for c in self.connections if c.expires_at is not None and c.expires_at <= now]
        for c in due:
            c.queue.close(CLOSE_REVOKED, c.expiry_reason)
        return len(due)

    async def _watch(self) -> None:
        while self.connections:
            await asyncio.sleep(self.recheck_s)
            self.expire()
            validator = self._validator
            snapshot = [c for c in self.connections if c.queue.closed is None]
            if validator is None or not snapshot:
                continue
            try:
                ended = await asyncio.to_thread(validator, snapshot)
            except Exception:  # noqa: BLE001 - a failed check (database busy) is retried at the next period
                continue
            for conn, reason in ended:
                conn.queue.close(CLOSE_REVOKED, reason)

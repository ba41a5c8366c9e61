"""Load-test helpers: the real service in a child process (uvicorn on 127.0.0.1), and async request bursts.

The service runs in its own process so that the load generator does not share its GIL, and so that its
resident memory and open file descriptors can be read from ``/proc`` (bench_soak).
``python -m bench._loadgen serve`` is the child's entry point (settings from ``REHABLOOP_*`` variables, as in
production).
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from bench._service import PASSWORD, free_port

ROOT = Path(__file__).resolve().parents[1]


class ServerProcess:
    """A migrated temporary database with users ``bench`` (clinician) and ``bench2`` (researcher), the service
    serving it in a child process, a bearer token and a patient."""

    def __init__(self, **settings: str) -> None:
        from backend.core.database import make_engine, make_session_factory
        from backend.core.security import hash_password
        from backend.storage.migrate import upgrade_to_head
        from backend.storage.models import User

        self.tmp = tempfile.TemporaryDirectory()
        self.url = f"sqlite:///{Path(self.tmp.name) / 'load.db'}"
        upgrade_to_head(self.url)
        engine = make_engine(self.url)
        with make_session_factory(engine)() as db:
            db.add(User(username="bench", password_hash=hash_password(PASSWORD), role="clinician"))
            db.add(User(username="bench2", password_hash=hash_password(PASSWORD), role="researcher"))
            db.commit()
        engine.dispose()
        self.port = free_port()
        env = {**os.environ, "REHABLOOP_DATABASE_URL": self.url, "REHABLOOP_VAR_DIR": self.tmp.name,
               "REHABLOOP_VISER_ENABLED": "false", "REHABLOOP_LOGIN_MAX_FAILURES": "100",
               "REHABLOOP_SECRET_KEY": "load-test", "REHABLOOP_PORT": str(self.port), "REHABLOOP_HOST": "127.0.0.1"}
        env.update({f"REHABLOOP_{k.upper()}": str(v) for k, v in settings.items()})
        self.log = open(Path(self.tmp.name) / "server.log", "w")  # closed in close()
        self.proc = subprocess.Popen([sys.executable, "-m", "bench._loadgen", "serve"], cwd=ROOT, env=env,
                                     stdout=self.log, stderr=subprocess.STDOUT)
        self.root = f"http://127.0.0.1:{self.port}"
        self.base = f"{self.root}/api/v1"
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{self.root}/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"service did not start: {self.server_log()[-2000:]}")
            time.sleep(0.1)
        self.token = self.login("bench")
        self.h = {"Authorization": f"Bearer {self.token}"}
        r = httpx.post(f"{self.base}/patients", json={"code": "LOAD"}, headers=self.h)
        r.raise_for_status()
        self.patient_id = r.json()["id"]

    @property
    def pid(self) -> int:
        return self.proc.pid

    def login(self, username: str) -> str:
        r = httpx.post(f"{self.base}/auth/login", json={"username": username, "password": PASSWORD}, timeout=30)
        r.raise_for_status()
        return r.json()["access_token"]

    def session(self, protocol: str, params: dict[str, Any], clock: str = "realtime") -> int:
        body = {"patient_id": self.patient_id, "protocol": protocol, "params": params, "clock": clock}
        r = httpx.post(f"{self.base}/sessions", json=body, headers=self.h, timeout=30)
        r.raise_for_status()
        return r.json()["id"]

    def start(self, sid: int) -> None:
        httpx.post(f"{self.base}/sessions/{sid}/start", headers=self.h, timeout=30).raise_for_status()

    def wait_state(self, sid: int, states: set[str], timeout: float = 30) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            body = self._session_body(sid)
            if body.get("state") in states or time.monotonic() > deadline:
                return body
            time.sleep(0.05)

    def _session_body(self, sid: int) -> dict[str, Any]:
        """The session, or ``{}`` when the service answers something else (a 503 under load) or nothing."""
        try:
            r = httpx.get(f"{self.base}/sessions/{sid}", headers=self.h, timeout=30)
        except httpx.HTTPError:
            return {}
        return r.json() if r.status_code == 200 else {}

    def wait_live(self, sid: int, timeout: float = 60) -> dict[str, Any]:
        """Until the session's loop really runs: a realtime session is ``running`` from its start command, but
        its process needs a second or more (imports; longer on a busy machine) before the loop ticks."""
        deadline = time.monotonic() + timeout
        while True:
            body = self._session_body(sid)
            live = (body.get("phase_elapsed_s") or 0) > 0.2 or body.get("state", "running") != "running"
            if live or time.monotonic() > deadline:
                return body
            time.sleep(0.05)

    def rearm_all(self) -> None:
        for st in httpx.get(f"{self.base}/stations", headers=self.h, timeout=30).json():
            if st.get("latched"):
                httpx.post(f"{self.base}/stations/{st['name']}/rearm", headers=self.h, timeout=30)

    def server_log(self) -> str:
        self.log.flush()
        return (Path(self.tmp.name) / "server.log").read_text()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log.close()
        self.tmp.cleanup()


@dataclass
class Answer:
    what: str
    status: int  # 0: no answer (transport error or timeout)
    seconds: float
    error: str = ""
    retry_after: str | None = None


@dataclass
class BurstResult:
    answers: list[Answer] = field(default_factory=list)

    def by_status(self) -> dict[int, int]:
        out: dict[int, int] = {}
        for a in self.answers:
            out[a.status] = out.get(a.status, 0) + 1
        return dict(sorted(out.items()))


def request_mix(base: str, sid: int, patient_id: int, n: int) -> list[tuple[str, str, str, dict[str, Any] | None]]:
    """``n`` requests of every kind a client sends: reads, writes, session creation and a small design."""
    kinds: list[tuple[str, str, str, dict[str, Any] | None]] = [
        ("me", "GET", f"{base}/users/me", None),
        ("patients", "GET", f"{base}/patients", None),
        ("sessions", "GET", f"{base}/sessions", None),
        ("session", "GET", f"{base}/sessions/{sid}", None),
        ("events", "GET", f"{base}/sessions/{sid}/events", None),
        ("stations", "GET", f"{base}/stations", None),
        ("protocols", "GET", f"{base}/protocols", None),
        ("patient_new", "POST", f"{base}/patients", {"code": "P"}),
        ("session_new", "POST", f"{base}/sessions",
         {"patient_id": patient_id, "protocol": "device_check", "params": {"duration_s": 1}, "clock": "fast"}),
        ("design_rst", "POST", f"{base}/design/rst",
         {"A": [1, -0.7456], "B": [0.2544], "delay": 1, "Am": [1, -0.5], "Ao": [1, -0.3], "sample_time_s": 1}),
    ]
    out = []
    for i in range(n):
        what, method, url, body = kinds[i % len(kinds)]
        if what == "patient_new":
            body = {"code": f"P{i}-{time.monotonic_ns() % 10**9}"}
        out.append((what, method, url, body))
    return out


async def one(client: httpx.AsyncClient, what: str, method: str, url: str, body: dict[str, Any] | None,
              headers: dict[str, str], timeout: float) -> Answer:
    t0 = time.perf_counter()
    try:
        r = await client.request(method, url, json=body, headers=headers, timeout=timeout)
        return Answer(what, r.status_code, time.perf_counter() - t0, "", r.headers.get("retry-after"))
    except httpx.HTTPError as exc:
        return Answer(what, 0, time.perf_counter() - t0, type(exc).__name__)


async def burst(client: httpx.AsyncClient, reqs: list[tuple[str, str, str, dict[str, Any] | None]],
                headers: dict[str, str], timeout: float = 60.0) -> BurstResult:
    """Every request at once (each on its own connection: the client's pool is sized for it)."""
    answers = await asyncio.gather(*(one(client, w, m, u, b, headers, timeout) for w, m, u, b in reqs))
    return BurstResult(list(answers))


#: the load generator drops an idle keep-alive connection after this long, below the server's 5 s (uvicorn's
#: ``timeout_keep_alive``): with both at 5 s, a request sent on a connection the server is closing at that moment
#: meets a reset (``ReadError``), the HTTP/1.1 keep-alive race (RFC 9112 section 9.3.1: a client retries or avoids
#: it); the soak counted 2 of those in 61 491 answers and called them lost
KEEPALIVE_EXPIRY_S = 2.0


def async_client(n: int) -> httpx.AsyncClient:
    return httpx.AsyncClient(limits=httpx.Limits(max_connections=n + 50, max_keepalive_connections=n + 50,
                                                 keepalive_expiry=KEEPALIVE_EXPIRY_S))


class Probe:
    """The E-STOP button and a /health sampler in a process of their own, so that what they measure is the
    service, not the load generator's busy event loop.  Commands on stdin, one JSON answer per line on stdout:
    ``estop`` presses it; ``health`` returns the /health latencies (ms) and failures since the last
    ``health``."""

    def __init__(self, root: str, token: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "bench._loadgen", "probe", root, token], cwd=ROOT,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        assert self.ask("ready")["ready"]

    def ask(self, command: str) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self) -> None:
        try:
            self.ask("quit")
        except (OSError, ValueError):
            pass
        self.proc.wait(10)


class Viewers:
    """WebSocket viewers in a process of their own (``python -m bench._loadgen viewers``): opens every URL
    given on stdin (a JSON list), answers ``{"opened", "failed", "handshake_ms"}``, then keeps reading
    (counting frames) until a line ``stop`` on stdin, and answers ``{"frames": {url: n}, "closed_cleanly":
    n}``."""

    def __init__(self, urls: list[str]) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "bench._loadgen", "viewers"], cwd=ROOT,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(urls) + "\n")
        self.proc.stdin.flush()
        self.opened: dict[str, Any] = json.loads(self.proc.stdout.readline())

    def stop(self) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write("stop\n")
        self.proc.stdin.flush()
        out = json.loads(self.proc.stdout.readline())
        self.proc.wait(30)
        return out


def viewers_main() -> None:
    import websockets

    urls: list[str] = json.loads(sys.stdin.readline())
    handshake: list[float] = []
    failed: list[str] = []
    frames: dict[str, int] = {}
    closed_cleanly = [0]

    async def view(url: str, stop: asyncio.Event) -> None:
        t0 = time.perf_counter()
        try:
            async with websockets.connect(url, max_size=2**22, open_timeout=60) as ws:
                handshake.append((time.perf_counter() - t0) * 1000)
                n = 0
                while not stop.is_set():
                    try:
                        msg = await asyncio.wait_for(ws.recv(), 0.5)
                    except asyncio.TimeoutError:
                        continue
                    if '"heartbeat"' not in (msg if isinstance(msg, str) else msg.decode()):
                        n += 1
                frames[url] = n
            closed_cleanly[0] += 1
        except Exception as exc:  # noqa: BLE001 - counted and reported
            failed.append(f"{type(exc).__name__}: {exc}"[:120])

    async def main() -> None:
        stop = asyncio.Event()
        tasks = [asyncio.create_task(view(u, stop)) for u in urls]
        t0 = time.perf_counter()
        while len(handshake) + len(failed) < len(urls) and time.perf_counter() - t0 < 120:
            await asyncio.sleep(0.05)
        print(json.dumps({"opened": len(handshake), "failed": failed[:5], "n_failed": len(failed),
                          "handshake_ms": handshake, "open_s": time.perf_counter() - t0}), flush=True)
        await asyncio.to_thread(sys.stdin.readline)
        stop.set()
        await asyncio.gather(*tasks)
        print(json.dumps({"frames": frames, "closed_cleanly": closed_cleanly[0], "n_failed": len(failed),
                          "failed": failed[:5]}), flush=True)

    asyncio.run(main())


def probe_main(root: str, token: str) -> None:
    import threading

    h = {"Authorization": f"Bearer {token}"}
    lock = threading.Lock()
    samples: list[float] = []
    bad: list[int] = []
    stop = threading.Event()

    def sample() -> None:
        with httpx.Client(timeout=30) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                try:
                    code = c.get(f"{root}/health").status_code
                except httpx.HTTPError:
                    code = 0
                with lock:
                    samples.append((time.perf_counter() - t0) * 1000)
                    if code != 200:
                        bad.append(code)
                stop.wait(0.02)

    button = httpx.Client(timeout=60)
    button.get(f"{root}/api/v1/users/me", headers=h)  # connection open and the token validated before the burst
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "ready":
            out: dict[str, Any] = {"ready": True}
        elif cmd == "estop":
            t0 = time.perf_counter()
            r = button.post(f"{root}/api/v1/estop", headers=h)
            out = {"status": r.status_code, "answer_ms": (time.perf_counter() - t0) * 1000,
                   "body": r.json() if r.status_code == 200 else r.text}
        elif cmd == "health":
            # the bench asks this right before each burst: the button's keep-alive connection is used now, so
            # that it is not idle past the server's keep-alive timeout (5 s) when the e-stop is pressed (a
            # round's set-up on a busy machine takes longer; the server then closes it as the press reuses it)
            button.get(f"{root}/api/v1/users/me", headers=h)
            with lock:
                out = {"ms": list(samples), "bad": list(bad)}
                samples.clear()
                bad.clear()
        else:
            stop.set()
            print(json.dumps({"bye": True}), flush=True)
            return
        print(json.dumps(out), flush=True)


#: a line the service writes to its log for every garbage collection longer than GC_LOG_MS (read by gc_pauses)
GC_LOG_PREFIX = "bench-gc-pause"
GC_LOG_MS = 10.0


def log_gc_pauses() -> None:
    """In the service's process: log each collection longer than :data:`GC_LOG_MS` (the generation, its
    duration, and when it ended on the system's monotonic clock, which the bench shares).  A collection holds
    the GIL for its whole length, so /health and every request wait it out: the bench names these pauses
    next to its figures (before ``freeze_startup_heap``, full collections took 100-490 ms there)."""
    import gc

    started = [0.0]

    def callback(phase: str, info: dict[str, Any]) -> None:
        now = time.monotonic()
        if phase == "start":
            started[0] = now
        elif (now - started[0]) * 1000 > GC_LOG_MS:
            print(f"{GC_LOG_PREFIX} gen={info['generation']} ms={(now - started[0]) * 1000:.1f} end={now:.4f}",
                  file=sys.stderr, flush=True)

    gc.callbacks.append(callback)


def gc_pauses(log: str, t0: float, t1: float) -> list[tuple[int, float]]:
    """The service's logged collections (generation, ms) that ended between monotonic times ``t0`` and
    ``t1``."""
    out = []
    for line in log.splitlines():
        if line.startswith(GC_LOG_PREFIX):
            fields = dict(kv.split("=", 1) for kv in line.split()[1:])
            if t0 <= float(fields["end"]) <= t1:
                out.append((int(fields["gen"]), float(fields["ms"])))
    return out


def serve() -> None:
    """Child entry point: the app with settings from the environment, on 127.0.0.1."""
    import uvicorn

    from backend.api.app import create_app
    from backend.core.settings import Settings

    log_gc_pauses()
    settings = Settings()
    uvicorn.run(create_app(settings), host="127.0.0.1", port=settings.port, log_level="warning",
                ws_max_size=1 << 20, backlog=4096)


if __name__ == "__main__":
    if sys.argv[1:2] == ["serve"]:
        serve()
    elif sys.argv[1:2] == ["viewers"]:
        viewers_main()
    elif sys.argv[1:2] == ["probe"]:
        probe_main(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit("usage: python -m bench._loadgen serve | probe ROOT TOKEN")

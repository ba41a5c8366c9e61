"""Memory of large marker-CSV uploads (issue 11, finding 3): ``.venv/bin/python -m bench.bench_upload_memory``.

Starts the real service (uvicorn in its own process, on loopback), uploads a 20 MB marker CSV (the real gaitkit
trial of the tests, tiled to size) once, then four times in parallel, and prints the peak resident memory (VmHWM,
reset before each run through ``/proc/PID/clear_refs``) of the web process and of each sandbox worker, the time of
each upload and its status.  Before the sandbox, the web process read the whole upload, decoded it and split it
into lists of strings: about 550 MB per 20 MB upload and 2.3 GB for four in parallel.

Also prints a sandbox worker's start-up cost (spawn plus imports, until it takes a job) measured in this process.

Measured on the 2-core development machine (2026-12-15, while other benchmarks ran: load 5-15), 20 MB CSV of
124 210 rows: at rest the web process 217 MB, each of the two workers 151 MB; one upload: web process peak 219 MB,
its worker's peak 219 MB; four in parallel: web process peak 226 MB, workers' peaks 219 / 220 MB (all four
analysed, two at a time).  Worker start-up 1.4 s on a quiet machine, 3.7-5.6 s under that load.  The wall time of an
analysis of that size is dominated by the full O(n^2) autocorrelation in ``gait_events.estimate_stride_period_s``
(3.5 s of 5 s when quiet; minutes under that load), not by parsing (1.4 s of CPU, 4.1 s before streaming).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

from bench._service import free_port, migrated_database

ROOT = Path(__file__).resolve().parents[1]
TRIAL = ROOT / "tests" / "unit" / "analysis" / "data" / "gaitkit_parkinson_markers.csv"
PASSWORD = "bench-password-1"
#: the service as deployed (two workers), except that a job may wait and run long enough for every upload to be
#: analysed on a loaded machine (so that the figures are those of complete analyses, not of refusals)
SERVE = """
import sys, uvicorn
from backend.api.app import create_app
from backend.api.routes import gait
from backend.core.settings import Settings
from backend.services.sandbox import Sandbox, SandboxLimits
s = Settings(database_url=sys.argv[1], var_dir=sys.argv[2], secret_key="bench-secret", viser_enabled=False,
             rate_limit_expensive="1000/minute")
app = create_app(s)
app.state.sandbox = Sandbox(SandboxLimits(queue_wait_s=900.0))
gait.ANALYSIS_TIMEOUT_S = 900.0
uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[3]), log_level="warning")
"""


def big_csv(n_bytes: int) -> bytes:
    """The real trial's rows repeated (time kept increasing) until the file is ``n_bytes`` long at most."""
    lines = TRIAL.read_text().splitlines()
    header, rows = lines[0], [r.split(",", 1) for r in lines[1:]]
    dt = float(rows[1][0]) - float(rows[0][0])
    period = dt * len(rows)
    out = [header + "\n"]
    size, k = len(out[0]), 0
    while True:
        t0, rest = rows[k % len(rows)]
        line = f"{float(t0) + period * (k // len(rows)):.6f},{rest}\n"
        if size + len(line) > n_bytes:
            break
        out.append(line)
        size += len(line)
        k += 1
    return "".join(out).encode()


def _status(pid: int, key: str) -> int:
    """A ``/proc/PID/status`` field in bytes (VmHWM, VmRSS)."""
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return 0


def _workers(pid: int) -> list[int]:
    """The service's sandbox workers (spawned children)."""
    kids: list[int] = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/children") as fh:
            kids += [int(p) for p in fh.read().split()]
    out = []
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes()
        except FileNotFoundError:
            continue
        if b"spawn_main" in cmd:
            out.append(k)
    return sorted(out)


def _reset_peaks(pids: list[int]) -> None:
    for p in pids:
        with open(f"/proc/{p}/clear_refs", "w") as fh:
            fh.write("5")  # resets the peak RSS (VmHWM) to the current RSS


def _mb(n: int) -> str:
    return f"{n / 1e6:.0f} MB"


def startup_cost() -> tuple[float, float]:
    """Seconds until a new sandbox worker answers its first job, and the second job's round trip."""
    from backend.services.sandbox import Sandbox

    sb = Sandbox()
    try:
        t0 = time.perf_counter()
        sb.run(pow, 2, 2)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        sb.run(pow, 2, 2)
        return first, time.perf_counter() - t0
    finally:
        sb.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bytes", type=int, default=20_000_000, help="size of the uploaded CSV")
    ap.add_argument("--parallel", type=int, default=4)
    args = ap.parse_args()


    first, again = startup_cost()
    print(f"sandbox worker start-up (spawn + imports, first job answered): {first:.2f} s; "
          f"next job {again * 1e3:.2f} ms")

    content = big_csv(args.bytes)
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        migrated_database(url, "bench", PASSWORD)
        port = free_port()
        proc = subprocess.Popen([sys.executable, "-c", SERVE, url, str(Path(tmp) / "var"), str(port)], cwd=ROOT)
        base = f"http://127.0.0.1:{port}/api/v1"
        try:
            deadline = time.monotonic() + 60
            while True:
                try:
                    if httpx.get(f"http://127.0.0.1:{port}/health", timeout=2).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("the service did not start")
                time.sleep(0.2)
            token = httpx.post(f"{base}/auth/login", json={"username": "bench", "password": PASSWORD}).json()
            h = {"Authorization": f"Bearer {token['access_token']}"}

            def upload(data: bytes, results: list, i: int) -> None:
                t0 = time.perf_counter()
                try:
                    r = httpx.post(f"{base}/gait/analyze", headers=h, timeout=1800,
                                   files={"file": ("big.csv", data, "text/csv")}, data={"paretic_side": "left"})
                    results[i] = (r.status_code, time.perf_counter() - t0, r.text[:120])
                except httpx.HTTPError as exc:
                    results[i] = ("no answer", time.perf_counter() - t0, repr(exc))

            # warm-up: both workers started (two small uploads at once)
            small = big_csv(200_000)
            warm: list = [None, None]
            ts = [threading.Thread(target=upload, args=(small, warm, i)) for i in range(2)]
            [t.start() for t in ts]
            [t.join() for t in ts]
            n_rows = content.count(b"\n") - 1
            rest = ", ".join(_mb(_status(p, "VmRSS")) for p in _workers(proc.pid))
            print(f"CSV: {_mb(len(content))}, {n_rows} rows; warm-up statuses {[w[0] for w in warm]}; at rest: web "
                  f"process RSS {_mb(_status(proc.pid, 'VmRSS'))}, sandbox workers [{rest}]")

            for n in (1, args.parallel):
                pids = [proc.pid, *_workers(proc.pid)]
                _reset_peaks(pids)
                results: list = [None] * n
                ts = [threading.Thread(target=upload, args=(content, results, i)) for i in range(n)]
                t0 = time.perf_counter()
                [t.start() for t in ts]
                [t.join() for t in ts]
                wall = time.perf_counter() - t0
                workers = _workers(proc.pid)
                peaks = ", ".join(_mb(_status(p, "VmHWM")) for p in workers)
                print(f"{n} upload(s) of {_mb(len(content))} in parallel: web process peak RSS "
                      f"{_mb(_status(proc.pid, 'VmHWM'))}; sandbox workers' peak RSS [{peaks}]; wall {wall:.1f} s")
                for status, secs, text in results:
                    print(f"    status {status} in {secs:.1f} s" + ("" if status == 200 else f": {text}"))
        finally:
            workers = _workers(proc.pid) if proc.poll() is None else []
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:  # uvicorn waits for requests still running: end them
                for p in [proc.pid, *workers]:
                    try:
                        os.kill(p, 9)
                    except ProcessLookupError:
                        pass
                proc.wait()


if __name__ == "__main__":
    main()

"""The platform's own floor for wake-up lateness, measured by ``cyclictest`` (Debian package ``rt-tests``).

``cyclictest`` is the standard tool for this: a C loop at SCHED_FIFO priority 99 with its memory locked
(``mlockall``), one thread pinned to each CPU, sleeping to absolute deadlines with ``clock_nanosleep`` and recording
how late every wake-up was.  Whatever it misses, no program on this machine can meet: its misses come from the kernel
and the hypervisor (on this Firecracker VM the host deschedules a vCPU for up to tens of milliseconds; the ``steal``
column of ``/proc/stat`` counts that time).

Run alongside a RehabLoop session it measures the floor under the same conditions; ``bench_platform_floor`` runs it on
its own.  Missed deadline = a wake-up later than one period; a stall = the first of a run of consecutive misses (the
loop then catches up), counted the same way as for the RehabLoop runner.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from backend.domain.runner.timing import count_misses as count_misses  # re-exported for the benches


#: cyclictest writes 0 to /dev/cpu_dma_latency by default, which keeps every CPU out of deep idle states for the whole
#: machine and so would change the conditions it measures; the kernel's default value (no constraint) leaves them be
NO_PM_QOS_CONSTRAINT_US = 2_000_000_000


def steal_ticks() -> int:
    """Total CPU time stolen by the hypervisor, in USER_HZ ticks (``/proc/stat``, 8th value of the ``cpu`` line)."""
    with open("/proc/stat") as fh:
        parts = fh.readline().split()
    return int(parts[8]) if len(parts) > 8 else 0


@dataclass
class FloorResult:
    rate_hz: float
    seconds: float
    per_cpu: dict[int, dict[str, float]] = field(default_factory=dict)
    steal_ms: float = 0.0

    def summary(self) -> dict[str, object]:
        return {"tool": "cyclictest (C, SCHED_FIFO 99, mlockall, one thread per CPU)", "rate_hz": self.rate_hz,
                "seconds": self.seconds, "steal_ms": round(self.steal_ms, 1), "per_cpu": self.per_cpu}


class Cyclictest:
    """One ``cyclictest`` run in the background; ``result()`` waits for it and reads its histogram file.

    The histogram's limit is one period, so its overflows are exactly the missed deadlines, and cyclictest lists the
    cycle number of each: a stall is an overflow whose previous cycle did not overflow.  (Its per-cycle ``-v`` output
    is not used: under load it loses cycles.)"""

    def __init__(self, rate_hz: float, seconds: float) -> None:
        exe = shutil.which("cyclictest")
        if exe is None:
            raise FileNotFoundError("cyclictest not found: install Debian's rt-tests (make bench does)")
        self.rate_hz, self.seconds = rate_hz, seconds
        self.interval_us = round(1e6 / rate_hz)
        self._steal0 = steal_ticks()
        self._hist = tempfile.NamedTemporaryFile(prefix="cyclictest-", suffix=".txt", delete=False)
        self._hist.close()
        # -a with -t 2 -d 0: thread i pinned to CPU i, both at the same interval
        self._proc = subprocess.Popen(
            [exe, "-m", "-p", "99", "-t", "2", "-a", "-d", "0", "-i", str(self.interval_us),
             "-D", f"{int(round(seconds))}", "--latency", str(NO_PM_QOS_CONSTRAINT_US), "-q",
             "-h", str(self.interval_us), f"--histfile={self._hist.name}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def result(self) -> FloorResult:
        _, err = self._proc.communicate(timeout=self.seconds + 60)
        steal_ms = (steal_ticks() - self._steal0) * 10.0  # USER_HZ = 100 on Linux
        try:
            if self._proc.returncode != 0:
                raise RuntimeError(f"cyclictest failed ({self._proc.returncode}): {err.strip()[:300]}")
            text = Path(self._hist.name).read_text()
        finally:
            Path(self._hist.name).unlink(missing_ok=True)
        return parse_histogram(text, self.rate_hz, self.seconds, steal_ms)


def parse_histogram(text: str, rate_hz: float, seconds: float, steal_ms: float) -> FloorResult:
    """Per-CPU figures from a cyclictest ``--histfile`` whose limit is one period (see :class:`Cyclictest`)."""
    counts: dict[int, list[tuple[int, int]]] = {}
    header: dict[str, list[int]] = {}
    overflow_cycles: dict[int, list[int]] = {}
    for line in text.splitlines():
        if line.startswith("# Thread "):
            head, _, rest = line[len("# Thread "):].partition(":")
            overflow_cycles[int(head)] = [int(x) for x in rest.split()]
        elif line.startswith("# ") and ":" in line:
            key, _, rest = line[2:].partition(":")
            vals = rest.split()
            if vals and all(v.isdigit() for v in vals):
                header[key.strip()] = [int(v) for v in vals]
        elif line and not line.startswith("#"):
            cols = [int(c) for c in line.split()]
            for cpu, n in enumerate(cols[1:]):
                counts.setdefault(cpu, []).append((cols[0], n))
    res = FloorResult(rate_hz, seconds, steal_ms=steal_ms)
    for cpu, hist in sorted(counts.items()):
        total = header["Total"][cpu]
        overflows = header["Histogram Overflows"][cpu]
        cycles = overflow_cycles.get(cpu, [])
        stalls = sum(1 for i, c in enumerate(cycles) if i == 0 or cycles[i - 1] != c - 1)

        def pct(p: float, hist: list[tuple[int, int]] = hist, total: int = total) -> float:
            need, acc = p * total, 0
            for us, n in hist:
                acc += n
                if acc >= need:
                    return us / 1000
            return math.inf  # in the overflow: beyond one period

        res.per_cpu[cpu] = {"cycles": total, "p50_ms": round(pct(0.5), 3), "p99_ms": round(pct(0.99), 3),
                            "max_ms": round(header["Max Latencies"][cpu] / 1000, 2), "missed": overflows,
                            "stalls": stalls}
    return res


def available() -> bool:
    return shutil.which("cyclictest") is not None


#: run in a child interpreter by :class:`StallProbe`: a bare sleep loop on one CPU that records the
#: CLOCK_MONOTONIC time and length of every wake-up later than ``threshold`` (0.3 ms: a pause of the CPU shorter than
#: a period shows there as a late wake-up too, though smaller than the pause), until its stdin is closed (or
#: ``seconds`` have passed, a safety cap), then prints them with the first and last instant it watched
_PROBE = r"""
import gc, json, os, sys, threading, time
cpu, period, seconds, threshold = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
stop = []
# blocked in read (the GIL released) until the parent closes the pipe; started before the real-time priority, so
# that it stays an ordinary thread
threading.Thread(target=lambda: (sys.stdin.buffer.read(), stop.append(1)), daemon=True).start()
os.sched_setaffinity(0, {cpu})
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(98))
    fifo = True
except PermissionError:  # no real-time priority here (an unprivileged test run): the probe still runs
    fifo = False
gc.disable()
out = []
t0 = time.perf_counter() + 0.01
n = int(seconds / period)
target = t0
for k in range(n):
    if stop:
        break
    target = t0 + k * period
    d = target - time.perf_counter()
    if d > 0:
        time.sleep(d)
    late = time.perf_counter() - target
    if late > threshold:
        out.append((target, late))
print(json.dumps({"start": t0, "end": target, "late": out, "fifo": fifo}))
"""


class StallProbe:
    """A bare Python sleep loop at SCHED_FIFO 98 pinned to each CPU, in its own process, recording when (on the
    system-wide ``time.perf_counter`` clock, CLOCK_MONOTONIC) it woke late.  The runner's
    stalls can then be attributed: one that overlaps a probe's stall was the platform's.

    The probes run until :meth:`stalls` (``seconds`` is only a cap) and say which span they watched
    (:attr:`coverage`): a fixed duration ended them before the sessions' loops did whenever the sessions took long to
    start (8 session processes spawning on a loaded 2-core machine: up to 2.5 minutes, measured), and every stall
    after that counted as the runner's own."""

    def __init__(self, rate_hz: float, seconds: float = 3600.0, threshold_s: float = 0.0003) -> None:
        self.period_s = 1.0 / rate_hz
        self._procs = [
            subprocess.Popen([sys.executable, "-c", _PROBE, str(cpu), repr(self.period_s), repr(seconds),
                              repr(threshold_s)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for cpu in sorted(os.sched_getaffinity(0))
        ]
        self.seconds = seconds
        #: (first, last) instant each probe watched, perf_counter seconds (set by :meth:`stalls`)
        self.coverage: list[tuple[float, float]] = []
        #: whether each probe ran at SCHED_FIFO 98 (False: not permitted here; its stalls then mean less)
        self.fifo: list[bool] = []
        self._stalls: list[tuple[float, float]] | None = None

    def stalls(self) -> list[tuple[float, float]]:
        """Stop the probes; (due, woke) of every late probe wake-up on any CPU, perf_counter seconds."""
        if self._stalls is not None:
            return self._stalls
        out: list[tuple[float, float]] = []
        for p in self._procs:
            stdout, err = p.communicate(input="", timeout=self.seconds + 60)  # closes its stdin: the probe stops
            if p.returncode != 0:
                raise RuntimeError(f"stall probe failed: {err.strip()[:300]}")
            res = json.loads(stdout)
            self.coverage.append((res["start"], res["end"]))
            self.fifo.append(res["fifo"])
            out += [(t, t + late) for t, late in res["late"]]
        self._stalls = sorted(out)
        return self._stalls


_PERF_LINE = re.compile(r"^\s*\[(\d+)\]\s+(\d+\.\d+):\s+(\S+):(.*)$")
_NOW = re.compile(r"\bnow=(\d+)")


def silent_spans(lines: Iterable[str], min_gap_s: float = 0.002) -> tuple[list[tuple[float, float]],
                                                                           tuple[float, float]]:
    """The spans in which a CPU recorded no event at all, from ``perf script -F cpu,time,event,trace`` output.

    perf stamps its events with the kernel's local clock; each ``timer:hrtimer_expire_entry`` event also carries the
    CLOCK_MONOTONIC time of its expiry (``now=`` in ns), and the median difference of the two maps the spans onto
    ``time.perf_counter``.  Returns (spans longer than ``min_gap_s`` on any CPU, (first, last) event), both on
    perf_counter seconds."""
    last: dict[int, float] = {}
    gaps: list[tuple[float, float]] = []
    offsets: list[float] = []
    first = math.inf
    end = -math.inf
    for line in lines:
        m = _PERF_LINE.match(line)
        if m is None:
            continue
        cpu, t = int(m.group(1)), float(m.group(2))
        if m.group(3) == "timer:hrtimer_expire_entry":
            now = _NOW.search(m.group(4))
            if now is not None:
                offsets.append(t - int(now.group(1)) / 1e9)
        prev = last.get(cpu)
        if prev is not None and t - prev > min_gap_s:
            gaps.append((prev, t))
        last[cpu] = t if prev is None else max(prev, t)
        first, end = min(first, t), max(end, t)
    off = statistics.median(offsets) if offsets else 0.0
    return sorted((a - off, b - off) for a, b in gaps), (first - off, end - off)


class SilentCpuTrace:
    """``perf record`` of every CPU's context switches and timer expiries while the sessions run; :meth:`stop` gives
    the spans in which a CPU recorded nothing (:func:`silent_spans`).

    Alongside :class:`StallProbe` (whose timer fires on each CPU every period) a CPU silent for longer than a
    period missed its timer interrupts: it was not running at all.  On this VM that is the host descheduling the
    vCPU (issue 19: every stall of 8 sessions fell in such a span, docs/realtime_loop.md).  A witness independent
    of the probes' own wake-ups.  Needs ``perf`` (Debian ``linux-perf``) and the right to trace (root here)."""

    def __init__(self) -> None:
        exe = shutil.which("perf")
        if exe is None:
            raise FileNotFoundError("perf not found (Debian package linux-perf)")
        self._exe = exe
        out = tempfile.NamedTemporaryFile(prefix="perf-", suffix=".data", delete=False)
        out.close()
        self._path = out.name
        self._proc = subprocess.Popen([exe, "record", "-q", "-a", "-e", "sched:sched_switch", "-e",
                                       "timer:hrtimer_expire_entry", "-o", self._path],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def stop(self) -> tuple[list[tuple[float, float]], tuple[float, float]]:
        """Stop recording; (silent spans, (first, last) event traced), perf_counter seconds."""
        time.sleep(0.1)
        self._proc.send_signal(signal.SIGINT)
        _, err = self._proc.communicate(timeout=120)
        try:
            if self._proc.returncode not in (0, -signal.SIGINT):
                raise RuntimeError(f"perf record failed ({self._proc.returncode}): {err.strip()[:300]}")
            with subprocess.Popen([self._exe, "script", "-i", self._path, "-F", "cpu,time,event,trace"],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True) as script:
                assert script.stdout is not None
                return silent_spans(script.stdout)
        finally:
            Path(self._path).unlink(missing_ok=True)


def attribute_stalls(late_s: list[float], t0_perf_s: float, period_s: float, first_tick: int,
                     platform: list[tuple[float, float]], slack_s: float = 0.002,
                     coverage: list[tuple[float, float]] | None = None) -> dict[str, Any]:
    """Which of the runner's stalls the platform explains.

    Tick ``first_tick + i`` was due at ``t0_perf_s + (first_tick + i) * period_s``.  A stall (the first of a run of
    late ticks) is the platform's (``shared``) when a probe loop's late wake-up overlaps it and is at least as long
    less one period (the probe sleeps to other instants, so the same pause delays it by up to a period less);
    otherwise it is the runner's ``own``, listed with its time and length.  With ``coverage`` (each probe's watched
    span, :attr:`StallProbe.coverage`), a stall outside any probe's span is ``uncovered``: no probe watched then, so
    it is neither the platform's nor proven the runner's."""
    shared = 0
    own: list[dict[str, float]] = []
    uncovered = 0
    prev_late = False
    for i, late in enumerate(late_s):
        is_late = late > period_s
        if is_late and not prev_late:
            due = t0_perf_s + (first_tick + i) * period_s
            woke = due + late
            best = max((b - a for a, b in platform if a - slack_s <= woke and b + slack_s >= due), default=0.0)
            if best >= late - period_s:
                shared += 1
            elif coverage is not None and not all(a <= due and woke <= b for a, b in coverage):
                uncovered += 1
            else:
                own.append({"t_s": round((first_tick + i) * period_s, 3), "late_ms": round(late * 1e3, 2),
                            "probe_ms": round(best * 1e3, 2)})
        prev_late = is_late
    return {"shared_with_platform": shared, "own": len(own), "own_stalls": own[:20], "uncovered": uncovered}

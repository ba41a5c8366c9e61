"""Silence of an LSL station's streams, judged on the device's own time stamps after prompt reads (issue 13).

Issue 13: "A stream silent beyond its watchdog makes the actuators safe and faults the session with an alarm, within
two periods, or 1 s for streams slower than 2 Hz."  A stream of period ``P`` with ``watchdog_periods`` ``n`` (2 for
every clocked stream of the kinds) is *silent* at host time ``now`` when

    no sample stamped later than ``now - n P - transport`` has arrived, and the read that found so was prompt.

* **Stamps, not arrivals.**  Each sample's device time stamp, mapped onto the host's LSL clock (``timebase.py``:
  ``device_t + offset``), says when the device took it.  A sample that arrives late but was stamped recently shows
  a live device; the age of the newest stamp is what grows when the device stops.
* **Checked at every read** (every control tick), so a stream that stops is faulted ``n P + transport`` after its
  last sample plus at most one control period (the host sees nothing between its ticks).  A strict "within ``n P``"
  (threshold ``n P`` minus a control period) is not used: it leaves a healthy stream ``P - T_control - delivery``
  of room, nothing at all for a stream as fast as the loop (``mocap`` at 100 Hz under a 100 Hz loop).
* **transport** (``LslOptions.transport_ms``) is the delay from a sample's stamp to its arrival in the inlet on a
  healthy host: the device app's own push latency and LSL's delivery (``bench/bench_lsl_detection.py`` prints the
  newest sample's age at every read; ``docs/device_apps.md`` has the figures).  It matters for fast streams:
  two periods of a 1 kHz stream are 2 ms.
* **A host stall is not a device's silence.**  When this read came later than one read period plus ``transport``
  after the previous one, the host itself was held off (this VM pauses both of its CPUs for 1 to tens of ms several
  times a minute, ``bench/_platform_floor.py``), and the device app with it: the samples it stamped during the
  stall come in a later drain.  Likewise when a drain brings a sample stamped more than ``transport`` before the
  previous read (it should have been there then: the host did not read it in time, the device sent it on time).
  Either way the verdict waits for a drain at least ``transport`` later (the runner's catch-up ticks after a late
  one follow each other at once, so "the next drain" is counted in time, not in reads).  A device that stopped is
  then faulted at that drain; the stall only delays the verdict.
* The runner's own watchdog (``SafetySupervisor``) stays behind this one as a backstop: the station's ``info``
  gives it each stream's watchdog plus ``device_timeout_ms`` (``station.lsl_info``), so it fires only if a verdict
  was held that long (a host stalled for a quarter of a second is a fault either way).

The status stream (the device app's heartbeat) is watched the same way with ``device_timeout_ms`` as its limit (no
transport allowance on top: the timeout is five of its periods).

Pure logic on the times it is given (no clock of its own): ``tests/unit/test_lsl_watchdog.py`` scripts it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: width (s) and count of the bins of the newest-sample age histogram (0 to 250 ms; beyond: the last bin)
AGE_BIN_S = 0.0005
AGE_BINS = 500


@dataclass
class Watched:
    """One watched stream: its limit (wall seconds, with its delivery allowance) and the newest stamp seen."""

    name: str
    #: the watchdog's periods (or the device timeout), wall seconds
    rule_s: float
    #: the delivery allowance added to it (``transport`` for the data streams; none for the status stream, whose
    #: timeout is five of its periods already)
    allowance_s: float
    #: how the fault names it: ``"stream 'load_cells'"``, ``"device app 'Bench 1': status stream"``
    label: str
    #: what the limit is, for the message: ``"2 periods"``, ``"device timeout"``
    rule: str
    newest_t: float = 0.0

    @property
    def limit_s(self) -> float:
        return self.rule_s + self.allowance_s

    #: histogram of the newest sample's age at each read (bins of AGE_BIN_S): the healthy margin, measured
    ages: list[int] = field(default_factory=lambda: [0] * AGE_BINS)
    max_age_s: float = 0.0


class SilenceWatch:
    """See the module docstring.  ``start(now)`` at the session start, then per read: ``saw`` for every stream
    that delivered samples in this drain, and ``check(now)`` after the drain."""

    def __init__(self, transport_s: float) -> None:
        self.transport_s = transport_s
        self.streams: dict[str, Watched] = {}
        self._prev_read: float | None = None
        self._hold_until = -float("inf")
        self._late_drain = False
        #: how often a verdict was held (host stall, late delivery) and for how long in all (s)
        self.holds = 0
        self.held_s = 0.0

    def add(self, name: str, rule_s: float, label: str, rule: str, *, transport: bool = True) -> None:
        """Watch stream ``name``: silent beyond ``rule_s`` (plus ``transport`` unless told not) is a fault."""
        self.streams[name] = Watched(name, rule_s, self.transport_s if transport else 0.0, label, rule)

    def keep(self, names: set[str]) -> None:
        """Watch only these streams (the connection check judges the status stream alone)."""
        self.streams = {n: w for n, w in self.streams.items() if n in names}

    def start(self, now: float) -> None:
        """A session starts: every stream counts its silence from now."""
        for w in self.streams.values():
            w.newest_t = now
        self._prev_read = now
        self._hold_until = -float("inf")

    def saw(self, name: str, oldest_t: float, newest_t: float) -> None:
        """This drain brought stream ``name`` samples stamped ``oldest_t`` .. ``newest_t`` (host LSL clock)."""
        w = self.streams.get(name)
        if w is not None and newest_t > w.newest_t:
            w.newest_t = newest_t
        prev = self._prev_read
        if prev is not None and oldest_t < prev - self.transport_s:
            self._late_drain = True  # it was stamped in time to be read at the previous read: delivery lagged

    def limit_s(self, name: str) -> float:
        """The silence after which stream ``name`` is faulted (wall s, without the tick's granularity)."""
        return self.streams[name].limit_s

    def check(self, now: float, read_period_s: float) -> str | None:
        """The verdict after this read's drain: None, or the fault's message naming the silent stream."""
        prev = self._prev_read
        self._prev_read = now
        hold = self._late_drain or (prev is not None and now - prev > read_period_s + self.transport_s)
        self._late_drain = False
        if hold:
            until = now + self.transport_s
            if until > self._hold_until:
                self.holds += 1
                self.held_s += until - max(now, self._hold_until)
                self._hold_until = until
        judged = now >= self._hold_until
        verdict = None
        for w in self.streams.values():
            age = now - w.newest_t
            if age > w.max_age_s:
                w.max_age_s = age
            w.ages[min(AGE_BINS - 1, max(0, int(age / AGE_BIN_S)))] += 1
            if judged and verdict is None and age > w.limit_s:
                extra = f" + {w.allowance_s * 1e3:g} ms transport" if w.allowance_s else ""
                verdict = (f"{w.label} silent for {age * 1e3:.0f} ms: no sample stamped in the last "
                           f"{w.limit_s * 1e3:.1f} ms ({w.rule}{extra})")
        return verdict

    def age_summary(self) -> dict[str, dict[str, float]]:
        """Per stream: the newest sample's age at the reads, p50 / p99 / max (ms), and its limit (ms)."""
        out = {}
        for w in self.streams.values():
            n = sum(w.ages)
            if not n:
                continue
            qs = {}
            for q, key in ((0.5, "p50_ms"), (0.99, "p99_ms")):
                acc = 0
                for i, c in enumerate(w.ages):
                    acc += c
                    if acc >= q * n:
                        qs[key] = round((i + 1) * AGE_BIN_S * 1e3, 1)
                        break
            out[w.name] = {**qs, "max_ms": round(w.max_age_s * 1e3, 1),
                           "limit_ms": round(w.limit_s * 1e3, 1), "reads": n}
        return out

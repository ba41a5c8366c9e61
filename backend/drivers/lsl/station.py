"""The LSL station: a configured station whose device app speaks Lab Streaming Layer (``driver: lsl``).

Built by the driver factory (``factory(config, kind_info, patient)``, registered as ``lsl``) *before* the runner
starts, so that resolving and connecting never hold up the loop:

1. every kind stream and the device app's status stream are resolved by name, type and source id and checked
   against the configuration (channel count, labels, units, format, declared rate): a missing or wrong stream is
   refused with :class:`LslStreamError` naming it (``inlet.py``);
2. the command outlets are created (``outlets.py``) and the first clock-offset estimates taken.

Then, as a :class:`~backend.domain.devices.base.Station`:

* ``read`` drains every inlet without blocking and returns only the new samples, stamped on the session clock
  (``timebase.py``).  Each kind stream ``S`` has a side stream ``S_lsl`` with the same time stamps carrying the
  device's own time stamp (``device_t_s``, LSL clock of the device's host) and the clock offset applied
  (``clock_offset_s``): the record keeps both the device and the corrected time of every sample.
* Silence (``watchdog.py``): at every read a stream is faulted when no sample stamped in its last
  ``watchdog_periods`` periods plus ``transport_ms`` has arrived, after a prompt read (a host stall or a late
  delivery holds the verdict for one more drain): ``read`` raises :class:`LslStreamError`, which the runner turns
  into a ``device_error`` fault (actuators safe, session faulted, alarm).  The device app's status stream (20 Hz)
  is watched the same way with ``device_timeout_ms`` (250 ms) as its limit: a device app that dies is caught
  within 1 s also when its streams are slower than 2 Hz (a breath-by-breath gas stream has 6 of its ~4 s periods).
  The runner's supervisor keeps its own watchdog as a backstop, ``device_timeout_ms`` wider (``lsl_info``).
  pylsl's ``LostError`` is not relied on (it comes only after its timeout unless ``recover=False``: pylsl
  issue 88).
* Wrong data at run time faults the session with a message naming the stream: a clock jump (a time stamp from
  the future or one going back), a clocked stream whose measured rate leaves its nominal rate by more than
  ``rate_fault_fraction`` over a full window.  Out-of-range values are the supervisor's (channel ranges).
* ``write`` sends the commands on the outlets with a sequence number, at least every ``heartbeat_ms``; ``safe``
  sends the safe state at once (any thread).
* ``health()`` reports each stream's :class:`StreamHealth` (rates, dropouts, jitter, offset, drift, age).

Streams reconnect between sessions: every session builds its station anew (the factory resolves again), so a
device app restarted between two sessions is found by its source id.  ``probe`` is the connection check of a
station that is not running (``register_probe``).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import replace
from typing import Any, Mapping, Sequence

from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.devices.station_config import StationConfig, StreamHealth, apply_limits
from backend.drivers.lsl._pylsl import local_clock
from backend.drivers.lsl.config import (
    LslOptions,
    StreamMap,
    command_maps,
    options_of,
    source_of,
    status_map,
    stream_maps,
)
from backend.drivers.lsl.inlet import LslStreamError, StreamReader, open_stream, resolve_all
from backend.drivers.lsl.outlets import CommandOutlet
from backend.drivers.lsl.watchdog import SilenceWatch

SIDE_SUFFIX = "_lsl"
SIDE_CHANNELS = ("device_t_s", "clock_offset_s")


def side_stream(spec: StreamSpec) -> StreamSpec:
    """``<stream>_lsl``: the device time stamp and the clock offset of every sample of ``spec``."""
    return StreamSpec(spec.name + SIDE_SUFFIX, spec.rate_hz,
                      tuple(ChannelSpec(c, "s", -1e15, 1e15, role="status") for c in SIDE_CHANNELS),
                      max_dropout_fraction=spec.max_dropout_fraction, watchdog_periods=spec.watchdog_periods,
                      rate_tolerance_fraction=spec.rate_tolerance_fraction)


def lsl_info(kind_info: StationInfo, opts: LslOptions) -> StationInfo:
    """The kind's streams, plus their side streams, for the runner.  Their watchdogs are the supervisor's backstop:
    the station judges silence itself (``watchdog.py``), so the supervisor's limit is each stream's watchdog plus
    ``transport_ms`` and ``device_timeout_ms``: it fires only if the station's verdict was held that long."""
    streams = []
    for s in kind_info.streams:
        margin_periods = (opts.transport_ms + opts.device_timeout_ms) * 1e-3 * opts.time_scale * s.rate_hz
        streams.append(replace(s, watchdog_periods=s.watchdog_periods + margin_periods))
    return replace(kind_info, streams=tuple(streams) + tuple(side_stream(s) for s in streams))


class LslStation:
    """See the module docstring."""

    def __init__(self, config: StationConfig, kind_info: StationInfo, patient: Mapping[str, Any] | None = None,
                 *, strict: bool = True) -> None:
        self.config = config
        self.opts = options_of(config)
        kind_info = apply_limits(kind_info, config.limits)
        self.kind_info = kind_info
        self.info = lsl_info(kind_info, self.opts)
        self.problems: dict[str, str] = {}
        self.readers: list[StreamReader] = []
        self.status: StreamReader | None = None
        self.outlets: list[CommandOutlet] = []
        self._lock = threading.Lock()
        self._closed = False
        self._started = False
        self.device_state: dict[str, float] = {}
        #: the silence verdicts (watchdog.py): every kind stream's watchdog periods, the status stream's timeout
        self.watch = SilenceWatch(self.opts.transport_ms * 1e-3)
        before = _thread_ids()
        try:
            self._connect(strict)
        except BaseException:
            self.stop()
            raise
        #: liblsl's own threads (data and time receivers, the outlets' servers), started by the connection
        self._lsl_threads = _thread_ids() - before - {t.native_id for t in threading.enumerate()}
        scale = self.opts.time_scale
        for r in self.readers:
            spec = r.smap.spec
            self.watch.add(r.name, spec.watchdog_periods / (r.smap.rate_hz * scale), f"stream {r.name!r}",
                           f"{spec.watchdog_periods:g} periods")
        if self.status is not None:
            self.watch.add(self.status.name, self.opts.device_timeout_ms * 1e-3,
                           f"device app {source_of(config)!r}: status stream",
                           f"device timeout {self.opts.device_timeout_ms:g} ms", transport=False)

    # -- connecting -------------------------------------------------------------------------------------------
    def _open(self, smap: StreamMap, found: list[Any] | None) -> StreamReader | None:
        o = self.opts
        try:
            inlet, chans = open_stream(smap, o.resolve_timeout_s, found)
        except LslStreamError as exc:
            self.problems[smap.spec.name] = str(exc)
            return None
        return StreamReader(smap, inlet, chans, time_scale=o.time_scale, max_clock_error_s=o.max_clock_error_ms * 1e-3,
                            window_s=o.rate_window_s * o.time_scale)

    def _connect(self, strict: bool) -> None:
        maps = stream_maps(self.config, self.kind_info)
        status = status_map(self.config, self.kind_info) if self.opts.require_status else None
        found = resolve_all([*maps, *([status] if status else [])], self.opts.resolve_timeout_s)
        for smap in maps:
            r = self._open(smap, found[smap.spec.name])
            if r is not None:
                self.readers.append(r)
            elif strict:
                break
        if status is not None and not (strict and self.problems):
            self.status = self._open(status, found[status.spec.name])
        if strict and self.problems:
            raise LslStreamError("; ".join(self.problems.values()))
        if not strict:
            # the connection check opens no command stream: during a session a second host stream of the same
            # source id could be taken by the device app for the session's own
            self._finish_connect()
            return
        safe = {a.name: a.safe_value for a in self.kind_info.actuators}
        for cmap in command_maps(self.config, self.kind_info):
            self.outlets.append(CommandOutlet(cmap, safe, self.opts.heartbeat_ms * 1e-3))
        if self.readers and not self.problems:
            # ready when the device app listens to the commands: the session's first (safe) command reaches it
            for o in self.outlets:
                if not o.wait_for_device(self.opts.resolve_timeout_s):
                    self.problems["commands"] = (f"device app {source_of(self.config)!r} does not listen to the "
                                                 f"command stream {o.cmap.name!r} (source id {o.cmap.source_id!r}) "
                                                 f"within {self.opts.resolve_timeout_s:g} s")
            if self.problems:
                raise LslStreamError("; ".join(self.problems.values()))
        # until the session starts, the heartbeat carries the safe state (the device app keeps its connection)
        threading.Thread(target=self._keepalive, name="lsl-keepalive", daemon=True).start()
        self._finish_connect()

    def _finish_connect(self) -> None:
        now = local_clock()
        # the first clock-offset estimates (8 probes each), side by side: liblsl waits without the GIL
        threads = [threading.Thread(target=r.update_offset, args=(now, 1.0), daemon=True)
                   for r in self.readers + ([self.status] if self.status else [])]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    def _keepalive(self) -> None:
        """The safe state every heartbeat from connection to the session's start (then ``write`` takes over)."""
        period = self.opts.heartbeat_ms * 1e-3
        while not self._started and not self._closed:
            self.safe()
            time.sleep(period)

    # -- Station ------------------------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        now = local_clock()
        t0 = now - t_s / self.opts.time_scale
        for r in self.readers:
            r.start(t0)
        if self.status is not None:
            self.status.start(t0)
        self.watch.start(now)
        self._started = True
        self._share_priority()
        for o in self.outlets:
            o.safe(now)  # the device learns the session's first sequence number in the safe state
            o.session_started()

    def _share_priority(self) -> None:
        """Give liblsl's threads a real-time priority one below the loop's when the loop runs at one (the session
        process: ``process_runner``, SCHED_FIFO 99; the station was built before, at ordinary priority, so
        liblsl's threads did not inherit it).  They take the device's samples off the sockets into the inlets:
        at ordinary priority, behind other processes, they delivered samples tens of ms late on this loaded
        2-core machine (``bench/bench_lsl_detection.py --eight``), which the watchdog cannot tell from a
        device's silence.  Nothing changes under an ordinary loop (tests, the connection check)."""
        try:
            policy = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
            if policy != os.SCHED_FIFO:
                return
            prio = max(1, os.sched_getparam(0).sched_priority - 1)
            for tid in self._lsl_threads:
                try:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
                except OSError:  # the thread has ended
                    pass
        except (AttributeError, PermissionError, OSError):
            pass

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        now = local_clock()
        out: list[Sample] = []
        watch = self.watch
        for o in self.outlets:
            o.heartbeat(now)
        if self.status is not None:
            got = self.status.pull(now)
            if got:
                watch.saw(self.status.name, got[0][1] + got[0][2], got[-1][1] + got[-1][2])
                self.device_state = dict(got[-1][3])
        frac = self.opts.rate_fault_fraction
        for r in self.readers:
            name, side = r.name, r.name + SIDE_SUFFIX
            got = r.pull(now)
            for t, dev_t, off, values in got:
                out.append(Sample(name, t, values))
                out.append(Sample(side, t, {"device_t_s": dev_t, "clock_offset_s": off}))
            if got:
                watch.saw(name, got[0][1] + got[0][2], got[-1][1] + got[-1][2])
            tr = r.tracker
            if tr.clocked and tr.window_full():
                rate = tr.measured_rate_hz()
                if rate is not None and abs(rate - tr.nominal_rate_hz) > frac * tr.nominal_rate_hz:
                    raise LslStreamError(f"stream {name!r} runs at {rate:.3g} Hz, its nominal rate is "
                                         f"{tr.nominal_rate_hz:g} Hz (beyond {100 * frac:g} %)")
        if self._started:
            silent = watch.check(now, period_s / self.opts.time_scale)
            if silent is not None:
                raise LslStreamError(silent)
        return out

    def silence_limit_s(self, stream: str) -> float:
        """Session seconds of silence after which ``stream`` is faulted (at the next read; ``watchdog.py``)."""
        return self.watch.limit_s(stream) * self.opts.time_scale

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        now = local_clock()
        for o in self.outlets:
            o.write(commands, now)

    def safe(self) -> None:
        now = local_clock()
        with self._lock:
            for o in self.outlets:
                try:
                    o.safe(now)
                except Exception:  # noqa: BLE001 - outlet gone (stop): the device's own timeout takes over
                    pass

    def stop(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.safe()
        for r in self.readers + ([self.status] if self.status else []):
            r.close()
        for o in self.outlets:
            o.close()

    # -- health -------------------------------------------------------------------------------------------------
    def health(self) -> list[StreamHealth]:
        """Every kind stream's health now (the connection check's and the live page's figures)."""
        now = local_clock()
        by_name = {r.name: r for r in self.readers}
        out = []
        for s in self.kind_info.streams:
            r = by_name.get(s.name)
            if r is None:
                out.append(StreamHealth(name=s.name, expected_rate_hz=s.rate_hz, connected=False,
                                        expected_channel_count=len(s.channels), problem=self.problems.get(s.name)))
                continue
            now_t = r.session_time(now) if r.t0_lsl is not None else None
            out.append(r.tracker.report(
                now_session_t=now_t, connected=not self._closed, offset_s=r.offset.offset(now) if r.offset.known
                else None, drift_ppm=r.offset.drift_ppm, channel_count=len(r.channels),
                units=tuple(c.unit for c in r.channels)).model_copy(
                    update={"expected_channel_count": len(s.channels)}))
        return out

    def live_health(self) -> list[StreamHealth]:
        """:meth:`health` for the running session's live frames (the runner calls it on its loop thread about once
        a second): it makes no LSL call but ``local_clock()`` and reads only what the inlets have counted, so it
        cannot block.  A 1 kHz stream's report takes about 0.23 ms on this loaded machine, its 2 s window's jitter
        0.05 ms of it in numpy (0.24 ms as the Python loop it was)."""
        return self.health()

    def probe_read(self, seconds: float) -> None:
        """Read for ``seconds`` (wall) outside a session: what :func:`probe` measures.  Only the status stream's
        silence is a verdict here (the device app stopped); a silent kind stream shows in its health (its age)."""
        self.watch.keep({self.status.name} if self.status is not None else set())
        self.start(0.0)
        end = time.monotonic() + seconds
        every = 0.01
        while time.monotonic() < end:
            try:
                self.read(0.0, every * self.opts.time_scale)
            except LslStreamError as exc:
                self.problems.setdefault("device", str(exc))
                return
            time.sleep(every)


def _thread_ids() -> set[int]:
    """The kernel's ids of this process's threads (Linux; empty elsewhere)."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def make_lsl_station(config: StationConfig, kind_info: StationInfo, patient: Mapping[str, Any]) -> LslStation:
    """The ``lsl`` driver factory (``register_driver``)."""
    return LslStation(config, kind_info, patient)


#: how long the connection check measures the streams (wall seconds)
PROBE_S = 1.0


def probe(config: StationConfig, kind_info: StationInfo) -> list[StreamHealth]:
    """The connection check: resolve, check and measure every stream for :data:`PROBE_S` (each stream's problem
    named in its report; the device app's status problem on every stream's).  It opens inlets only (no command
    stream), so it may run beside a session on the same station."""
    st = LslStation(config, kind_info, {}, strict=False)
    try:
        if st.readers:
            st.probe_read(PROBE_S)
        reports = st.health()
    finally:
        st.stop()
    device = st.problems.get("device") or st.problems.get("status")
    if device:
        reports = [h if h.problem else h.model_copy(update={"problem": device}) for h in reports]
    return reports

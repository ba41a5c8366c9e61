"""The ScienceMode driver: a Hasomed RehaStim 2 as the stimulator part of an FES station (``fes_trike``).

**What it serves.**  The stimulation actuators of the kind (``stim_<muscle>_<side>_ma`` and ``_us``, see
``backend.domain.control.fes_stimulation``) and its ``stim`` stream, which reports what the device
*acknowledged* (current and pulse width per muscle), the channels the runner's force governor reads.  The
crank encoder, motor throttle and trainer go to ``options.rest_driver`` (the LSL bridge's device app).  Muscle
to device channel: ``options.channels`` (``{"quadriceps_left": 1, ...}``), by default the left leg's
quadriceps, hamstrings, gluteals on channels 1-3 (module A) and the right leg's on 5-7 (module B).

**Session.**  ``start`` opens the port, waits for the device's Init (``options.init_timeout_s``, 3 s) and
answers InitAck, initialises the Channel List Mode on the mapped channels at ``options.frequency_hz`` (the
simulated stimulator's 30 Hz: a 33.5 ms main interval), then sends an update of zeros and waits for its ack.

**Commands, limited before they are framed** (:func:`limit_pulse`).  Each channel's current and pulse width
are cut to the smallest of: the kind actuator's range, the station's configured limit of that actuator
(``StationConfig.limits``), ``options.max_current_ma`` / ``max_pulse_width_us``, the patient record's
``stim_max_current_ma`` / ``stim_max_pulse_width_us`` and the device's 0-127 mA, 0-500 us; NaN or negative is
0; a current or width is rounded *down* to the device's 1 mA / 1 us.  A pulse narrower than 20 us delivers
nothing (current 0): the device would otherwise widen it to 20 us, more than was commanded.  This repeats the
runner's clamps (the supervisor's actuator ranges and the protocol's patient limits, docs/fes_cycling.md
rule 3) on the last path before the wire, so that no path reaches the stimulator unclamped.

**Keep-alive.**  Every ``write`` (the control loop's, 50 Hz for the FES protocols) sends an update, at most one
per ``options.min_update_interval_s`` (15 ms: the RehaStim 2's fastest 20 ms less the loop's jitter); a decrease
is never held back; when an update is held back for longer than ``options.keepalive_s`` (0.5 s) a Watchdog goes
out instead.  There is deliberately no background keep-alive thread: when the loop stalls, nothing refreshes the
device, and its own watchdog (about 1 s) stops stimulation.

**Faults.**  An update not acknowledged within ``options.ack_timeout_s`` (0.25 s), a refused update, a
Stimulation Error (emergency switch, electrode, module), an Unknown Command, an Init in mid-session (the device
restarted) or a malformed frame is a ``DeviceError``.  A silent device acknowledges nothing: the ``stim`` stream
gets no samples and the runner's watchdog sees it absent.  ``safe`` sends an update of zero current on every
channel at once, from any thread, and never raises; ``stop`` then ends the Channel List Mode and closes the
port.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any, Callable, Mapping, Sequence

from backend.domain.control.fes_stimulation import STIM_FREQUENCY_HZ, channels, current_actuator, pulse_width_actuator
from backend.domain.devices.base import DeviceError, Sample, StationInfo
from backend.domain.devices.registry import StationUnavailable
from backend.domain.devices.station_config import StationConfig
from backend.drivers.adapter_parts import (
    ActuatorMap,
    AdapterPart,
    ArrivalClock,
    ChannelMap,
    compose_with_rest,
    device_label,
    map_values,
    part_info,
    resolve_actuators,
    resolve_streams,
)
from backend.drivers.sciencemode import framing as sm
from backend.drivers.sciencemode.transport import PySerialTransport, SerialTransport

DRIVER = "sciencemode"
#: the shortest interval between two updates: the RehaStim 2's 20 ms less room for the control loop's jitter (a
#: 50 Hz loop whose tick comes 1 ms early must not skip an update: the stim stream, fed by the acks, would then
#: go silent for two periods, the watchdog's limit)
MIN_UPDATE_INTERVAL_S = 0.015
DEFAULT_CHANNELS: dict[str, int] = {"quadriceps_left": 1, "hamstrings_left": 2, "gluteals_left": 3,
                                    "quadriceps_right": 5, "hamstrings_right": 6, "gluteals_right": 7}


def limit_pulse(current_ma: float, width_us: float, max_current_ma: float, max_width_us: float) -> tuple[int, int]:
    """One channel's ``(current mA, pulse width us)`` as framed (module docstring: limits, rounding down, the
    20 us floor)."""
    c = current_ma if math.isfinite(current_ma) else 0.0
    w = width_us if math.isfinite(width_us) else 0.0
    c_max = max(0.0, min(max_current_ma, float(sm.MAX_CURRENT_MA)))
    w_max = max(0.0, min(max_width_us, float(sm.MAX_PULSE_WIDTH_US)))
    ci = int(math.floor(min(max(c, 0.0), c_max)))
    wi = int(math.floor(min(max(w, 0.0), w_max)))
    if ci <= 0 or wi < sm.MIN_PULSE_WIDTH_US:
        return 0, 0
    return ci, wi


class ScienceModeStation(AdapterPart):
    """The stimulator part (module docstring).  ``muscles``: ``(muscle, side, device channel)`` served."""

    def __init__(self, info: StationInfo, transport: SerialTransport, muscles: Sequence[tuple[str, str, int]],
                 limits: Mapping[tuple[str, str], tuple[float, float]], streams: Mapping[str, Sequence[ChannelMap]],
                 *, frequency_hz: float = STIM_FREQUENCY_HZ, init_timeout_s: float = 3.0,
                 ack_timeout_s: float = 0.25, min_update_interval_s: float = MIN_UPDATE_INTERVAL_S,
                 keepalive_s: float = 0.5,
                 clock: Callable[[], float] | None = None, sleep: Callable[[float], None] = time.sleep) -> None:
        super().__init__(info)
        self.transport = transport
        self.muscles = tuple(sorted(muscles, key=lambda m: m[2]))  # ascending device channel: the update's order
        if len({m[2] for m in self.muscles}) != len(self.muscles):
            raise StationUnavailable("two muscles on one stimulator channel")
        self.limits = dict(limits)
        self.streams = {k: tuple(v) for k, v in streams.items()}
        self.main_interval_ms = round(1000.0 / frequency_hz * 2.0) / 2.0
        self.init_timeout_s = init_timeout_s
        self.ack_timeout_s = ack_timeout_s
        self.min_update_interval_s = min_update_interval_s
        self.keepalive_s = keepalive_s
        self.arrival = ArrivalClock(clock) if clock is not None else ArrivalClock()
        self._sleep = sleep
        self._lock = threading.RLock()
        self._numbers = sm.PacketNumbers()
        self._splitter = sm.FrameSplitter()
        self._cmd: dict[str, float] = {}
        self._last_sent: tuple[tuple[int, int], ...] | None = None
        self._last_sent_at = -math.inf
        self._unacked: deque[tuple[tuple[tuple[int, int], ...], float]] = deque()
        self._open = False
        self._running = False
        #: the last acknowledged pulses per channel (what the device delivers)
        self.delivered: tuple[tuple[int, int], ...] = tuple((0, 0) for _ in self.muscles)
        #: every frame written, for inspection (bounded)
        self.sent: deque[bytes] = deque(maxlen=256)

    # -- framing helpers ---------------------------------------------------------------------------------------
    def _send(self, command: int, data: Sequence[int] = ()) -> None:
        frame = sm.encode(self._numbers.next(), command, data)
        self.sent.append(frame)
        self.transport.write(frame)

    def _packets(self) -> tuple[list[sm.Packet], sm.FrameError | None]:
        """The packets received since the last call, and the first malformed frame among them (the good ones
        are still returned, so that an ack before a bad frame is not lost)."""
        packets: list[sm.Packet] = []
        error: sm.FrameError | None = None
        data = self.transport.read_available()
        try:
            frames = self._splitter.feed(data)
        except sm.FrameError as exc:
            return packets, exc
        for f in frames:
            try:
                packets.append(sm.decode(f))
            except sm.FrameError as exc:
                error = error or exc
        if error is None:
            try:
                self._splitter.feed(b"")  # junk after the frames: reported now
            except sm.FrameError as exc:
                error = exc
        return packets, error

    def _wait_for(self, command: int, what: str) -> sm.Packet:
        deadline = self.arrival.now() + self.init_timeout_s
        while True:
            packets, error = self._packets()
            for p in packets:
                if p.command == command:
                    return p
                self._check_unsolicited(p)
            if error is not None:
                raise error
            if self.arrival.now() > deadline:
                raise DeviceError(f"stimulator: no {what} within {self.init_timeout_s:g} s")
            self._sleep(0.005)

    def _check_unsolicited(self, p: sm.Packet) -> None:
        if p.command == sm.STIMULATION_ERROR:
            code = p.result()
            raise DeviceError(f"stimulator: {sm.STIMULATION_ERRORS.get(code, f'stimulation error {code}')}")
        if p.command == sm.UNKNOWN_COMMAND:
            raise DeviceError("stimulator: it did not understand a command (Unknown Command)")

    def _expect_ok(self, p: sm.Packet) -> None:
        code = p.result()
        if code != 0:
            raise DeviceError(f"stimulator refused {p.name}: {sm.ACK_RESULTS.get(code, f'result {code}')}")

    # -- Station -------------------------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        with self._lock:
            self.transport.open()
            self._open = True
            init = self._wait_for(sm.INIT, "Init from the device")
            # InitAck carries the device's own packet number (as pysciencemode answers it)
            frame = sm.packet_construction(init.number, "InitAck", [0])
            self.sent.append(frame)
            self.transport.write(frame)
            self._send(sm.INIT_CHANNEL_LIST_MODE,
                       sm.init_channel_list_mode_data([m[2] for m in self.muscles], self.main_interval_ms))
            self._expect_ok(self._wait_for(sm.INIT_CHANNEL_LIST_MODE_ACK, "Channel List Mode Initialization ack"))
            zeros = tuple((0, 0) for _ in self.muscles)
            self._send(sm.START_CHANNEL_LIST_MODE, sm.update_data(zeros))
            self._expect_ok(self._wait_for(sm.START_CHANNEL_LIST_MODE_ACK, "ack of the first (zero) update"))
            self._last_sent, self._last_sent_at = zeros, self.arrival.now()
            self.delivered = zeros
            self._running = True
            self.arrival.reset()

    def pulses(self, commands: Mapping[str, float]) -> tuple[tuple[int, int], ...]:
        """The limited pulses of every served channel for these commands (the last command of an actuator
        not in ``commands`` holds)."""
        self._cmd.update({k: float(v) for k, v in commands.items()})
        out = []
        for m, s, _ch in self.muscles:
            c_max, w_max = self.limits[(m, s)]
            out.append(limit_pulse(self._cmd.get(current_actuator(m, s), 0.0),
                                   self._cmd.get(pulse_width_actuator(m, s), 0.0), c_max, w_max))
        return tuple(out)

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        with self._lock:
            if not self._running:
                return
            pulses = self.pulses(commands)
            now = self.arrival.now()
            lower = self._last_sent is not None and any(
                p[0] < q[0] or p[1] < q[1] for p, q in zip(pulses, self._last_sent))
            if lower or now - self._last_sent_at >= self.min_update_interval_s - 1e-9:
                self._send(sm.START_CHANNEL_LIST_MODE, sm.update_data(pulses))
                self._unacked.append((pulses, now))
                self._last_sent, self._last_sent_at = pulses, now
            elif now - self._last_sent_at >= self.keepalive_s:
                self._send(sm.WATCHDOG)
                self._last_sent_at = now

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        self._raise_pending()
        out: list[Sample] = []
        with self._lock:
            now = self.arrival.now()
            packets, frame_error = self._packets()
            error: DeviceError | None = frame_error
            try:
                for p in packets:
                    if p.command == sm.START_CHANNEL_LIST_MODE_ACK:
                        self._expect_ok(p)
                        if not self._unacked:
                            raise DeviceError("stimulator: an update ack for no update sent")
                        self.delivered = self._unacked.popleft()[0]
                        out.extend(self._samples(t_s, now))
                    elif p.command == sm.INIT:
                        raise DeviceError("stimulator restarted during the session (Init received): its "
                                          "stimulation state is lost")
                    elif p.command in (sm.STOP_CHANNEL_LIST_MODE_ACK, sm.INIT_CHANNEL_LIST_MODE_ACK):
                        self._expect_ok(p)
                    else:
                        self._check_unsolicited(p)
                if self._unacked and now - self._unacked[0][1] > self.ack_timeout_s:
                    raise DeviceError(f"stimulator: an update was not acknowledged within "
                                      f"{self.ack_timeout_s * 1e3:.0f} ms")
            except DeviceError as exc:
                error = error or exc
        return self._finish_read(out, error)

    def _samples(self, t_s: float, now: float) -> list[Sample]:
        device: dict[str, float] = {}
        for (m, s, _ch), (c, w) in zip(self.muscles, self.delivered):
            device[f"{m}_{s}_ma"] = float(c)
            device[f"{m}_{s}_us"] = float(w)
        return [Sample(stream, self.arrival.session_time(stream, now, t_s, now), map_values(maps, device))
                for stream, maps in self.streams.items()]

    def safe(self) -> None:
        """Zero current on every channel, at once (module docstring); never raises."""
        with self._lock:
            self._cmd = {k: 0.0 for k in self._cmd}
            if not self._open:
                return
            zeros = tuple((0, 0) for _ in self.muscles)
            try:
                self._send(sm.START_CHANNEL_LIST_MODE, sm.update_data(zeros))
                self._unacked.append((zeros, self.arrival.now()))
                self._last_sent, self._last_sent_at = zeros, self.arrival.now()
            except Exception:  # noqa: BLE001  safe() must not raise; the device's own watchdog is the last line
                pass

    def stop(self) -> None:
        with self._lock:
            self.safe()
            if self._open:
                try:
                    self._send(sm.STOP_CHANNEL_LIST_MODE)
                except DeviceError:
                    pass
            self._running = False
            self._open = False
            self.transport.close()


def _limits(config: StationConfig, kind_info: StationInfo, patient: Mapping[str, Any],
            muscle: str, side: str) -> tuple[float, float]:
    """The smallest current and pulse-width maxima of every source (module docstring)."""
    opts = config.options
    out = []
    for actuator, opt, pkey, dev in ((current_actuator(muscle, side), "max_current_ma", "stim_max_current_ma",
                                      sm.MAX_CURRENT_MA),
                                     (pulse_width_actuator(muscle, side), "max_pulse_width_us",
                                      "stim_max_pulse_width_us", sm.MAX_PULSE_WIDTH_US)):
        caps = [float(dev), kind_info.actuator(actuator).high]
        caps += [lim.high for lim in config.limits if lim.actuator == actuator]
        for source in (opts.get(opt), patient.get(pkey)):
            if source is not None:
                caps.append(float(source))
        out.append(min(caps))
    return out[0], out[1]


def make_sciencemode_station(config: StationConfig, kind_info: StationInfo, patient: Mapping[str, Any], *,
                             transport: SerialTransport | None = None, clock: Callable[[], float] | None = None,
                             sleep: Callable[[float], None] = time.sleep) -> Any:
    """The ``sciencemode`` driver's factory: ``options.port`` (e.g. ``/dev/ttyUSB0``), optional ``channels``,
    ``frequency_hz``, ``max_current_ma``, ``max_pulse_width_us``, ``init_timeout_s``, ``ack_timeout_s``,
    ``min_update_interval_s``, ``keepalive_s``, ``device_name``, ``rest_driver``, ``rest_options``."""
    opts = config.options
    label = device_label(config, DRIVER)
    mapping = {**DEFAULT_CHANNELS, **{str(k): int(v) for k, v in dict(opts.get("channels") or {}).items()}}
    stim_names = {a.name for a in kind_info.actuators}
    muscles = [(m, s, mapping[f"{m}_{s}"]) for m, s in channels()
               if f"{m}_{s}" in mapping and current_actuator(m, s) in stim_names
               and pulse_width_actuator(m, s) in stim_names]
    act_defaults = {n: ActuatorMap(n, n) for m, s, _ in muscles
                    for n in (current_actuator(m, s), pulse_width_actuator(m, s))}
    actuators = resolve_actuators(config, kind_info, label, act_defaults, frozenset(act_defaults))
    muscles = [(m, s, ch) for m, s, ch in muscles if current_actuator(m, s) in actuators]
    dev_channels = {f"{m}_{s}_{u}" for m, s, _ in muscles for u in ("ma", "us")}
    streams = resolve_streams(config, kind_info, label, {n: ChannelMap(n, n) for n in dev_channels},
                              frozenset(dev_channels))
    if not muscles:
        raise StationUnavailable(f"station {config.name!r}: kind {kind_info.name!r} has no stimulation actuator "
                                 "the sciencemode driver can serve")
    limits = {(m, s): _limits(config, kind_info, patient, m, s) for m, s, _ in muscles}
    if transport is None:
        port = opts.get("port")
        if not port:
            raise StationUnavailable(f"station {config.name!r}: the sciencemode driver needs options.port")
        transport = PySerialTransport(str(port))
    info = part_info(kind_info, DRIVER, tuple(streams), tuple(actuators), config)
    part = ScienceModeStation(
        info, transport, muscles, limits, streams,
        frequency_hz=float(opts.get("frequency_hz", STIM_FREQUENCY_HZ)),
        init_timeout_s=float(opts.get("init_timeout_s", 3.0)), ack_timeout_s=float(opts.get("ack_timeout_s", 0.25)),
        min_update_interval_s=float(opts.get("min_update_interval_s", MIN_UPDATE_INTERVAL_S)),
        keepalive_s=float(opts.get("keepalive_s", 0.5)), clock=clock, sleep=sleep)
    return compose_with_rest(config, kind_info, patient, part, DRIVER)

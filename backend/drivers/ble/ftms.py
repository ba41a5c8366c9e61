"""The FTMS adapter: a treadmill or an indoor bike / ergometer over Bluetooth as (part of) a station.

**What it serves.**  ``options.machine`` is ``treadmill`` or ``indoor_bike``.  The data characteristic
(Treadmill Data 0x2ACD, Indoor Bike Data 0x2AD2; :mod:`backend.drivers.ble.ftms_codec`) is one device stream
whose channels are the table's fields (``speed_kmh``, ``power_w``, ``cadence_rpm``, ...) plus the targets the
machine reports in its status (``target_speed_kmh``, ``target_power_w``, ``target_inclination_pct``).  Kind
streams and actuators are mapped through the station's bindings (``device_name`` ``ftms``), or by default:

* stream ``work_rate`` (channel ``work_rate_w``) <- ``power_w`` (the ergometer's instantaneous power: the work
  rate of the VO2 protocols when they run on a cycle ergometer instead of the gait orthosis);
* actuator ``gait_speed_m_s`` -> Set Target Speed (km/h = 3.6 m/s), treadmill only;
* actuator ``target_work_rate_w`` -> Set Target Power (W), indoor bike only;
* actuator ``incline_pct`` -> Set Target Inclination (%), treadmill only (no kind has one today).

Everything else of the kind goes to ``options.rest_driver`` (:mod:`backend.drivers.adapter_parts`).

**A record split over notifications** (More Data set) is merged: the fields are gathered until the
notification with More Data clear, then one sample is emitted.  A machine that never clears More Data still
gives a sample per record: a field arriving a second time closes the record before it.

**Control point state machine** (:class:`FtmsControl`).  One request is outstanding at a time (the server
answers each with an indication ``0x80, op, result``); later requests wait, and a newer target replaces a
waiting one of the same op code (the newest command wins, nothing piles up).  ``start`` requests control and
waits for its success.  The first command above an actuator's safe value sends Start or Resume, then its
target; commands all at their safe values pause the machine (Stop or Pause, pause) rather than send a target
of 0, which many machines refuse below their minimum speed.  A refusal (any result but Success), a response
to another request than the one outstanding, no response within ``options.response_timeout_s`` (5 s), a
Control Permission Lost, Reset, Stopped by Safety Key or Stopped by the User status is a ``DeviceError``: the
runner then makes the station safe and faults the session.

**safe()** writes Stop or Pause (stop) at once, bypassing the queue, from any thread and any state; it never
raises.  The responses to the requests it overtook (earlier Stops included) come first, in order, and are
ignored.  **A silent machine** gives no samples: the
runner's watchdog sees the stream absent.
"""

from __future__ import annotations

import math
import queue
import threading
from collections import OrderedDict, deque
from typing import Any, Callable, Mapping, Sequence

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
from backend.drivers.ble import ftms_codec as fc
from backend.drivers.ble.transport import BleakTransport, BleTransport, uuid16

DRIVER = "ftms"
#: the rate FTMS machines notify their data at ("typically once per second"; ``options.rate_hz`` or a binding's
#: ``nominal_rate_hz`` overrides it)
DATA_RATE_HZ = 1.0
DEFAULT_STREAMS = {"work_rate_w": ChannelMap("work_rate_w", "power_w")}
#: kind actuator -> (device target, scale) per machine
DEFAULT_ACTUATORS: dict[str, dict[str, ActuatorMap]] = {
    "treadmill": {"gait_speed_m_s": ActuatorMap("gait_speed_m_s", "target_speed_kmh", 3.6),
                  "incline_pct": ActuatorMap("incline_pct", "target_inclination_pct", 1.0)},
    "indoor_bike": {"target_work_rate_w": ActuatorMap("target_work_rate_w", "target_power_w", 1.0)},
}
TARGET_OPS: dict[str, int] = {"target_speed_kmh": fc.SET_TARGET_SPEED,
                              "target_inclination_pct": fc.SET_TARGET_INCLINATION,
                              "target_power_w": fc.SET_TARGET_POWER}
MACHINE_TARGETS = {"treadmill": ("target_speed_kmh", "target_inclination_pct"), "indoor_bike": ("target_power_w",)}
#: the field's range of each target, in its unit (the adapter clamps before it encodes)
TARGET_RANGE = {"target_speed_kmh": (0.0, 655.35), "target_inclination_pct": (-3276.8, 3276.7),
                "target_power_w": (-32768.0, 32767.0)}
TARGET_RESOLUTION = {"target_speed_kmh": 0.01, "target_inclination_pct": 0.1, "target_power_w": 1.0}


class FtmsControl:
    """The client side of the control point (module docstring): ``send(frame)`` writes the control point."""

    def __init__(self, send: Callable[[bytes], None], clock: Callable[[], float], timeout_s: float) -> None:
        self._send = send
        self._clock = clock
        self.timeout_s = timeout_s
        self.outstanding: tuple[int, float] | None = None
        self.pending: OrderedDict[int, bytes] = OrderedDict()
        self.has_control = False
        self.running = False
        #: after safe(): the op codes of the requests it overtook, whose responses come first (in order) and are
        #: ignored, whatever their result
        self.overtaken: deque[int] = deque()
        self.acknowledged: dict[int, bytes] = {}
        self._sent_frame: dict[int, bytes] = {}

    def submit(self, frame: bytes) -> None:
        """Queue a request (a waiting request of the same op code is replaced); send it if none is outstanding."""
        op = frame[0]
        self.pending[op] = frame
        self._next()

    def _next(self) -> None:
        if self.outstanding is not None or not self.pending:
            return
        op, frame = self.pending.popitem(last=False)
        self.outstanding = (op, self._clock())
        self._sent_frame[op] = frame
        self._send(frame)

    def on_response(self, data: bytes) -> fc.Response:
        r = fc.parse_response(data)
        if self.overtaken:  # a request that safe() overtook: answered before the Stop, in order
            self.overtaken.popleft()
            return r
        if self.outstanding is None or self.outstanding[0] != r.request_op:
            expected = "none" if self.outstanding is None else fc.OP_NAMES.get(self.outstanding[0], "?")
            raise DeviceError(f"FTMS control point: response to {r.describe()} while the outstanding request "
                              f"is {expected}")
        op = r.request_op
        self.outstanding = None
        if not r.ok:
            raise DeviceError(f"FTMS control point refused {r.describe()}")
        if op == fc.REQUEST_CONTROL:
            self.has_control = True
        elif op == fc.START_OR_RESUME:
            self.running = True
        elif op == fc.STOP_OR_PAUSE:
            self.running = False
        self.acknowledged[op] = self._sent_frame.get(op, b"")
        self._next()
        return r

    def poll(self) -> None:
        if self.outstanding is not None and self._clock() - self.outstanding[1] > self.timeout_s:
            op = self.outstanding[0]
            raise DeviceError(f"FTMS control point: no response to {fc.OP_NAMES.get(op, hex(op))} within "
                              f"{self.timeout_s:g} s")

    def emergency_stop(self) -> None:
        """safe(): forget the queue, write Stop at once (the outstanding request's response is then ignored)."""
        self.pending.clear()
        if self.outstanding is not None:
            self.overtaken.append(self.outstanding[0])
        frame = fc.encode_request(fc.STOP_OR_PAUSE, fc.STOP)
        self.outstanding = (fc.STOP_OR_PAUSE, self._clock())
        self._sent_frame[fc.STOP_OR_PAUSE] = frame
        self.running = False
        self._send(frame)


class FtmsStation(AdapterPart):
    """(Part of) a station on an FTMS machine (module docstring)."""

    def __init__(self, info: StationInfo, machine: str, transport: BleTransport,
                 streams: Mapping[str, Sequence[ChannelMap]], actuators: Mapping[str, ActuatorMap], *,
                 connect_timeout_s: float = 10.0, response_timeout_s: float = 5.0,
                 clock: Callable[[], float] | None = None) -> None:
        super().__init__(info)
        if machine not in fc.LAYOUTS:
            raise StationUnavailable(f"FTMS machine {machine!r} is not one of {sorted(fc.LAYOUTS)}")
        self.machine = machine
        self.transport = transport
        self.streams = {k: tuple(v) for k, v in streams.items()}
        self.actuators = dict(actuators)
        self.connect_timeout_s = connect_timeout_s
        self.arrival = ArrivalClock(clock) if clock is not None else ArrivalClock()
        self._lock = threading.RLock()
        self.control = FtmsControl(self._write_cp, self.arrival.now, response_timeout_s)
        self._data: queue.SimpleQueue[tuple[float, bytes]] = queue.SimpleQueue()
        self._cp: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._status: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._record: dict[str, float] = {}
        self._targets: dict[str, float] = {}  # the targets the machine reported (status)
        self._sent_targets: dict[str, float] = {}
        #: the machine's status notifications, newest last (bounded)
        self.statuses: deque[fc.Status] = deque(maxlen=256)
        self._connected = False
        self._safe_values = {a.name: a.safe_value for a in info.actuators}

    # -- transport ------------------------------------------------------------------------------------------------
    def _write_cp(self, frame: bytes) -> None:
        self.transport.write(uuid16(fc.CONTROL_POINT), frame)

    def _on_data(self, data: bytes) -> None:
        self._data.put((self.arrival.now(), data))

    # -- Station ---------------------------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        """Connect, subscribe, request control and wait for it (``DeviceError`` on refusal or timeout)."""
        data_uuid = uuid16(fc.LAYOUTS[self.machine][0])
        self.transport.connect(self.connect_timeout_s)
        self._connected = True
        self.transport.subscribe(data_uuid, self._on_data)
        self.transport.subscribe(uuid16(fc.MACHINE_STATUS), self._status.put)
        if self.actuators:
            self.transport.subscribe(uuid16(fc.CONTROL_POINT), self._cp.put)
            with self._lock:
                self.control.submit(fc.encode_request(fc.REQUEST_CONTROL))
            deadline = self.arrival.now() + self.control.timeout_s
            while not self.control.has_control:
                try:
                    frame = self._cp.get(timeout=max(0.0, min(0.05, deadline - self.arrival.now())))
                except queue.Empty:
                    self.transport.check()
                    with self._lock:
                        self.control.poll()
                    continue
                with self._lock:
                    self.control.on_response(frame)
        self.arrival.reset()

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        self._raise_pending()
        now = self.arrival.now()
        out: list[Sample] = []
        error: DeviceError | None = None
        try:
            self.transport.check()
            self._drain_status()
            self._drain_cp()
        except DeviceError as exc:
            error = exc
        while True:
            try:
                arrival, data = self._data.get_nowait()
            except queue.Empty:
                break
            try:
                records = self._merge(fc.parse_data(self.machine, data))
            except fc.FrameError as exc:
                error = error or exc
                continue
            for record in records:
                out.extend(self._samples(record, arrival, t_s, now))
        return self._finish_read(out, error)

    def _drain_cp(self) -> None:
        """Process the control point's indications, then check the outstanding request's time-out."""
        with self._lock:
            while True:
                try:
                    frame = self._cp.get_nowait()
                except queue.Empty:
                    break
                self.control.on_response(frame)
            self.control.poll()

    def _drain_status(self) -> None:
        while True:
            try:
                data = self._status.get_nowait()
            except queue.Empty:
                return
            st = fc.parse_status(data)
            self.statuses.append(st)
            if st.op in fc.STATUS_TARGET_CHANNEL and st.value is not None:
                self._targets[fc.STATUS_TARGET_CHANNEL[st.op]] = st.value
            elif st.op == fc.STATUS_STOPPED_BY_SAFETY_KEY:
                raise DeviceError(f"FTMS {self.machine} stopped by its safety key")
            elif st.op == fc.STATUS_STOPPED_BY_USER:
                how = "paused" if st.value == fc.PAUSE else "stopped"
                raise DeviceError(f"FTMS {self.machine} {how} by the user at the machine")
            elif st.op in (fc.STATUS_CONTROL_LOST, fc.STATUS_RESET):
                self.control.has_control = False
                raise DeviceError(f"FTMS {self.machine}: {st.name} (the adapter no longer controls it)")

    def _merge(self, frame: fc.DataFrame) -> list[dict[str, float]]:
        """Gather a split record (module docstring): the records this notification completes (0, 1 or 2)."""
        done: list[dict[str, float]] = []
        if self._record.keys() & frame.values.keys():  # a field again: the previous record is complete
            done.append(self._record)
            self._record = {}
        self._record.update(frame.values)
        if not frame.more_data:
            done.append(self._record)
            self._record = {}
        return done

    def _samples(self, record: Mapping[str, float], arrival: float, t_s: float, now: float) -> list[Sample]:
        device = {**record, **self._targets}
        out = []
        for stream, maps in self.streams.items():
            values = map_values(maps, device)
            out.append(Sample(stream, self.arrival.session_time(stream, arrival, t_s, now), values))
        return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        if not self.actuators:
            return
        self._drain_cp()  # the responses that came since the last read: the next request goes out now
        with self._lock:
            targets: dict[str, float] = {}
            active = False
            for name, m in self.actuators.items():
                if name not in commands:
                    continue
                cmd = float(commands[name])
                if not math.isfinite(cmd):
                    cmd = self._safe_values.get(name, 0.0)
                if cmd != self._safe_values.get(name, 0.0):
                    active = True
                lo, hi = TARGET_RANGE[m.device_channel]
                res = TARGET_RESOLUTION[m.device_channel]
                targets[m.device_channel] = round(min(hi, max(lo, m.scale * cmd)) / res) * res
            if not targets:
                return
            if not active:
                if self.control.running:
                    self.control.submit(fc.encode_request(fc.STOP_OR_PAUSE, fc.PAUSE))
                    self.control.running = False
                    self._sent_targets.clear()
                return
            if not self.control.running:
                self.control.submit(fc.encode_request(fc.START_OR_RESUME))
                self.control.running = True
                self._sent_targets.clear()
            for dev, value in targets.items():
                if self._sent_targets.get(dev) != value:
                    self.control.submit(fc.encode_request(TARGET_OPS[dev], value))
                    self._sent_targets[dev] = value

    def safe(self) -> None:
        with self._lock:
            self._sent_targets.clear()
            if not self._connected or not self.actuators:
                return
            try:
                self.control.emergency_stop()
            except Exception:  # noqa: BLE001  safe() must never raise; the machine's own stop is the last line
                pass

    def stop(self) -> None:
        self.safe()
        self._connected = False
        self.transport.disconnect()


def make_ftms_station(config: StationConfig, kind_info: StationInfo, patient: Mapping[str, Any], *,
                      transport: BleTransport | None = None, clock: Callable[[], float] | None = None) -> Any:
    """The ``ftms`` driver's factory: ``options.address`` (the machine's BLE address), ``options.machine``
    (``treadmill`` / ``indoor_bike``), optional ``rate_hz`` (1), ``adapter``, ``connect_timeout_s``,
    ``response_timeout_s``,
    ``device_name``, ``rest_driver``, ``rest_options``."""
    opts = config.options
    machine = str(opts.get("machine", ""))
    if machine not in fc.LAYOUTS:
        raise StationUnavailable(f"station {config.name!r}: the ftms driver needs options.machine, one of "
                                 f"{sorted(fc.LAYOUTS)} (got {machine!r})")
    label = device_label(config, DRIVER)
    offered = fc.layout_channels(machine) | frozenset(fc.STATUS_TARGET_CHANNEL.values())
    streams = resolve_streams(config, kind_info, label, DEFAULT_STREAMS, offered)
    actuators = resolve_actuators(config, kind_info, label, DEFAULT_ACTUATORS[machine],
                                  frozenset(MACHINE_TARGETS[machine]))
    if transport is None:
        address = opts.get("address")
        if not address:
            raise StationUnavailable(f"station {config.name!r}: the ftms driver needs options.address")
        transport = BleakTransport(str(address), adapter=opts.get("adapter"))
    info = part_info(kind_info, DRIVER, tuple(streams), tuple(actuators), config,
                     device_rate_hz=float(opts.get("rate_hz", DATA_RATE_HZ)))
    part = FtmsStation(info, machine, transport, streams, actuators,
                       connect_timeout_s=float(opts.get("connect_timeout_s", 10.0)),
                       response_timeout_s=float(opts.get("response_timeout_s", 5.0)), clock=clock)
    return compose_with_rest(config, kind_info, patient, part, DRIVER)

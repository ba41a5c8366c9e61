"""The ScienceMode2 stimulator driver: frames built by hand from the protocol's packet structure (with an
independent CRC-8), a fake RehaStim 2 behind the serial-transport interface, and the limits applied before a
command is framed."""

from __future__ import annotations

import math
from typing import Any, Mapping

import pytest

from backend.domain.control.fes_stimulation import current_actuator, pulse_width_actuator
from backend.domain.devices import station_config
from backend.domain.devices.base import DeviceError, Sample, StationInfo
from backend.domain.devices.registry import StationUnavailable
from backend.domain.devices.station_config import ActuatorLimit, StationConfig
from backend.drivers.sciencemode import framing as sm
from backend.drivers.sciencemode.station import ScienceModeStation, limit_pulse, make_sciencemode_station
from sim_devices.composite import CompositeStation
from sim_devices.fes_trike.station import INFO as FES_TRIKE
from tests.unit.drivers.fakes import FakeClock

RESERVED = (0xF0, 0x0F, 0x81, 0x55, 0x0A)


def crc8(data: list[int]) -> int:
    """CRC-8, polynomial x^8 + x^2 + x + 1 (0x07), initial value 0: written out, not crccheck's."""
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def stuff(data: list[int]) -> list[int]:
    out: list[int] = []
    for b in data:
        out += [0x81, b ^ 0x55] if b in RESERVED else [b]
    return out


def frame(number: int, command: int, data: list[int] = (), *, crc_unstuffed: bool = False) -> bytes:  # type: ignore[assignment]
    """The packet structure: start, stuffed checksum, stuffed length, packet data (number, command, data, every
    reserved byte stuffed), stop."""
    body = stuff([number, command, *data])
    cks = crc8([number, command, *data]) if crc_unstuffed else crc8(body)
    return bytes([0xF0, 0x81, cks ^ 0x55, 0x81, len(body) ^ 0x55, *body, 0x0F])


def unframe(f: bytes) -> tuple[int, int, list[int]]:
    body = list(f[5:-1])
    out: list[int] = []
    i = 0
    while i < len(body):
        if body[i] == 0x81:
            out.append(body[i + 1] ^ 0x55)
            i += 2
        else:
            out.append(body[i])
            i += 1
    return out[0], out[1], out[2:]


def test_watchdog_and_update_frames_byte_by_byte() -> None:
    assert sm.encode(0, sm.WATCHDOG) == bytes.fromhex("f0 81 49 81 57 00 04 0f") == frame(0, 4)
    upd = sm.encode(1, sm.START_CHANNEL_LIST_MODE, sm.update_data([(15, 240)]))
    # mode 0, pulse width 240 = 0x00 0xF0, current 15 = 0x0F: both stuffed
    assert upd == frame(1, 32, [0, 0, 0xF0, 0x0F])
    assert bytes.fromhex("81 a5 81 5a") in upd
    assert sm.encode(3, sm.START_CHANNEL_LIST_MODE, sm.update_data([(60, 300), (0, 0)])) == frame(
        3, 32, [0, 1, 44, 60, 0, 0, 0, 0])


def test_channel_list_mode_initialization_data() -> None:
    # channels 1-3 and 5-7, 33.5 ms: main time (33.5 - 1) / 0.5 = 65; inter-pulse 2 ms: code 1
    assert sm.init_channel_list_mode_data([1, 2, 3, 5, 6, 7], 33.5) == [0, 0x77, 0, 1, 0, 65, 0]
    assert sm.init_channel_list_mode_data([8], 500.0) == [0, 0x80, 0, 1, 3, 230, 0]  # 998 = 3 * 256 + 230
    with pytest.raises(ValueError):
        sm.init_channel_list_mode_data([1], 5.0)
    with pytest.raises(ValueError):
        sm.init_channel_list_mode_data([9], 50.0)
    with pytest.raises(ValueError):
        sm.update_data([(0, 501)])


def test_decode_accepts_both_checksum_conventions_and_refuses_the_rest() -> None:
    ack = frame(12, 33, [0])
    assert sm.decode(ack) == sm.Packet(12, 33, b"\x00")
    stuffed = frame(12, 33, [0x0F])
    assert sm.decode(stuffed).data == b"\x0f"
    assert sm.decode(frame(12, 33, [0x0F], crc_unstuffed=True)).data == b"\x0f"
    bad_crc = bytearray(ack)
    bad_crc[2] ^= 0x01
    lone = bytes([0xF0, 0x81, crc8([1, 0x21, 0x81]) ^ 0x55, 0x81, 3 ^ 0x55, 1, 0x21, 0x81, 0x0F])
    for bad, needle in ((bytes(bad_crc), "checksum"), (ack[:-1] + b"\x00", "0xF0 to 0x0F"),
                        (ack[:1] + b"\x00" + ack[2:], "not stuffed"), (ack[:6] + ack[7:], "length|checksum"),
                        (b"\xf0\x0f", "shorter"), (lone, "stuffing byte")):
        with pytest.raises(sm.FrameError, match=needle):
            sm.decode(bad)


def test_splitter_resynchronises_and_reads_a_checksum_equal_to_the_stop_byte() -> None:
    odd = bytes.fromhex("f0 81 0f 81 57 dc 04 0f")  # packet 220's checksum is stuffed to 0x0F
    assert sm.decode(odd).number == 220
    s = sm.FrameSplitter()
    stream = frame(1, 33, [0]) + odd + frame(2, 38, [0xFE])
    got: list[bytes] = []
    for i in range(0, len(stream), 3):
        got += s.feed(stream[i:i + 3])
    assert [sm.decode(f).command for f in got] == [33, 4, 38]
    with pytest.raises(sm.FrameError, match="outside a frame"):
        s.feed(b"\x01\x02" + frame(3, 33, [0]))
    assert [sm.decode(f).number for f in s.feed(b"")] == [3]
    with pytest.raises(sm.FrameError, match="no stop byte"):
        s.feed(b"\xf0\x81" + b"\x00" * 80)


def test_packet_numbers_skip_the_reserved_bytes() -> None:
    n = sm.PacketNumbers()
    first = [n.next() for _ in range(17)]
    assert first == [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14, 16, 17, 18]
    assert not {n.next() for _ in range(600)} & set(RESERVED)
    with pytest.raises(ValueError):
        sm.encode(0x0F, sm.WATCHDOG)
    with pytest.raises(ValueError):
        sm.encode(1, 0x0A)  # GetStimulationMode: the library would XOR it without the marker


def test_limit_pulse() -> None:
    assert limit_pulse(10.7, 250.5, 40, 350) == (10, 250), "rounded down, never up"
    assert limit_pulse(200, 900, 40, 350) == (40, 350)
    assert limit_pulse(30, 15, 40, 350) == (0, 0), "narrower than 20 us: the device would widen it"
    assert limit_pulse(math.nan, 200, 40, 350) == (0, 0)
    assert limit_pulse(-3, 200, 40, 350) == (0, 0)
    assert limit_pulse(300, 800, 500, 900) == (127, 500), "the device's own range"
    for c in (-5, math.nan, math.inf, 0, 10.7, 39.99, 40, 41, 200):
        for w in (math.nan, -1, 0, 10, 19.9, 20, 250.5, 350, 351, 900):
            ci, wi = limit_pulse(c, w, 40, 350)
            assert 0 <= ci <= 40 and 0 <= wi <= 350 and (ci == 0) == (wi == 0) and (wi == 0 or wi >= 20)


class FakeRehaStim:
    """A RehaStim 2 on the serial interface: sends Init on open, acknowledges what it receives."""

    def __init__(self) -> None:
        self.outbox = bytearray()
        self.received: list[tuple[int, int, list[int]]] = []
        self.answer = True
        self.ack_result = 0
        self.fail_writes = False
        self.closed = False
        self._n = 100

    def push(self, command: int, data: list[int]) -> None:
        self._n = (self._n + 1) % 256  # its own packet numbers, reserved values included (sent stuffed)
        self.outbox += frame(self._n, command, data)

    def open(self) -> None:
        self.push(0x01, [0x01])  # Init, protocol version 1

    def write(self, data: bytes) -> None:
        if self.fail_writes:
            raise DeviceError("port gone")
        n, cmd, payload = unframe(data)
        self.received.append((n, cmd, payload))
        if self.answer and cmd in (30, 32, 34):
            self.push(cmd + 1, [self.ack_result & 0xFF])

    def read_available(self) -> bytes:
        out, self.outbox = bytes(self.outbox), bytearray()
        return out

    def close(self) -> None:
        self.closed = True


def stimulator(patient: Mapping[str, Any] | None = None, clock: FakeClock | None = None, **options: Any
               ) -> tuple[ScienceModeStation, FakeRehaStim, FakeClock]:
    dev, c = FakeRehaStim(), clock or FakeClock()
    kind = StationInfo("fes_stim", "stimulator", tuple(s for s in FES_TRIKE.streams if s.name == "stim"),
                       tuple(a for a in FES_TRIKE.actuators if a.name.startswith("stim_")))
    cfg = StationConfig(name="Stim 1", kind="fes_stim", driver="sciencemode", options=options,
                        limits=(ActuatorLimit(actuator="stim_quadriceps_left_us", low=0.0, high=300.0,
                                              safe_value=0.0),))
    s = make_sciencemode_station(cfg, kind, patient or {}, transport=dev, clock=c, sleep=lambda _s: None)
    assert isinstance(s, ScienceModeStation)
    s.start(0.0)
    return s, dev, c


def test_handshake() -> None:
    s, dev, _ = stimulator()
    assert [r[1] for r in dev.received] == [2, 30, 32]
    assert dev.received[0] == (101, 2, [0]), "InitAck with the device's packet number"
    assert dev.received[1][2] == [0, 0x77, 0, 1, 0, 65, 0]
    assert dev.received[2][2] == [0, 0, 0, 0] * 6, "the first update is all zeros"


def test_commands_are_limited_before_they_are_framed() -> None:
    s, dev, c = stimulator({"stim_max_current_ma": 40}, max_pulse_width_us=350)
    c.t += 1.0
    s.write(1.0, 0.02, {current_actuator("quadriceps", "left"): 200.0, pulse_width_actuator("quadriceps", "left"): 600,
                        current_actuator("hamstrings", "right"): 80.0,
                        pulse_width_actuator("hamstrings", "right"): 400.0})
    data = dev.received[-1][2]
    pulses = [(data[i + 3], data[i + 1] * 256 + data[i + 2]) for i in range(0, len(data), 4)]
    # channels 1, 2, 3, 5, 6, 7: left quadriceps capped by the patient (40 mA) and the station (300 us),
    # right hamstrings by the patient (40 mA) and the options (350 us)
    assert pulses == [(40, 300), (0, 0), (0, 0), (0, 0), (40, 350), (0, 0)]
    out = s.read(1.0, 0.02)
    assert out == [Sample("stim", pytest.approx(1.0),  # type: ignore[arg-type]  # approx compares equal
            {
        **{f"{m}_{side}_{u}": 0.0 for m in ("quadriceps", "hamstrings", "gluteals") for side in ("left", "right")
           for u in ("ma", "us")},
        "quadriceps_left_ma": 40.0, "quadriceps_left_us": 300.0, "hamstrings_right_ma": 40.0,
        "hamstrings_right_us": 350.0})], "the stim stream reports what the device acknowledged"


def test_silent_device_gives_no_samples_then_an_ack_timeout() -> None:
    s, dev, c = stimulator()
    dev.answer = False
    c.t += 1.0
    s.write(1.0, 0.02, {current_actuator("quadriceps", "left"): 10.0})
    assert s.read(1.0, 0.02) == []
    c.t += 0.3
    with pytest.raises(DeviceError, match="not acknowledged within 250 ms"):
        s.read(1.3, 0.02)


@pytest.mark.parametrize("command, data, needle", [
    (38, [0xFE], "electrode error"), (38, [0xFF], "emergency switch"), (3, [], "did not understand"),
    (1, [1], "restarted"), (33, [0xFE], "parameter error"),
])
def test_device_faults_are_device_errors(command: int, data: list[int], needle: str) -> None:
    s, dev, _ = stimulator()
    if command == 33:
        dev.answer = False
        s.write(1.0, 0.02, {})
    dev.push(command, data)
    with pytest.raises(DeviceError, match=needle):
        s.read(1.0, 0.02)


def test_garbage_on_the_line_is_a_device_error() -> None:
    s, dev, _ = stimulator()
    dev.outbox += b"\x13\x37"
    with pytest.raises(DeviceError, match="outside a frame"):
        s.read(1.0, 0.02)


@pytest.mark.parametrize("bad, needle", [(b"\x13\x37", "outside a frame"),
                                         (frame(7, 33, [0])[:-2] + b"\x01\x0f", "checksum")])
def test_an_ack_before_a_bad_frame_is_kept(bad: bytes, needle: str) -> None:
    s, dev, c = stimulator()
    c.t += 1.0
    s.write(1.0, 0.02, {current_actuator("quadriceps", "left"): 10.0, pulse_width_actuator("quadriceps", "left"): 100})
    dev.outbox += bad
    out = s.read(1.0, 0.02)
    assert len(out) == 1 and out[0].values["quadriceps_left_ma"] == 10.0, "the ack's delivered values"
    with pytest.raises(DeviceError, match=needle):
        s.read(1.02, 0.02)


def test_rate_limit_decrease_and_keepalive() -> None:
    s, dev, c = stimulator(min_update_interval_s=0.05, keepalive_s=0.5)
    qa, qw = current_actuator("quadriceps", "left"), pulse_width_actuator("quadriceps", "left")
    c.t += 1.0
    s.write(0.0, 0.02, {qa: 30.0, qw: 200.0})
    n = len(dev.received)
    c.t += 0.02
    s.write(0.02, 0.02, {qa: 31.0, qw: 200.0})
    assert len(dev.received) == n, "an increase waits for the update interval"
    c.t += 0.01
    s.write(0.03, 0.02, {qa: 20.0, qw: 200.0})
    assert len(dev.received) == n + 1 and dev.received[-1][2][3] == 20, "a decrease goes out at once"
    s2, dev2, c2 = stimulator(min_update_interval_s=10.0, keepalive_s=0.5)
    c2.t += 0.6
    s2.write(0.6, 0.02, {})
    assert dev2.received[-1][1] == 4, "a Watchdog keeps the device alive while updates wait"


def test_a_jittery_50_hz_loop_updates_every_tick() -> None:
    s, dev, c = stimulator()  # default options
    qa, qw = current_actuator("quadriceps", "left"), pulse_width_actuator("quadriceps", "left")
    n = len(dev.received)
    for k, dt in enumerate((0.019, 0.021, 0.0185, 0.02, 0.0195) * 4):
        c.t += dt
        s.write(0.02 * k, 0.02, {qa: 20.0 + k, qw: 200.0})
        assert len(s.read(0.02 * k, 0.02)) == 1, "every tick's ack feeds the stim stream"
    assert len(dev.received) == n + 20


def test_safe_is_immediate_and_never_raises_and_stop_ends_the_mode() -> None:
    s, dev, c = stimulator(min_update_interval_s=10.0)
    c.t += 20.0
    s.write(0.0, 0.02, {current_actuator("gluteals", "right"): 30.0, pulse_width_actuator("gluteals", "right"): 200})
    assert dev.received[-1][2][-1] == 30
    s.safe()  # inside the rate limit: still sent at once
    assert dev.received[-1][1] == 32 and dev.received[-1][2] == [0, 0, 0, 0] * 6
    s.write(0.02, 0.02, {})
    assert dev.received[-1][2] == [0, 0, 0, 0] * 6, "the commands held are zero after safe()"
    dev.fail_writes = True
    s.safe()
    dev.fail_writes = False
    s.stop()
    assert dev.received[-1][1] == 34 and dev.closed


def test_no_init_from_the_device() -> None:
    class Mute(FakeRehaStim):
        def open(self) -> None:
            pass

    kind = StationInfo("s", "s", (), tuple(a for a in FES_TRIKE.actuators if a.name.startswith("stim_")))
    s = make_sciencemode_station(StationConfig(name="S", kind="s", driver="sciencemode"), kind, {},
                                 transport=Mute(), clock=FakeClock(step=0.5), sleep=lambda _s: None)
    with pytest.raises(DeviceError, match="no Init from the device within 3 s"):
        s.start(0.0)


def test_fes_trike_needs_a_rest_driver_for_its_encoder_and_motor(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = StationConfig(name="Trike 1", kind="fes_trike", driver="sciencemode", options={"rest_driver": "fake"})
    with pytest.raises(StationUnavailable, match=r"\['crank'\].*'throttle_v'"):
        make_sciencemode_station(cfg.model_copy(update={"options": {}}), FES_TRIKE, {}, transport=FakeRehaStim())

    class Rest:
        def __init__(self, info: StationInfo) -> None:
            self.info = info
            self.safe_calls = 0

        def health(self) -> list[Any]:  # an LSL-like rest reports its own streams only
            return []

        def start(self, t_s: float) -> None: ...

        def read(self, t_s: float, period_s: float) -> list[Sample]:
            return []

        def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None: ...

        def safe(self) -> None:
            self.safe_calls += 1

        def stop(self) -> None: ...

    monkeypatch.setitem(station_config._DRIVERS, "fake", lambda c, info, p: Rest(info))  # a test-only driver
    st = make_sciencemode_station(cfg, FES_TRIKE, {}, transport=FakeRehaStim(), clock=FakeClock(),
                                  sleep=lambda _s: None)
    assert isinstance(st, CompositeStation)
    assert {s.name for s in st.info.streams} == {"crank", "stim"}
    assert {a.name for a in st.info.actuators} == {a.name for a in FES_TRIKE.actuators}
    assert [a.name for a in st.part("fes_trike").info.actuators] == ["throttle_v", "trainer_level"]
    assert getattr(st, "health", None) is None, "not the rest's health(): it would call 'stim' not connected"
    st.start(0.0)
    st.safe()
    assert st.part("fes_trike").safe_calls == 1  # type: ignore[attr-defined]


def test_adapters_are_registered_on_import() -> None:
    import backend.drivers.adapters as adapters

    assert set(adapters.ADAPTER_DRIVERS) <= set(station_config.registered_drivers())


def test_safe_from_another_thread_while_the_loop_runs() -> None:
    import threading

    s, dev, c = stimulator(min_update_interval_s=0.0)
    qa, qw = current_actuator("quadriceps", "left"), pulse_width_actuator("quadriceps", "left")
    errors: list[BaseException] = []
    stop = threading.Event()

    def hammer() -> None:
        try:
            while not stop.is_set():
                s.safe()
        except BaseException as exc:  # noqa: BLE001  collected for the assertion below
            errors.append(exc)

    th = threading.Thread(target=hammer)
    th.start()
    try:
        for k in range(300):
            c.t += 0.02
            s.write(0.02 * k, 0.02, {qa: 30.0, qw: 200.0})
            s.read(0.02 * k, 0.02)
    finally:
        stop.set()
        th.join()
    assert errors == []
    s.safe()
    assert dev.received[-1][2] == [0, 0, 0, 0] * 6

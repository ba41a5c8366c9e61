"""ScienceMode2 framing (Hasomed RehaStim 2 / RehaMove 2) on ``pysciencemode``, plus the receiving side it lacks.

Sources: Hasomed's "ScienceMode2 - Description and Protocol" (2012-12-12), as ``pysciencemode`` 1.1.5
implements it (``pysciencemode.utils.packet_construction``, ``Rehastim2Commands``, the Rehastim2 payloads and
acks) -- the protocol PDF itself could not be read here (its text is not extractable), so where the two could
differ this module follows the library that drives real devices.

Packet (section 2.2)::

    0xF0 | 0x81 | checksum ^ 0x55 | 0x81 | length ^ 0x55 | packet number | command | data ... | 0x0F

* the checksum (CRC-8, polynomial 0x07, ``crccheck.crc.Crc8``) and the data length are always stuffed
  (preceded by 0x81 and XORed with the key 0x55); ``pysciencemode`` computes both over the stuffed packet data;
* in the data, every byte equal to 0xF0, 0x0F, 0x81, 0x55 (or 0x0A, which ``pysciencemode`` also stuffs) is
  sent as 0x81 followed by the byte XOR 0x55;
* ``pysciencemode`` XORs a packet number or command equal to one of those bytes *without* the 0x81 marker, so
  :func:`encode` refuses such a packet number or command (the driver's sequence skips them: see
  :class:`PacketNumbers`); no command the driver sends is one (0x02, 0x04, 0x1E, 0x20, 0x22).

Payloads (section 4.3, byte layout of ``pysciencemode``'s Rehastim2):

* Channel List Mode Initialization (0x1E): ``low-frequency factor, channel mask, low-frequency channel mask,
  inter-pulse interval code ((ms - 1.5) * 2), main time MSB, main time LSB, group time`` with the main time
  coded ``(ms - 1) / 0.5`` (8-1025 ms) and the mask bit ``n - 1`` for channel ``n`` (1-8);
* Channel List Mode Update (StartChannelListMode, 0x20): per initialised channel in ascending order ``mode
  (0: single pulse), pulse width MSB, pulse width LSB, current (mA)`` with the pulse width in us (0-500; the
  device raises 1-19 us to 20 us);
* acks (0x1F, 0x21, 0x23): one signed result byte (0 ok; -1 transfer, -2 parameter, -3 wrong mode, -8 busy);
  Stimulation Error (0x26): one signed byte (-1 emergency switch activated or not connected, -2 electrode
  error, -3 stimulation module error); Init (0x01) from the device, answered by InitAck (0x02, data ``0``);
  Watchdog (0x04) keeps the device's stimulation alive (it stops after about 1 s without a command).

The decoder accepts the checksum and the length computed over the stuffed bytes (as ``pysciencemode`` sends
them) or over the unstuffed ones, since the device's own rule could not be checked against the PDF.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import crccheck.crc
from pysciencemode.enums import Rehastim2Commands
from pysciencemode.utils import packet_construction

from backend.domain.devices.base import DeviceError

START = 0xF0
STOP = 0x0F
STUFFING = 0x81
KEY = 0x55
RESERVED = frozenset({0xF0, 0x0F, 0x81, 0x55, 0x0A})
MAX_PACKET_BYTES = 69
BAUD_RATE = 460800

INIT = Rehastim2Commands.Init.value
INIT_ACK = Rehastim2Commands.InitAck.value
UNKNOWN_COMMAND = Rehastim2Commands.UnknownCommand.value
WATCHDOG = Rehastim2Commands.Watchdog.value
INIT_CHANNEL_LIST_MODE = Rehastim2Commands.InitChannelListMode.value
INIT_CHANNEL_LIST_MODE_ACK = Rehastim2Commands.InitChannelListModeAck.value
START_CHANNEL_LIST_MODE = Rehastim2Commands.StartChannelListMode.value
START_CHANNEL_LIST_MODE_ACK = Rehastim2Commands.StartChannelListModeAck.value
STOP_CHANNEL_LIST_MODE = Rehastim2Commands.StopChannelListMode.value
STOP_CHANNEL_LIST_MODE_ACK = Rehastim2Commands.StopChannelListModeAck.value
STIMULATION_ERROR = Rehastim2Commands.StimulationError.value

ACK_RESULTS = {0: "ok", -1: "transfer error", -2: "parameter error", -3: "wrong mode", -8: "busy"}
STIMULATION_ERRORS = {-1: "emergency switch activated or not connected", -2: "electrode error",
                      -3: "stimulation module error"}
MAX_PULSE_WIDTH_US = 500
MAX_CURRENT_MA = 127
MIN_PULSE_WIDTH_US = 20  # the device raises shorter pulses (1-19 us) to 20 us


class FrameError(DeviceError):
    """A ScienceMode frame that does not follow the protocol (framing, stuffing, checksum, length)."""


def command_name(command: int) -> str:
    try:
        return Rehastim2Commands(command).name
    except ValueError:
        return f"command 0x{command:02x}"


def encode(packet_number: int, command: int, data: Sequence[int] = ()) -> bytes:
    """A packet (module docstring), framed by ``pysciencemode.utils.packet_construction``."""
    if packet_number in RESERVED or not 0 <= packet_number <= 255:
        raise ValueError(f"packet number {packet_number} is reserved or out of range (see PacketNumbers)")
    if command in RESERVED:
        raise ValueError(f"command 0x{command:02x} would be mangled by the framing library")
    if any(not 0 <= b <= 255 for b in data):
        raise ValueError(f"data bytes must be 0-255: {list(data)}")
    return packet_construction(packet_number, Rehastim2Commands(command).name, list(data) if data else None)


class PacketNumbers:
    """The packet number sequence 0-255, skipping the reserved bytes (see the module docstring)."""

    def __init__(self) -> None:
        self._n = -1

    def next(self) -> int:
        n = (self._n + 1) % 256
        while n in RESERVED:
            n = (n + 1) % 256
        self._n = n
        return n


@dataclass(frozen=True)
class Packet:
    """A decoded packet."""

    number: int
    command: int
    data: bytes

    @property
    def name(self) -> str:
        return command_name(self.command)

    def result(self) -> int:
        """The signed first data byte (an ack's result, a stimulation error's code)."""
        if not self.data:
            raise FrameError(f"ScienceMode {self.name}: no result byte")
        return int.from_bytes(self.data[:1], "big", signed=True)


def _unstuff(raw: bytes, what: str) -> bytes:
    out = bytearray()
    i = 0
    while i < len(raw):
        b = raw[i]
        if b == STUFFING:
            if i + 1 >= len(raw):
                raise FrameError(f"{what}: stuffing byte 0x81 at the end of the packet data")
            out.append(raw[i + 1] ^ KEY)
            i += 2
            continue
        if b in (START, STOP):
            raise FrameError(f"{what}: unstuffed 0x{b:02x} inside the packet data")
        out.append(b)
        i += 1
    return bytes(out)


def decode(frame: bytes) -> Packet:
    """Decode one frame from ``0xF0`` to ``0x0F`` (``FrameError`` on any deviation from the module docstring)."""
    what = "ScienceMode frame"
    if len(frame) < 8:
        raise FrameError(f"{what}: {len(frame)} bytes ({frame.hex(' ')}), shorter than the 8 of an empty command")
    if frame[0] != START or frame[-1] != STOP:
        raise FrameError(f"{what}: does not run from 0xF0 to 0x0F ({frame.hex(' ')})")
    if frame[1] != STUFFING or frame[3] != STUFFING:
        raise FrameError(f"{what}: checksum or length not stuffed ({frame.hex(' ')})")
    checksum = frame[2] ^ KEY
    length = frame[4] ^ KEY
    raw = frame[5:-1]
    payload = _unstuff(raw, what)
    if length not in (len(raw), len(payload)):
        raise FrameError(f"{what}: length field {length}, packet data of {len(raw)} bytes ({frame.hex(' ')})")
    if checksum != crccheck.crc.Crc8.calc(raw) and (raw == payload or checksum != crccheck.crc.Crc8.calc(payload)):
        raise FrameError(f"{what}: checksum 0x{checksum:02x} does not match its data ({frame.hex(' ')})")
    if len(payload) < 2:
        raise FrameError(f"{what}: no packet number and command ({frame.hex(' ')})")
    return Packet(payload[0], payload[1], payload[2:])


class FrameSplitter:
    """Cuts the serial byte stream into frames (``feed`` returns the complete ones).

    The checksum and length bytes (positions 2 and 4) may XOR to 0x0F, so the stop byte is looked for from
    position 5 on; anything before a start byte, or a frame longer than the protocol's 69 bytes, is a
    ``FrameError`` (after which the splitter resynchronises on the next start byte).  Complete frames before
    such bytes are returned first; the error comes with the next call (``feed(b"")`` will do)."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        self._buf.extend(data)
        frames: list[bytes] = []
        while self._buf:
            if self._buf[0] != START:
                if frames:
                    break  # the frames before the junk first; the next feed (even empty) reports it
                j = self._buf.find(bytes((START,)))
                junk = bytes(self._buf[: j if j >= 0 else len(self._buf)])
                del self._buf[: len(junk)]
                raise FrameError(f"ScienceMode stream: {len(junk)} byte(s) outside a frame ({junk[:16].hex(' ')})")
            stop = self._buf.find(bytes((STOP,)), 5)
            if stop < 0:
                if len(self._buf) > MAX_PACKET_BYTES:
                    junk = bytes(self._buf[:MAX_PACKET_BYTES])
                    del self._buf[:1]
                    raise FrameError(f"ScienceMode stream: no stop byte within {MAX_PACKET_BYTES} bytes "
                                     f"({junk[:16].hex(' ')} ...)")
                break
            frames.append(bytes(self._buf[: stop + 1]))
            del self._buf[: stop + 1]
        return frames


# -- payloads ------------------------------------------------------------------------------------------------------
def channel_mask(channels: Sequence[int]) -> int:
    """The channel bit mask (bit ``n - 1`` for channel ``n``, 1-8)."""
    mask = 0
    for n in channels:
        if not 1 <= n <= 8:
            raise ValueError(f"ScienceMode2 channel {n} is not 1-8")
        mask |= 1 << (n - 1)
    return mask


def init_channel_list_mode_data(channels: Sequence[int], main_interval_ms: float, *,
                                inter_pulse_interval_ms: float = 2.0, group_time_code: int = 0,
                                low_frequency_factor: int = 0, low_frequency_channels: Sequence[int] = ()
                                ) -> list[int]:
    """The data of Channel List Mode Initialization (module docstring)."""
    main = round((main_interval_ms - 1.0) / 0.5)
    if not 14 <= main <= 2048:  # 8-1025 ms
        raise ValueError(f"main stimulation interval {main_interval_ms} ms is outside 8-1025 ms")
    ipi = round((inter_pulse_interval_ms - 1.5) * 2)
    if not 1 <= ipi <= 255:
        raise ValueError(f"inter-pulse interval {inter_pulse_interval_ms} ms is outside 2-129 ms")
    if not 0 <= low_frequency_factor <= 7:
        raise ValueError("low-frequency factor must be 0-7")
    return [low_frequency_factor, channel_mask(channels), channel_mask(low_frequency_channels), ipi,
            main >> 8, main & 0xFF, group_time_code]


def update_data(pulses: Sequence[tuple[int, int]]) -> list[int]:
    """The data of Channel List Mode Update: ``(current mA, pulse width us)`` per initialised channel, ascending.

    The values must already be limited (:func:`backend.drivers.sciencemode.station.limit_pulse`); out of the
    device's range is a ``ValueError`` here, never a wrapped byte."""
    out: list[int] = []
    for current, width in pulses:
        if not 0 <= width <= MAX_PULSE_WIDTH_US or not 0 <= current <= MAX_CURRENT_MA:
            raise ValueError(f"pulse ({current} mA, {width} us) is outside the device's 0-{MAX_CURRENT_MA} mA, "
                             f"0-{MAX_PULSE_WIDTH_US} us")
        out += [0, width >> 8, width & 0xFF, current]
    return out

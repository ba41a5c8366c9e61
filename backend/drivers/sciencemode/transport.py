"""The serial link of the ScienceMode driver: an interface, and its implementation on ``pyserial``.

The driver takes a :class:`SerialTransport` (open, write bytes, read what has arrived without waiting, close);
:class:`PySerialTransport` is the RehaStim 2's USB serial port at 460800 baud, 8 data bits, even parity, one
stop bit (the settings ``pysciencemode`` opens it with).  The tests inject a fake that plays the device,
and run this class on pyserial's ``loop://`` loopback; it is untested on a real port (docs/device_adapters.md).
"""

from __future__ import annotations

from typing import Any, Protocol

from backend.domain.devices.base import DeviceError
from backend.drivers.sciencemode.framing import BAUD_RATE


class SerialTransport(Protocol):
    def open(self) -> None:
        """Open the port (``DeviceError`` if it cannot be opened)."""

    def write(self, data: bytes) -> None:
        """Write ``data`` (``DeviceError`` on failure)."""

    def read_available(self) -> bytes:
        """The bytes received since the last call, without waiting (empty when none)."""

    def close(self) -> None:
        """Close; callable repeatedly and when never opened."""


class PySerialTransport:
    """:class:`SerialTransport` on a ``pyserial`` port (``/dev/ttyUSB0``, or any ``serial_for_url`` URL: the
    tests use ``loop://``, pyserial's loopback, which returns what was written)."""

    def __init__(self, port: str) -> None:
        self.port = port
        self._serial: Any = None

    def open(self) -> None:
        import serial  # pyserial; imported here so that the tests never touch a port

        try:
            self._serial = serial.serial_for_url(self.port, BAUD_RATE, bytesize=serial.EIGHTBITS,
                                                 parity=serial.PARITY_EVEN, stopbits=serial.STOPBITS_ONE, timeout=0,
                                                 write_timeout=0.05)
        except (serial.SerialException, OSError) as exc:
            raise DeviceError(f"stimulator port {self.port} cannot be opened: {exc}") from exc

    def write(self, data: bytes) -> None:
        if self._serial is None:
            raise DeviceError(f"stimulator port {self.port} is not open")
        try:
            self._serial.write(data)
        except Exception as exc:  # pyserial raises SerialException, SerialTimeoutException or OSError
            raise DeviceError(f"stimulator port {self.port}: write failed: {exc}") from exc

    def read_available(self) -> bytes:
        if self._serial is None:
            return b""
        try:
            n = self._serial.in_waiting
            return bytes(self._serial.read(n)) if n else b""
        except Exception as exc:  # as in write
            raise DeviceError(f"stimulator port {self.port}: read failed: {exc}") from exc

    def close(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            finally:
                self._serial = None

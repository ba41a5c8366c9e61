"""The real transports without hardware: ``PySerialTransport`` on pyserial's ``loop://`` loopback, and
``BleakTransport``'s thread bridge with a stand-in for ``bleak.BleakClient``'s public methods (connect,
start_notify, write_gatt_char, disconnect), so that its own code runs: the event-loop thread, the non-blocking
write, a failed write and a disconnection surfacing as ``DeviceError`` on ``check``."""

from __future__ import annotations

import time
from typing import Any, Callable

import bleak
import pytest

from backend.domain.devices.base import DeviceError
from backend.drivers.ble.transport import BleakTransport, uuid16
from backend.drivers.sciencemode import framing as sm
from backend.drivers.sciencemode.transport import PySerialTransport


def test_pyserial_transport_on_the_loopback() -> None:
    t = PySerialTransport("loop://")
    assert t.read_available() == b"", "not open: nothing"
    with pytest.raises(DeviceError, match="not open"):
        t.write(b"x")
    t.open()
    frame = sm.encode(1, sm.WATCHDOG)
    t.write(frame)
    assert sm.FrameSplitter().feed(t.read_available()) == [frame]
    assert t.read_available() == b""
    t.close()
    t.close()


def test_pyserial_transport_refuses_a_missing_port() -> None:
    with pytest.raises(DeviceError, match="cannot be opened"):
        PySerialTransport("/dev/does-not-exist-rehabloop").open()


class FakeClient:
    """Stands in for ``bleak.BleakClient`` (its constructor and four coroutines)."""

    last: "FakeClient | None" = None
    refuse_connect = False

    def __init__(self, address: str, *, timeout: float, disconnected_callback: Callable[[Any], None],
                 **kw: Any) -> None:
        self.address = address
        self.disconnected_callback = disconnected_callback
        self.handlers: dict[str, Callable[[Any, bytearray], None]] = {}
        self.written: list[tuple[str, bytes, bool]] = []
        self.disconnected = False
        FakeClient.last = self

    async def connect(self) -> None:
        if FakeClient.refuse_connect:
            raise TimeoutError("device not advertising")

    async def start_notify(self, uuid: str, handler: Callable[[Any, bytearray], None]) -> None:
        self.handlers[uuid] = handler

    async def write_gatt_char(self, uuid: str, data: bytes, response: bool) -> None:
        if uuid == "bad":
            raise RuntimeError("GATT write not permitted")
        self.written.append((uuid, bytes(data), response))

    async def disconnect(self) -> None:
        self.disconnected = True


def until(cond: Callable[[], bool]) -> None:
    deadline = time.monotonic() + 5.0
    while not cond():
        assert time.monotonic() < deadline
        time.sleep(0.001)


def test_bleak_transport_bridge(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bleak, "BleakClient", FakeClient)
    FakeClient.refuse_connect = False
    t = BleakTransport("AA:BB:CC:DD:EE:FF")
    t.connect(1.0)
    client = FakeClient.last
    assert client is not None and client.address == "AA:BB:CC:DD:EE:FF"
    got: list[bytes] = []
    t.subscribe(uuid16(0x2A37), got.append)
    client.handlers[uuid16(0x2A37)](None, bytearray(b"\x00\x48"))
    assert got == [b"\x00\x48"]
    t.write(uuid16(0x2AD9), b"\x00")
    until(lambda: bool(client.written))
    assert client.written == [(uuid16(0x2AD9), b"\x00", True)]
    t.check()
    t.write("bad", b"\x07")
    deadline = time.monotonic() + 5.0
    with pytest.raises(DeviceError, match="GATT write not permitted"):
        while True:
            t.check()
            assert time.monotonic() < deadline
            time.sleep(0.001)
    client.disconnected_callback(client)
    with pytest.raises(DeviceError, match="disconnected"):
        t.check()
    t.disconnect()
    assert client.disconnected
    t.disconnect()


def test_bleak_transport_unreachable_device(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bleak, "BleakClient", FakeClient)
    FakeClient.refuse_connect = True
    t = BleakTransport("AA:BB:CC:DD:EE:FF")
    try:
        with pytest.raises(DeviceError, match="not reached: device not advertising"):
            t.connect(1.0)
    finally:
        FakeClient.refuse_connect = False
        t.disconnect()

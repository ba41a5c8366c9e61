"""The BLE transport the FTMS and Heart Rate adapters use: an interface, and its implementation on ``bleak``.

The adapters never touch ``bleak``: they take a :class:`BleTransport` (connect, subscribe to a characteristic's
notifications or indications, write a characteristic, disconnect).  :class:`BleakTransport` implements it with
``bleak.BleakClient`` on an asyncio loop of its own thread, so the synchronous control loop is never blocked by
the radio: ``write`` hands the GATT write to that loop and returns; a write that fails, or a disconnection, is
kept and raised as ``DeviceError`` by :meth:`BleakTransport.check` (the adapters call it on every ``read``).
The tests inject a fake transport that feeds the specification's byte frames.

No radio exists on the development machine: :class:`BleakTransport` is untested there (docs/device_adapters.md).
"""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import Future
from typing import Any, Callable, Protocol

from backend.domain.devices.base import DeviceError

BASE_UUID = "0000{:04x}-0000-1000-8000-00805f9b34fb"


def uuid16(short: int) -> str:
    """The 128-bit UUID of a Bluetooth SIG 16-bit UUID (``0x2ACD`` -> ``00002acd-0000-1000-8000-00805f9b34fb``)."""
    return BASE_UUID.format(short)


class BleTransport(Protocol):
    """What an adapter needs from a BLE link (one connected peripheral)."""

    def connect(self, timeout_s: float) -> None:
        """Connect (raise ``DeviceError`` when the device is not reached within ``timeout_s``)."""

    def subscribe(self, uuid: str, callback: Callable[[bytes], None]) -> None:
        """Enable notifications or indications of ``uuid``; ``callback(value)`` runs on the transport's thread."""

    def write(self, uuid: str, data: bytes) -> None:
        """Write ``data`` to ``uuid`` (with response); must not block the caller for the radio round trip."""

    def check(self) -> None:
        """Raise ``DeviceError`` if the link was lost or a write failed since the last call."""

    def disconnect(self) -> None:
        """Disconnect; callable repeatedly and when never connected."""


class BleakTransport:
    """:class:`BleTransport` on ``bleak`` (BlueZ on Linux), for the device at ``address`` (MAC or platform id)."""

    def __init__(self, address: str, *, adapter: str | None = None) -> None:
        self.address = address
        self.adapter = adapter
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._client: Any = None
        self._error: str | None = None
        self._lock = threading.Lock()

    def _run(self, coro: Any, timeout_s: float | None) -> Any:
        assert self._loop is not None
        fut = asyncio.run_coroutine_threadsafe(coro, self._loop)
        return fut.result(timeout_s) if timeout_s is not None else fut

    def _fail(self, message: str) -> None:
        with self._lock:
            if self._error is None:
                self._error = message

    def connect(self, timeout_s: float) -> None:
        from bleak import BleakClient  # imported here: the domain and the tests never need the radio stack

        if self._loop is None:
            self._loop = asyncio.new_event_loop()
            self._thread = threading.Thread(target=self._loop.run_forever, name=f"ble-{self.address}", daemon=True)
            self._thread.start()
        kwargs: dict[str, Any] = {"timeout": timeout_s,
                                  "disconnected_callback": lambda _c: self._fail(f"BLE device {self.address} "
                                                                                 "disconnected")}
        if self.adapter:
            kwargs["adapter"] = self.adapter
        self._client = BleakClient(self.address, **kwargs)
        try:
            self._run(self._client.connect(), timeout_s + 1.0)
        except Exception as exc:  # bleak raises several types (BleakError, TimeoutError, D-Bus errors)
            raise DeviceError(f"BLE device {self.address} not reached: {exc}") from exc

    def subscribe(self, uuid: str, callback: Callable[[bytes], None]) -> None:
        def handler(_char: Any, data: bytearray) -> None:
            callback(bytes(data))

        try:
            self._run(self._client.start_notify(uuid, handler), 5.0)
        except Exception as exc:  # as in connect
            raise DeviceError(f"BLE device {self.address}: cannot subscribe to {uuid}: {exc}") from exc

    def write(self, uuid: str, data: bytes) -> None:
        if self._client is None:
            raise DeviceError(f"BLE device {self.address} is not connected")
        fut: Future[Any] = self._run(self._client.write_gatt_char(uuid, data, response=True), None)

        def done(f: Future[Any]) -> None:
            if f.exception() is not None:
                self._fail(f"BLE write to {uuid} failed: {f.exception()}")

        fut.add_done_callback(done)

    def check(self) -> None:
        with self._lock:
            error, self._error = self._error, None
        if error is not None:
            raise DeviceError(error)

    def disconnect(self) -> None:
        if self._client is not None and self._loop is not None:
            try:
                self._run(self._client.disconnect(), 5.0)
            except Exception:  # noqa: BLE001  disconnecting a lost link may fail in many ways; nothing to do
                pass
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            if self._thread is not None:
                self._thread.join(timeout=5.0)
            self._loop = None
            self._thread = None
        self._client = None

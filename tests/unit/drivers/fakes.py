"""Test doubles for the device adapters: a fake clock and a fake BLE link that feeds specification frames.

They implement the adapters' transport interfaces (``BleTransport``), not bleak's internals."""

from __future__ import annotations

from typing import Callable

from backend.domain.devices.base import DeviceError
from backend.drivers.ble.transport import uuid16


class FakeClock:
    """A monotonic clock the test moves; ``step`` is added on every call (0: frozen)."""

    def __init__(self, t: float = 100.0, step: float = 0.0) -> None:
        self.t = t
        self.step = step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


class FakeBle:
    """A connected peripheral: ``notify(0x2AD2, frame)`` plays a notification; ``writes`` records writes;
    ``respond(transport, uuid, data)`` (optional) answers each write, e.g. with a control-point indication."""

    def __init__(self, respond: Callable[["FakeBle", str, bytes], None] | None = None) -> None:
        self.subs: dict[str, Callable[[bytes], None]] = {}
        self.writes: list[tuple[str, bytes]] = []
        self.respond = respond
        self.connected = False
        self.error: str | None = None
        self.fail_writes = False

    def connect(self, timeout_s: float) -> None:
        self.connected = True

    def subscribe(self, uuid: str, callback: Callable[[bytes], None]) -> None:
        self.subs[uuid] = callback

    def write(self, uuid: str, data: bytes) -> None:
        if self.fail_writes:
            raise DeviceError("radio gone")
        self.writes.append((uuid, data))
        if self.respond is not None:
            self.respond(self, uuid, data)

    def check(self) -> None:
        if self.error is not None:
            err, self.error = self.error, None
            raise DeviceError(err)

    def disconnect(self) -> None:
        self.connected = False

    def notify(self, short: int, data: bytes) -> None:
        self.subs[uuid16(short)](data)

    def cp_writes(self) -> list[bytes]:
        return [d for u, d in self.writes if u == uuid16(0x2AD9)]


def ftms_accept_all(t: FakeBle, uuid: str, data: bytes) -> None:
    """A machine that grants every control-point request at once (indication 0x80, op, 0x01)."""
    if uuid == uuid16(0x2AD9):
        t.notify(0x2AD9, bytes((0x80, data[0], 0x01)))

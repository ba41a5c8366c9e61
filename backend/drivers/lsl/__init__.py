"""The Lab Streaming Layer driver (``driver: lsl``): device apps on this machine behind the Station Protocol.

Importing this package registers the driver's factory and its connection check with
``backend.domain.devices.station_config`` (``register_driver("lsl", ...)``, ``register_probe("lsl", ...)``).
pylsl is imported only through :mod:`backend.drivers.lsl._pylsl` (the loopback-only configuration).
The device app contract is ``docs/device_apps.md``; ``rehabloop device-emulator`` is a device app.
"""

from __future__ import annotations

from backend.domain.devices.station_config import register_driver, register_probe
from backend.drivers.lsl.station import make_lsl_station, probe

register_driver("lsl", make_lsl_station)
register_probe("lsl", probe)

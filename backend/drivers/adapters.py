"""Importing this module registers every device adapter (``ftms``, ``hrs``, ``sciencemode``) with
``backend.domain.devices.station_config.register_driver``: the one import the service needs for them."""

import backend.drivers.ble  # registers ftms and hrs
import backend.drivers.sciencemode  # noqa: F401  registers sciencemode

ADAPTER_DRIVERS = ("ftms", "hrs", "sciencemode")

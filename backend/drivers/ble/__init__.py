"""Bluetooth Low Energy adapters: FTMS treadmills and ergometers (``ftms``) and Heart Rate Service belts
(``hrs``), registered as station drivers when this package is imported (docs/device_adapters.md)."""

from backend.domain.devices.station_config import register_driver
from backend.drivers.ble.ftms import make_ftms_station
from backend.drivers.ble.hrs import make_hrs_station

register_driver("ftms", make_ftms_station)
register_driver("hrs", make_hrs_station)

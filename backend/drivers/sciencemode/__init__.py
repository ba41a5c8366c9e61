"""The ScienceMode2 stimulator driver (Hasomed RehaStim 2), registered as station driver ``sciencemode`` when
this package is imported (docs/device_adapters.md)."""

from backend.domain.devices.station_config import register_driver
from backend.drivers.sciencemode.station import make_sciencemode_station

register_driver("sciencemode", make_sciencemode_station)

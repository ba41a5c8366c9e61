"""Real device drivers behind the Station Protocol (``backend.domain.devices.base``).

Each driver registers its factory with ``backend.domain.devices.station_config.register_driver`` when its
package is imported (``lsl``: :mod:`backend.drivers.lsl`).
"""

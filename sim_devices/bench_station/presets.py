"""Bench presets: the sensors at rest, for device_check."""

from __future__ import annotations

from sim_devices.bench_station.station import BenchStation
from sim_devices.presets import Preset, register

register(
    Preset(
        id="bench",
        title="Sensor test bench at rest (2 load cells, 4 markers)",
        protocols=("device_check",),
        station="bench",
        make_station=lambda seed, patient: BenchStation(seed),
        description="Rope load cells with a random tare offset and drift; static markers with 0.5 mm RMS noise.",
    )
)

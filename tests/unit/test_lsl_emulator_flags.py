"""``rehabloop device-emulator``'s fault flags: parsed, and refused when they name what the kind does not have."""

from __future__ import annotations

import pytest

from backend.cli import build_parser
from sim_devices.emulator import DeviceEmulator
from sim_devices.emulator_faults import EmulatorFaults, faults_from_args


def test_flags_parse_into_faults() -> None:
    args = build_parser().parse_args(["device-emulator", "bench", "--preset", "bench", "--drop", "mocap", "--stall",
                                      "300", "--clock-jump", "-1.5", "--wrong-rate", "load_cells=0.8",
                                      "--wrong-unit", "load_cells.left_force_lb=N", "--fault-at", "2"])
    f = faults_from_args(args)
    assert (f.drop, f.stall_ms, f.clock_jump_s, f.rate_factor, f.unit, f.fault_at_s) == (
        {"mocap"}, 300.0, -1.5, {"load_cells": 0.8}, {("load_cells", "left_force_lb"): "N"}, 2.0)
    assert f.timed


@pytest.mark.parametrize("faults, message", [
    (EmulatorFaults(drop={"rope"}), "has no stream rope"),
    (EmulatorFaults(unit={("load_cells", "left"): "N"}), "has no channel 'left'"),
])
def test_flags_naming_nothing_are_refused(faults: EmulatorFaults, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DeviceEmulator("bench", "bench", 1, faults=faults)


def test_a_preset_of_another_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="is a 'bench' station, not 'lokomat'"):
        DeviceEmulator("lokomat", "bench", 1)

"""The protocol and preset registries fail loudly on a module that does not import (issue 12, item 7)."""

from __future__ import annotations

import pytest

from backend.domain.protocols.registry import BUILTIN, default_registry
from sim_devices import presets


def test_every_builtin_protocol_is_registered() -> None:
    reg = default_registry()
    assert sorted(reg.protocols) == sorted(
        {"device_check", "aba_gait", "max_effort", "set", "iet", "vo2_identification", "vo2_control",
         "fes_identification", "fes_cadence", "sckafo_walk"})
    assert len(reg.protocols) == len(BUILTIN)


def test_a_misspelt_protocol_module_fails_loudly() -> None:
    with pytest.raises(ModuleNotFoundError):
        default_registry((*BUILTIN, ("backend.domain.protocols.aba_giat", "AbaGait")))


def test_a_missing_protocol_class_fails_loudly() -> None:
    with pytest.raises(ImportError, match="no class AbaGiat"):
        default_registry((("backend.domain.protocols.aba_gait", "AbaGiat"),))


def test_a_misspelt_preset_module_fails_loudly(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(presets, "BUILTIN_MODULES", (*presets.BUILTIN_MODULES, "sim_devices.ndt.presetz"))
    with pytest.raises(ModuleNotFoundError):
        presets.all_presets()

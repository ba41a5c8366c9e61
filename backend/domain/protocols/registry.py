"""The protocols this build offers."""

from __future__ import annotations

import importlib

from backend.domain.protocols.base import ProtocolDefinition, ProtocolRegistry

#: (module, class) of every protocol; every one must import (a misspelt or broken module fails loudly)
BUILTIN: tuple[tuple[str, str], ...] = (
    ("backend.domain.protocols.device_check", "DeviceCheck"),
    ("backend.domain.protocols.aba_gait", "AbaGait"),
    ("backend.domain.protocols.work_rate_tests", "MaxEffort"),
    ("backend.domain.protocols.work_rate_tests", "SetTest"),
    ("backend.domain.protocols.work_rate_tests", "IetTest"),
    ("backend.domain.protocols.vo2_identification", "Vo2Identification"),
    ("backend.domain.protocols.vo2_control", "Vo2Control"),
    ("backend.domain.protocols.fes_identification", "FesIdentification"),
    ("backend.domain.protocols.fes_cadence", "FesCadence"),
    ("backend.domain.protocols.sckafo_walk", "SckafoWalk"),
)


def default_registry(builtin: tuple[tuple[str, str], ...] = BUILTIN) -> ProtocolRegistry:
    """Every built-in protocol.  A module that does not import, or lacks its class, raises: before, a module
    not found was skipped, so a misspelt name silently removed a protocol from the product."""
    reg = ProtocolRegistry()
    for module, cls in builtin:
        mod = importlib.import_module(module)
        try:
            factory = getattr(mod, cls)
        except AttributeError:
            raise ImportError(f"protocol module {module} has no class {cls}") from None
        definition: ProtocolDefinition = factory()
        reg.register(definition)
    return reg

"""The protocols this build offers."""

from __future__ import annotations

import importlib

from backend.domain.protocols.base import ProtocolDefinition, ProtocolRegistry

#: (module, class) of every protocol; a module that is not written yet is skipped
BUILTIN: tuple[tuple[str, str], ...] = (
    ("backend.domain.protocols.device_check", "DeviceCheck"),
    ("backend.domain.protocols.aba_gait", "AbaGait"),
    ("backend.domain.protocols.work_rate_tests", "MaxEffort"),
    ("backend.domain.protocols.work_rate_tests", "SetTest"),
    ("backend.domain.protocols.work_rate_tests", "IetTest"),
    ("backend.domain.protocols.vo2", "Vo2Identification"),
    ("backend.domain.protocols.vo2", "Vo2Control"),
)


def default_registry() -> ProtocolRegistry:
    reg = ProtocolRegistry()
    for module, cls in BUILTIN:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is not None and module.startswith(exc.name):
                continue
            raise
        definition: ProtocolDefinition = getattr(mod, cls)()
        reg.register(definition)
    return reg

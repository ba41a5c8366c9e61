"""The one way into pylsl: the loopback-only LSL configuration is put in force before pylsl is imported.

liblsl's default configuration multicasts and broadcasts on every network interface and answers resolvers from
anywhere (ARCHITECTURE.md, "Lab Streaming Layer").  This project ships ``backend/drivers/lsl_api.cfg``
(``ResolveScope = machine``, ``KnownPeers = {127.0.0.1}``, ``IPv6 = disable``, the multicast responders bound to
127.0.0.1) and every pylsl import goes through :func:`pylsl_module`, which

1. refuses to go on if pylsl was imported before with another ``LSLAPICFG`` (liblsl reads its configuration once,
   at its first call, so a stray earlier import could have started LSL with the defaults);
2. points ``LSLAPICFG`` at the shipped file (liblsl reads it first: ``api_config.cpp``) and imports pylsl;
3. calls ``lsl_set_config_filename`` with the same file as well, for liblsl builds that read that first.

``tests/unit/test_lsl_config.py`` checks that no other module imports pylsl, that the file is what liblsl loaded
(its multicast responder binds 127.0.0.1 only, which only this file asks for), and that a process that imported
pylsl first is refused.
"""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path
from types import ModuleType

#: the shipped loopback-only configuration
CONFIG_PATH = (Path(__file__).resolve().parent.parent / "lsl_api.cfg")
#: the settings the file must hold (checked when it is loaded: an edited file is refused, not used)
REQUIRED = (("multicast", "ResolveScope", "machine"), ("lab", "KnownPeers", "{127.0.0.1}"),
            ("ports", "IPv6", "disable"), ("multicast", "ListenAddress", "127.0.0.1"))

_lock = threading.Lock()
_module: ModuleType | None = None


class LslConfigError(RuntimeError):
    """LSL could not be started with the loopback-only configuration (and is then not started at all)."""


def read_config(path: Path = CONFIG_PATH) -> dict[tuple[str, str], str]:
    """The ``(section, key) -> value`` pairs of an lsl_api.cfg (liblsl's INI syntax: ``;`` comments)."""
    out: dict[tuple[str, str], str] = {}
    section = ""
    for raw in path.read_text().splitlines():
        line = raw.split(";", 1)[0].strip()
        if not line:
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1].strip()
        elif "=" in line:
            key, value = line.split("=", 1)
            out[(section, key.strip())] = value.strip()
    return out


def check_config(path: Path = CONFIG_PATH) -> None:
    """Raise :class:`LslConfigError` unless ``path`` holds every loopback-only setting of :data:`REQUIRED`."""
    if not path.is_file():
        raise LslConfigError(f"the LSL configuration {path} is missing")
    cfg = read_config(path)
    for section, key, value in REQUIRED:
        if cfg.get((section, key)) != value:
            raise LslConfigError(f"{path}: [{section}] {key} must be {value} (it is {cfg.get((section, key))!r})")


def pylsl_module() -> ModuleType:
    """pylsl, imported under the loopback-only configuration (see the module docstring)."""
    global _module
    with _lock:
        if _module is not None:
            return _module
        check_config()
        wanted = str(CONFIG_PATH)
        if "pylsl" in sys.modules and os.environ.get("LSLAPICFG") != wanted:
            raise LslConfigError("pylsl was imported before backend.drivers.lsl._pylsl set LSLAPICFG: liblsl may run "
                                 "with its default (network-wide) configuration; import pylsl only through "
                                 "backend.drivers.lsl._pylsl")
        os.environ["LSLAPICFG"] = wanted
        import pylsl  # type: ignore[import-untyped]  # the only import of pylsl (tests/unit/test_lsl_config.py)

        try:
            pylsl.set_config_filename(wanted)
        except Exception:  # noqa: BLE001 - older liblsl: LSLAPICFG alone is read
            pass
        _module = pylsl
        return pylsl


def local_clock() -> float:
    """LSL's clock (CLOCK_MONOTONIC on Linux, the clock of ``time.perf_counter``), in seconds."""
    return float(pylsl_module().local_clock())

"""LSL runs only with the shipped loopback-only configuration (ARCHITECTURE.md, "Lab Streaming Layer").

* no module imports pylsl but ``backend/drivers/lsl/_pylsl.py`` (so no import path can skip the configuration);
* the shipped file holds the loopback-only settings, and an edited one is refused;
* in a process that opened an outlet through the gate, liblsl loaded that file: ``LSLAPICFG`` points at it, the
  multicast responders listen on 127.0.0.1 only (only this file's ``ListenAddress`` does that: with liblsl's
  defaults they bind the wildcard address and join site-wide multicast groups) and there is no IPv6 socket;
* a process that imported pylsl before the gate is refused.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from backend.drivers.lsl import _pylsl

ROOT = Path(__file__).resolve().parents[2]
GATE = ROOT / "backend" / "drivers" / "lsl" / "_pylsl.py"


def _imports_pylsl(path: Path) -> bool:
    try:
        text = path.read_text()
        if "pylsl" not in text:
            return False
        tree = ast.parse(text, str(path))
    except (SyntaxError, UnicodeDecodeError):
        return False
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "pylsl" for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "pylsl" and node.level == 0:
            return True
        if isinstance(node, ast.Call) and isinstance(node.func, (ast.Attribute, ast.Name)):
            fname = node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id
            if fname in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant) \
                    and str(node.args[0].value).split(".")[0] == "pylsl":
                return True
    return False


def test_only_the_gate_imports_pylsl() -> None:
    offenders = [str(p.relative_to(ROOT)) for top in ("backend", "sim_devices", "bench", "tests")
                 for p in (ROOT / top).rglob("*.py") if p != GATE and _imports_pylsl(p)]
    assert offenders == []
    assert _imports_pylsl(GATE)  # the scan finds an import where there is one


def test_the_shipped_file_is_loopback_only(tmp_path: Path) -> None:
    _pylsl.check_config()
    cfg = _pylsl.read_config()
    assert cfg[("multicast", "ResolveScope")] == "machine"
    assert cfg[("lab", "KnownPeers")] == "{127.0.0.1}"
    assert cfg[("ports", "IPv6")] == "disable"
    edited = tmp_path / "lsl_api.cfg"
    edited.write_text(_pylsl.CONFIG_PATH.read_text().replace("ResolveScope = machine", "ResolveScope = site"))
    with pytest.raises(_pylsl.LslConfigError, match="ResolveScope"):
        _pylsl.check_config(edited)


PROBE = r"""
import json, os, sys
from backend.drivers.lsl._pylsl import pylsl_module, CONFIG_PATH
lsl = pylsl_module()
out = lsl.StreamOutlet(lsl.StreamInfo("cfgprobe", "test", 1, 10.0, "float32", "cfgprobe-%d" % os.getpid()))
inodes = set()
for fd in os.listdir("/proc/self/fd"):
    try:
        link = os.readlink("/proc/self/fd/" + fd)
    except OSError:
        continue
    if link.startswith("socket:["):
        inodes.add(link[8:-1])
socks = []
for proto in ("tcp", "udp", "tcp6", "udp6"):
    for line in open("/proc/net/" + proto).read().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes:
            ip, port = f[1].split(":")
            socks.append([proto, ip, int(port, 16)])
print(json.dumps({"cfg": os.environ.get("LSLAPICFG"), "path": str(CONFIG_PATH), "socks": socks}))
"""


def _run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)


def test_liblsl_runs_with_the_shipped_file() -> None:
    res = _run(PROBE)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["cfg"] == got["path"]
    socks = got["socks"]
    assert socks, "the outlet opened no socket"
    assert not [s for s in socks if s[0].endswith("6")], f"IPv6 sockets: {socks}"
    multicast_port = 16571
    responders = [s for s in socks if s[0] == "udp" and s[2] == multicast_port]
    assert responders and all(s[1] == "0100007F" for s in responders), responders  # 127.0.0.1, little endian
    # nothing listens on a specific address other than loopback (liblsl's data and time servers take the
    # wildcard address, which no setting of its configuration changes: see docs/device_apps.md)
    assert all(s[1] in ("0100007F", "00000000") for s in socks), socks


def test_pylsl_imported_before_the_gate_is_refused() -> None:
    res = _run("import os; os.environ.pop('LSLAPICFG', None)\nimport pylsl\n"
               "from backend.drivers.lsl._pylsl import pylsl_module, LslConfigError\n"
               "try:\n    pylsl_module()\nexcept LslConfigError as e:\n    print('refused:', e)\n")
    assert res.returncode == 0, res.stderr
    assert "refused: pylsl was imported before" in res.stdout

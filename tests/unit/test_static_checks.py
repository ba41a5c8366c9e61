"""The static checks (issue 12) stay wired in: ``make test`` runs ``make check`` (ruff, then mypy) before pytest,
ruff enforces the rule families the code's ``noqa`` comments name, and mypy covers the domain, the services and
the simulators.  Before issue 12 ruff checked the line length only and nothing ran mypy."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RUFF = Path(sys.executable).with_name("ruff")


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_make_test_runs_the_static_checks_before_pytest() -> None:
    makefile = (ROOT / "Makefile").read_text()
    prereqs = re.search(r"^test:(.*)$", makefile, re.M)
    assert prereqs and "check" in prereqs.group(1).split()
    recipe = re.search(r"^check:.*\n((?:\t.*\n)+)", makefile, re.M)
    assert recipe, "no check target"
    assert "$(BIN)/ruff check ." in recipe.group(1) and "$(BIN)/mypy" in recipe.group(1)


def test_ruff_selects_the_families_the_noqa_comments_name() -> None:
    lint = _pyproject()["tool"]["ruff"]["lint"]
    assert {"E", "W", "F", "B", "N", "ANN", "BLE", "SLF", "RUF100"} <= set(lint["select"])
    # the ignore list holds only the documented exceptions; long lines are checked (at 120 until the older
    # 111-120 character lines are rewrapped, see pyproject.toml)
    assert set(lint["ignore"]) <= {"N803", "N806", "N818", "ANN401", "B905"}
    assert lint["pycodestyle"]["max-line-length"] <= 120


def test_ruff_with_the_project_config_reports_a_missing_annotation_and_a_stale_noqa(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text("def f(x):  # noqa: E731\n    return x\n")
    out = subprocess.run(
        [str(RUFF), "check", "--config", str(ROOT / "pyproject.toml"), "--no-cache", "--output-format",
         "concise", str(sample)],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert out.returncode == 1
    for code in ("ANN001", "ANN201", "RUF100"):
        assert code in out.stdout, out.stdout


def test_mypy_covers_domain_services_and_simulators_and_ignores_need_a_code() -> None:
    mypy = _pyproject()["tool"]["mypy"]
    assert set(mypy["files"]) == {"backend/domain", "backend/services", "sim_devices"}
    assert "ignore-without-code" in mypy["enable_error_code"]
    assert mypy["warn_unused_ignores"] is True
    # untyped libraries are let through per module, never globally
    assert "ignore_missing_imports" not in mypy

"""The SQLite file is created with mode 0600 and the var/ directory made 0700 (they were world-readable)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from backend.core.settings import Settings
from backend.storage.migrate import secure_sqlite_file, sqlite_file, upgrade_to_head


@pytest.fixture
def open_umask():  # noqa: ANN201
    old = os.umask(0o022)
    yield
    os.umask(old)


def mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_migrated_database_and_var_dir_are_private(tmp_path: Path, open_umask) -> None:  # noqa: ANN001
    from backend.api.app import create_app

    settings = Settings(database_url="", var_dir=tmp_path / "var", secret_key="t", viser_enabled=False)
    url = settings.resolved_database_url()
    upgrade_to_head(url)
    db = tmp_path / "var" / "rehabloop.db"
    assert db.exists() and mode(db) == 0o600
    for side in ("-wal", "-shm"):
        p = db.with_name(db.name + side)
        assert not p.exists() or mode(p) == 0o600
    create_app(settings)
    assert mode(tmp_path / "var") == 0o700


def test_existing_world_readable_file_is_tightened(tmp_path: Path, open_umask) -> None:  # noqa: ANN001
    db = tmp_path / "old.db"
    db.write_bytes(b"")
    os.chmod(db, 0o644)
    assert secure_sqlite_file(f"sqlite:///{db}") == db
    assert mode(db) == 0o600


def test_non_file_urls_are_left_alone() -> None:
    assert sqlite_file("sqlite://") is None and sqlite_file("sqlite:///:memory:") is None
    assert sqlite_file("postgresql+psycopg2://u@127.0.0.1:5432/x") is None

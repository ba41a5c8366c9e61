"""Migrations: upgrade on an empty database creates everything; the models have no drift from the migrations."""

from __future__ import annotations

from sqlalchemy import inspect, text

from backend.core.database import make_engine
from backend.storage.migrate import check_no_drift, upgrade_to_head
from backend.storage.models import Base


def test_upgrade_empty_database_then_no_drift(tmp_path) -> None:  # noqa: ANN001
    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade_to_head(url)
    engine = make_engine(url)
    tables = set(inspect(engine).get_table_names())
    assert set(Base.metadata.tables) <= tables and "alembic_version" in tables
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
    engine.dispose()
    check_no_drift(url)  # raises when autogenerate would produce operations
    upgrade_to_head(url)  # idempotent


def test_foreign_keys_enforced(tmp_path) -> None:  # noqa: ANN001
    import pytest
    from sqlalchemy.exc import IntegrityError

    url = f"sqlite:///{tmp_path / 'fk.db'}"
    upgrade_to_head(url)
    engine = make_engine(url)
    with pytest.raises(IntegrityError), engine.begin() as conn:
        conn.execute(text("INSERT INTO session_events (session_id, at, kind, message, data) "
                          "VALUES (999, CURRENT_TIMESTAMP, 'x', '', '{}')"))
    engine.dispose()

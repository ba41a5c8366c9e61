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


def test_0002_keeps_channels_recorded_before_it(tmp_path) -> None:  # noqa: ANN001
    """A channel row written under 0001 survives the descriptor columns of 0002 (NULL side and role)."""
    from alembic import command

    from backend.storage.migrate import alembic_config

    url = f"sqlite:///{tmp_path / 'up.db'}"
    cfg = alembic_config(url)
    command.upgrade(cfg, "0001")
    engine = make_engine(url)
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO patients (id, code, paretic_side, body_mass_kg, body_weight_support_pct, "
                          "rope_force_limit_lb, notes, models, created_at, updated_at) "
                          "VALUES (1, 'P1', 'left', 70, 0, 15, '', '{}', CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"))
        conn.execute(text("INSERT INTO sessions (id, patient_id, protocol, params, clock, seed, state, created_at, "
                          "elapsed_s) VALUES (1, 1, 'device_check', '{}', 'simulated', 1, 'completed', "
                          "CURRENT_TIMESTAMP, 0)"))
        conn.execute(text("INSERT INTO session_channels (session_id, stream, name, unit, rate_hz, \"column\") "
                          "VALUES (1, 'load_cells', 'left_force_lb', 'lb', 60, 0)"))
    engine.dispose()
    command.upgrade(cfg, "head")
    engine = make_engine(url)
    with engine.connect() as conn:
        row = conn.execute(text("SELECT name, unit, side, role FROM session_channels")).one()
    engine.dispose()
    assert tuple(row) == ("left_force_lb", "lb", None, None)

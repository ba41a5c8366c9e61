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


def _old_session_rows(url: str) -> None:
    """A patient, an ended session with an event, a channel and results, as revision 0002 stored them."""
    engine = make_engine(url)
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO patients (id, code, paretic_side, body_mass_kg, body_weight_support_pct, "
                          "rope_force_limit_lb, notes, models, created_at, updated_at) "
                          "VALUES (1, 'P1', 'left', 70, 0, 15, '', '{}', CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"))
        for sid in (1, 2):
            conn.execute(text("INSERT INTO sessions (id, patient_id, protocol, params, clock, seed, state, "
                              "created_at, elapsed_s) VALUES (:sid, 1, 'device_check', '{}', 'fast', 1, "
                              "'completed', CURRENT_TIMESTAMP, 7)"), {"sid": sid})
            conn.execute(text("INSERT INTO session_events (session_id, at, t_s, kind, message, data) "
                              "VALUES (:sid, CURRENT_TIMESTAMP, 0, 'phase', 'phase tare started', '{}')"),
                         {"sid": sid})
            conn.execute(text("INSERT INTO session_channels (session_id, stream, name, unit, rate_hz, \"column\") "
                              "VALUES (:sid, 'load_cells', 'left_force_lb', 'lb', 60, 0)"), {"sid": sid})
        conn.execute(text("INSERT INTO session_results (session_id, created_at, data) "
                          "VALUES (1, CURRENT_TIMESTAMP, '{\"pass\": true, \"duration_s\": 5.0}')"))
    engine.dispose()


def test_0003_makes_every_stored_result_version_1_and_keeps_the_sessions(tmp_path) -> None:  # noqa: ANN001
    """Upgrade over results stored under 0002: each becomes its session's version 1 (same data), the current
    results say version 1, the sessions have no start document (they cannot be re-analysed); the downgrade keeps
    every session's events, channels and current results (SQLite: no table copy of ``sessions``, whose drop would
    cascade to its children)."""
    import json

    from alembic import command

    from backend.storage.migrate import alembic_config

    url = f"sqlite:///{tmp_path / 'v3.db'}"
    cfg = alembic_config(url)
    command.upgrade(cfg, "0002")
    _old_session_rows(url)
    command.upgrade(cfg, "head")
    engine = make_engine(url)
    with engine.connect() as conn:
        versions = conn.execute(text("SELECT session_id, version, created_by, analysis_version, record_format, "
                                     "reason, data FROM session_result_versions")).all()
        current = conn.execute(text("SELECT session_id, version, data FROM session_results")).all()
        docs = conn.execute(text("SELECT id, start_doc, sim_truth FROM sessions ORDER BY id")).all()
    engine.dispose()
    assert [tuple(v[:5]) for v in versions] == [(1, 1, None, None, None)]
    assert versions[0][5] == "results recorded before revision 0003"
    assert json.loads(versions[0][6]) == {"pass": True, "duration_s": 5.0} == json.loads(current[0][2])
    assert [(c[0], c[1]) for c in current] == [(1, 1)]
    assert [tuple(d) for d in docs] == [(1, None, None), (2, None, None)]
    check_no_drift(url)

    command.downgrade(cfg, "0002")
    engine = make_engine(url)
    with engine.connect() as conn:
        tables = set(inspect(conn).get_table_names())
        counts = [conn.execute(text(f"SELECT COUNT(*) FROM {t}")).scalar()
                  for t in ("sessions", "session_events", "session_channels", "session_results")]
        columns = {c["name"] for c in inspect(conn).get_columns("sessions")}
    engine.dispose()
    assert "session_result_versions" not in tables
    assert counts == [2, 2, 2, 1]
    assert not {"start_doc", "sim_truth"} & columns
    command.upgrade(cfg, "head")  # and up again

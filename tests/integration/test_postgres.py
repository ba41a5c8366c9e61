"""The schema and the storage paths on PostgreSQL through the same URL setting (the issue: nothing SQLite-only
outside the engine set-up).  ``make test`` starts a throwaway server on 127.0.0.1 (tests/postgres_server.sh)
and sets REHABLOOP_TEST_POSTGRES_URL; a bare ``pytest`` without it skips these, saying why."""

from __future__ import annotations

import os

import pytest
from sqlalchemy import text

from backend.core.database import make_engine, make_session_factory
from backend.core.settings import Settings
from backend.services.simulate import simulate_session
from backend.storage.migrate import check_no_drift, upgrade_to_head
from backend.storage.timeseries import read_channel

URL = os.environ.get("REHABLOOP_TEST_POSTGRES_URL")
pytestmark = pytest.mark.skipif(not URL, reason="no PostgreSQL server: run through `make test`, which starts one")


@pytest.fixture
def pg_url() -> str:
    assert URL
    engine = make_engine(URL)
    with engine.begin() as conn:  # a clean schema for each test
        conn.execute(text("DROP SCHEMA public CASCADE"))
        conn.execute(text("CREATE SCHEMA public"))
    engine.dispose()
    return URL


def test_migrations_and_no_drift_on_postgres(pg_url: str) -> None:
    upgrade_to_head(pg_url)
    check_no_drift(pg_url)


def test_session_recorded_and_read_back_on_postgres(pg_url: str, tmp_path) -> None:  # noqa: ANN001
    s = Settings(database_url=pg_url, var_dir=tmp_path, viser_enabled=False)
    res = simulate_session(s, "aba_gait", preset="ndt_patient_1", seed=4,
                           params={"a1_s": 30, "b_s": 40, "a2_s": 30})
    assert res["state"] == "completed"
    engine = make_engine(pg_url)
    with make_session_factory(engine)() as db:
        t, v = read_channel(db, res["session_id"], "load_cells", "left_force_lb")
        assert len(t) > 0.95 * 60.0 * res["simulated_s"]
        t, v = read_channel(db, res["session_id"], "gait_cycles", "asym_sp_pct")
        assert len(t) > 20
    engine.dispose()
    assert res["results"]["phases"]["A1"]["asym_sp_pct"]["n"] > 5

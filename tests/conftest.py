"""Shared fixtures: a migrated temporary SQLite database, the app, and logged-in clients per role."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Iterator

import pytest
from fastapi.testclient import TestClient

from backend.core.database import make_engine, make_session_factory
from backend.core.security import hash_password
from backend.core.settings import Settings
from backend.domain.runner import loop_guard
from backend.storage.migrate import upgrade_to_head
from backend.storage.models import User

#: strict loop guard in every test: a design or fit called on a runner's loop thread (not through
#: ``ctx.offload``) raises LoopThreadViolation (backend/domain/runner/loop_guard.py); the environment variable
#: carries it into the session processes that realtime sessions run in
loop_guard.set_strict(True)
os.environ["REHABLOOP_STRICT_LOOP"] = "1"

PASSWORDS = {"admin": "admin-password-1", "clinician": "clinician-password-1", "researcher": "researcher-password-1"}


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    url = f"sqlite:///{tmp_path / 'test.db'}"
    upgrade_to_head(url)
    s = Settings(database_url=url, var_dir=tmp_path / "var", secret_key="test-secret", viser_enabled=False)
    engine = make_engine(url)
    with make_session_factory(engine)() as db:
        for role, pw in PASSWORDS.items():
            db.add(User(username=role, password_hash=hash_password(pw), role=role))
        db.commit()
    engine.dispose()
    return s


@pytest.fixture
def app(settings: Settings):  # noqa: ANN201
    from backend.api.app import create_app

    return create_app(settings)


@pytest.fixture
def client(app) -> Iterator[TestClient]:  # noqa: ANN001
    with TestClient(app) as c:
        yield c


@pytest.fixture
def login(client: TestClient) -> Callable[[str], dict[str, str]]:
    """``login(role)`` -> bearer headers for that role's user."""
    cache: dict[str, dict[str, str]] = {}

    def _login(role: str) -> dict[str, str]:
        if role not in cache:
            r = client.post("/api/v1/auth/login", json={"username": role, "password": PASSWORDS[role]})
            assert r.status_code == 200, r.text
            client.cookies.clear()  # bearer only: cookie auth is tested on its own
            cache[role] = {"Authorization": f"Bearer {r.json()['access_token']}"}
        return cache[role]

    return _login


@pytest.fixture
def researcher_client(client: TestClient, login) -> TestClient:  # noqa: ANN001
    client.headers.update(login("researcher"))
    return client


@pytest.fixture
def patient_id(client: TestClient, login) -> int:  # noqa: ANN001
    r = client.post("/api/v1/patients", json={"code": "P001", "paretic_side": "left", "body_mass_kg": 70,
                                              "max_work_rate_w": 40}, headers=login("clinician"))
    assert r.status_code == 201, r.text
    return r.json()["id"]

"""Browser test fixtures: one real service (uvicorn on 127.0.0.1, a free port, a temporary migrated SQLite database,
seeded users, the viser 3D view on its own free port) and headless Debian Chromium driven by Playwright's sync API.

Every page a test looks at is photographed into ``test-artifacts/screenshots/`` (gitignored) and audited for
accessibility (``a11y.js``: accessible names, WCAG AA contrast, unique ids).  A JavaScript error in a page fails the
test that caused it.
"""

from __future__ import annotations

import time

import re
import uuid
from pathlib import Path
from typing import Any, Callable, Iterator

import httpx
import pytest
from playwright.sync_api import Browser, BrowserContext, Page, expect, sync_playwright


from backend.core.settings import PROJECT_ROOT
from tests.browser.demo_protocol import DisplayDemo, register_preset
from tests.browser.live_server import CHROMIUM, CHROMIUM_ARGS, PASSWORDS, LiveServer

SCREENSHOTS = PROJECT_ROOT / "test-artifacts" / "screenshots"
A11Y_JS = (Path(__file__).parent / "a11y.js").read_text()
VIEWPORT = {"width": 1400, "height": 1000}

expect.set_options(timeout=10_000)


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    with LiveServer(tmp_path_factory.mktemp("browser"), viser=True) as srv:
        yield srv


@pytest.fixture(scope="session")
def dserver(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A second service whose realtime sessions run in the web process (settings.realtime_runner = "thread"), with
    the test protocol ``display_demo`` (demo_protocol.py): a spawned session process knows only the built-in
    protocols.  Its stations are reachable (``manager.runners[sid].station``) for fault injection."""
    register_preset()
    with LiveServer(tmp_path_factory.mktemp("display"), overrides={"realtime_runner": "thread"}) as srv:
        srv.app.state.manager.protocols.register(DisplayDemo())
        yield srv


@pytest.fixture
def dapi(dserver: LiveServer) -> Iterator[httpx.Client]:
    c = dserver.client("clinician")
    try:
        yield c
    finally:
        c.close()


@pytest.fixture(scope="session")
def browser() -> Iterator[Browser]:
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


class PageErrors(list):
    """Uncaught JavaScript errors of a page (console errors of failed requests are expected: 401, 409)."""


@pytest.fixture
def context(browser: Browser) -> Iterator[BrowserContext]:
    ctx = browser.new_context(viewport=VIEWPORT, accept_downloads=True, locale="en-GB", timezone_id="Europe/Zurich")
    yield ctx
    ctx.close()


@pytest.fixture
def page(context: BrowserContext) -> Iterator[Page]:
    pg = context.new_page()
    errors = PageErrors()
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.errors = errors  # type: ignore[attr-defined]
    yield pg
    assert not errors, f"JavaScript errors in the page: {errors}"


@pytest.fixture
def api(server: LiveServer) -> Iterator[httpx.Client]:
    """The API as the clinician (bearer token), for setting up what a test is not about."""
    c = server.client("clinician")
    try:
        yield c
    finally:
        c.close()


@pytest.fixture
def patient(api: httpx.Client) -> dict[str, Any]:
    """A fresh patient with a unique code."""
    r = api.post("/patients", json={"code": f"T{uuid.uuid4().hex[:6].upper()}", "paretic_side": "right",
                                    "body_mass_kg": 72.5, "max_work_rate_w": 45})
    r.raise_for_status()
    return r.json()


def new_patient(api: httpx.Client, prefix: str = "T", **fields: Any) -> int:
    """A fresh patient with a unique code (``prefix`` + 6 hex digits) and ``fields``; its id."""
    r = api.post("/patients", json={"code": f"{prefix}{uuid.uuid4().hex[:6].upper()}", **fields})
    r.raise_for_status()
    return int(r.json()["id"])


def run_fast(api: httpx.Client, patient_id: int, protocol: str, preset: str, params: dict[str, Any],
             seed: int = 1, timeout_s: float = 180.0) -> int:
    """Create and start a fast-clock session and return its id once it has completed and its end is recorded
    (``GET /sessions/{id}/wait`` answers when ``ended_at`` is set: results and the patient's updates stored)."""
    r = api.post("/sessions", json={"patient_id": patient_id, "protocol": protocol, "clock": "fast",
                                    "preset": preset, "seed": seed, "params": params})
    assert r.status_code == 201, r.text
    sid = int(r.json()["id"])
    api.post(f"/sessions/{sid}/start").raise_for_status()
    deadline = time.monotonic() + timeout_s
    while True:
        s = api.get(f"/sessions/{sid}/wait", params={"timeout": 30}).json()
        if s["ended_at"] is not None:
            break
        assert time.monotonic() < deadline, s
    assert s["state"] == "completed", s
    return sid


def rearm_all(server: LiveServer) -> None:
    """Every station free: an earlier test's session still running on one (the server is shared) is aborted and
    waited for, and a latch left by an earlier e-stop re-armed."""
    c = server.client("clinician")
    try:
        deadline = time.monotonic() + 30
        while True:
            held = [st for st in c.get("/stations").json() if st.get("session_id") is not None]
            if not held:
                break
            assert time.monotonic() < deadline, f"stations still held: {held}"
            for st in held:
                c.post(f"/sessions/{st['session_id']}/abort", json={"reason": "an earlier test's session"})
            time.sleep(0.2)
        for st in c.get("/stations").json():
            if st["latched"]:
                c.post(f"/stations/{st['name']}/rearm").raise_for_status()
    finally:
        c.close()


@pytest.fixture
def rearmed(server: LiveServer) -> None:
    """No station held by an earlier test's session nor latched by its e-stop (re-arming itself is tested
    through the UI)."""
    rearm_all(server)


def login(page: Page, server: LiveServer, role: str = "clinician", hash_: str = "") -> None:
    page.goto(f"{server.url}/{hash_}")
    page.locator("#login-username").fill(role)
    page.locator("#login-password").fill(PASSWORDS[role])
    page.locator("#login-submit").click()
    expect(page.locator("#whoami")).to_have_text(role)


def audit(page: Page, name: str, *, full_page: bool = True, a11y: bool = True) -> None:
    """Screenshot into test-artifacts/screenshots/<name>.png and fail on accessibility violations."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / f"{re.sub(r'[^A-Za-z0-9_-]', '_', name)}.png"), full_page=full_page)
    if a11y:
        problems = page.evaluate(A11Y_JS)
        assert not problems, f"accessibility problems on {name}: {problems}"


@pytest.fixture
def shot() -> Callable[..., None]:
    return audit

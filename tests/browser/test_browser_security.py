"""Issue 11 in a real browser: the dashboard and the display run under the Content-Security-Policy without a single
violation, no other page can frame the dashboard, the dashboard's live socket uses a ticket (no token in its URL)
and is closed by a logout elsewhere, and an open patient display shows "Link expired" when its link expires."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect
from sqlalchemy import update

from backend.storage.models import AuthSession, DisplayToken
from tests.browser.conftest import login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser

#: records every CSP violation of a page (the event fires for blocked scripts, styles, frames and connections)
WATCH_CSP = """window.__csp = []; document.addEventListener('securitypolicyviolation',
  (e) => window.__csp.push(`${e.violatedDirective} ${e.blockedURI}`));"""


def test_dashboard_live_page_under_the_csp_with_a_ticketed_socket(page: Page, server: LiveServer,
                                                                   api: httpx.Client, patient: dict[str, Any],
                                                                   rearmed: None) -> None:
    page.add_init_script(WATCH_CSP)
    sockets: list[str] = []
    page.on("websocket", lambda ws: sockets.append(ws.url))
    sid = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check",
                                      "params": {"tare_s": 1, "duration_s": 60}}).json()["id"]
    api.post(f"/sessions/{sid}/start").raise_for_status()
    login(page, server, hash_=f"#/sessions/{sid}/live")
    expect(page.locator("#session-state")).to_have_text("running")
    expect(page.locator("#conn")).to_contain_text("live")
    page.locator("#btn-scene").click()  # the 3D view's frame is allowed by frame-src
    expect(page.locator("#scene-frame")).to_be_visible()
    page.goto(f"{server.url}/#/patients")
    expect(page.locator("h1")).to_have_text("Patients")
    page.goto(f"{server.url}/#/sessions/{sid}/live")
    expect(page.locator("#conn")).to_contain_text("live")
    ours = [u for u in sockets if f"/ws/sessions/{sid}" in u]
    assert ours and all("ticket=" in u and "token=" not in u for u in ours), ours
    assert page.evaluate("() => window.__csp") == []

    # a logout of this login from anywhere closes the open socket (4401), and the page goes to the login form
    with server.app.state.session_factory() as db:
        db.execute(update(AuthSession).values(revoked=True))
        db.commit()
    expect(page.locator("#login-username")).to_be_visible(timeout=15_000)
    api.post(f"/sessions/{sid}/abort", json={"reason": "test done"})


def test_no_other_page_can_frame_the_dashboard(page: Page, server: LiveServer) -> None:
    scene = server.app.state.scene
    other = f"http://localhost:{scene.port}{scene.path}"  # another origin on the machine
    page.goto(other)
    page.evaluate("""(src) => { const f = document.createElement('iframe'); f.id = 'x'; f.src = src;
                                document.body.appendChild(f); }""", f"{server.url}/")
    page.wait_for_timeout(1500)
    child = [f for f in page.frames if f != page.main_frame]
    assert len(child) == 1
    # frame-ancestors 'none': the browser refused to render the dashboard (its document never arrives)
    assert "/static/js/app.js" not in child[0].content()


def test_open_display_shows_link_expired_when_its_link_expires(page: Page, dserver: LiveServer,
                                                               dapi: httpx.Client) -> None:
    from tests.browser.test_browser_display import new_session

    page.add_init_script(WATCH_CSP)
    sid = new_session(dapi, warmup_s=30)
    tok = dapi.post(f"/sessions/{sid}/display-token").json()["token"]
    page.goto(f"{dserver.url}/display/{tok}")
    expect(page.locator("#d-info-text")).to_have_text("Get ready…")
    with dserver.app.state.session_factory() as db:
        db.execute(update(DisplayToken).values(expires_at=datetime.now(timezone.utc) - timedelta(seconds=1))
                   .where(DisplayToken.session_id == sid))
        db.commit()
    # nothing else happens: the server closes the socket (4401 "link expired") within its 2 s re-check
    expect(page.locator("#d-info-text")).to_contain_text("Link expired", timeout=6000)
    expect(page.locator("#d-phase")).to_have_text("Link expired")
    assert page.evaluate("() => window.__rehabloop.display.refusedReason") == "link expired"
    assert page.evaluate("() => window.__csp") == []

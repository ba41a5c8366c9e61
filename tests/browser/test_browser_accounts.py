"""Issue 18, found 15: accounts on the dashboard.

- an administrator deactivates a user (their logins end) and activates them again;
- a user changes their own password (wrong current password said at its field; then the login page);
- after a logout the next person lands on the patient list, not on the previous person's page;
- the Log out button keeps its contrast on hover (before: 1.5:1);
- an administrator reads the audit log (filtered by action).
"""

from __future__ import annotations

import uuid

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def _luminance(rgb: str) -> float:
    vals = [int(x) / 255 for x in rgb[rgb.index("(") + 1:rgb.index(")")].split(",")[:3]]
    lin = [v / 12.92 if v <= 0.03928 else ((v + 0.055) / 1.055) ** 2.4 for v in vals]
    return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]


def _browser_login(page: Page, server: LiveServer, user: str, password: str) -> None:
    page.locator("#login-username").fill(user)
    page.locator("#login-password").fill(password)
    page.locator("#login-submit").click()
    expect(page.locator("#whoami")).to_have_text(user)


def test_deactivate_password_change_and_logout_landing(page: Page, server: LiveServer, api: httpx.Client) -> None:
    admin = server.client("admin")
    try:
        name = f"u{uuid.uuid4().hex[:6]}"
        r = admin.post("/users", json={"username": name, "password": "first-password-1", "role": "clinician"})
        r.raise_for_status()
        uid = r.json()["id"]
        patient = api.post("/patients", json={"code": f"A{uuid.uuid4().hex[:6].upper()}"}).json()

        # the user changes their own password: a wrong current one is said at its field, then the login page
        page.goto(f"{server.url}/")
        _browser_login(page, server, name, "first-password-1")
        page.locator("#account-link").click()
        page.locator("#pw-current").fill("not-my-password")
        page.locator("#pw-new").fill("second-password-2")
        page.locator("#pw-repeat").fill("second-password-2")
        page.locator("#pw-save").click()
        expect(page.locator("[data-field=pw-current] .field-error")).to_contain_text("wrong current password")
        page.locator("#pw-current").fill("first-password-1")
        page.locator("#pw-save").click()
        expect(page.locator("#login-submit")).to_be_visible()
        expect(page.locator("main")).to_contain_text("Your password was changed")
        _browser_login(page, server, name, "second-password-2")

        # this user was on a patient's page when they logged out: the next person starts on the patient list
        page.goto(f"{server.url}/#/patients/{patient['id']}")
        expect(page.locator("h1")).to_contain_text(patient["code"])
        logout = page.locator("#logout")
        logout.hover()
        fg, bg = logout.evaluate("(b) => [getComputedStyle(b).color, getComputedStyle(b).backgroundColor]")
        hi, lo = sorted((_luminance(fg), _luminance(bg)), reverse=True)
        assert (hi + 0.05) / (lo + 0.05) >= 4.5, (fg, bg)
        logout.click()
        _browser_login(page, server, "admin", "admin-password-1")
        expect(page.locator("#patients-table, h1").first).to_be_visible()
        assert page.url.endswith("#/patients"), page.url

        # the administrator deactivates the user, then activates them again
        page.locator("#nav a", has_text="Users").click()
        row = page.locator(f"#users-table tr[data-user={name}]")
        row.locator("button", has_text="Deactivate").click()
        page.locator("#confirm-ok").click()
        expect(row.locator("td").nth(2)).to_have_text("no")
        assert not next(u for u in admin.get("/users").json() if u["id"] == uid)["active"]
        r = httpx.post(f"{server.url}/api/v1/auth/login", json={"username": name, "password": "second-password-2"})
        assert r.status_code == 401
        audit(page, "64_users_deactivated")
        row.locator("button", has_text="Activate").click()
        expect(row.locator("td").nth(2)).to_have_text("yes")

        # the audit viewer: both changes, with who made them
        page.locator("#nav a", has_text="Audit").click()
        page.locator("#au-action").fill("user_updated")
        page.locator("#audit-apply").click()
        rows = page.locator(f"#audit-table tbody tr[data-action=user_updated][data-target='user:{uid}']")
        expect(rows).to_have_count(2)
        expect(rows.first).to_contain_text("admin")
        audit(page, "66_audit_viewer")
    finally:
        admin.close()

"""Issue 18, found 13: templates per patient on the new-session page.  The clinician saves the form's settings of a
protocol under a name (a bad name is said in words at the field), applies the template later (the form is filled
with it and the session is created with it), and deletes it in two clicks; another protocol shows none of them."""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def test_save_apply_and_delete_a_template(page: Page, server: LiveServer, api: httpx.Client,
                                          patient: dict[str, Any]) -> None:
    login(page, server, hash_=f"#/sessions/new?patient={patient['id']}&protocol=device_check")
    expect(page.locator("#ns-templates")).to_contain_text("No templates of this protocol")
    page.locator("#param-duration_s").fill("42")
    page.locator("#ns-template-name").fill("<bad>")
    page.locator("#ns-template-save").click()
    expect(page.locator("#ns-template-name-error")).to_contain_text("letters, digits")
    page.locator("#ns-template-name").fill("Short check")
    page.locator("#ns-template-save").click()
    expect(page.locator("#ns-template-note")).to_have_text('Saved as "Short check".')
    saved = api.get(f"/patients/{patient['id']}/templates").json()
    assert [(t["name"], t["params"]["duration_s"]) for t in saved] == [("Short check", 42)]
    audit(page, "67_session_template_saved")

    # later: a fresh page has the defaults; applying the template fills the form, and the session gets it
    page.reload()
    expect(page.locator("#ns-template")).to_have_value("Short check")
    expect(page.locator("#param-duration_s")).not_to_have_value("42")
    page.locator("#ns-template-apply").click()
    expect(page.locator("#param-duration_s")).to_have_value("42")
    page.locator("#ns-clock-fast").check()
    page.locator("#ns-create").click()
    page.wait_for_url("**/live")
    sid = int(page.url.split("/sessions/")[1].split("/")[0])
    assert api.get(f"/sessions/{sid}").json()["params"]["duration_s"] == 42

    # another protocol lists none; deleting takes a second click
    page.goto(f"{server.url}/#/sessions/new?patient={patient['id']}&protocol=device_check")
    page.locator("#ns-protocol").select_option("max_effort")
    expect(page.locator("#ns-templates")).to_contain_text("No templates of this protocol")
    page.locator("#ns-protocol").select_option("device_check")
    page.locator("#ns-template-delete").click()
    assert len(api.get(f"/patients/{patient['id']}/templates").json()) == 1
    page.locator("#ns-template-delete").click()
    expect(page.locator("#ns-templates")).to_contain_text("No templates of this protocol")
    assert api.get(f"/patients/{patient['id']}/templates").json() == []

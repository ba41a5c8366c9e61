"""Issue 15: the patient display shows the active work-rate estimate with its uncertainty ("12 ± 1.8 W"), and
the unit alone for an estimate that states none (the thesis's or the corrected one)."""

from __future__ import annotations

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.live_server import LiveServer
from tests.browser.test_browser_display import new_session
from tests.browser.test_browser_display_wording import _feed

pytestmark = pytest.mark.browser


def test_display_shows_the_estimate_with_its_sd(page: Page, dserver: LiveServer, dapi: httpx.Client) -> None:
    sid = new_session(dapi)
    tok = dapi.post(f"/sessions/{sid}/display-token").json()["token"]
    page.goto(f"{dserver.url}/display/{tok}")
    page.evaluate("() => { window.__rehabloop.display.phases = [{name: 'active', title: 'Active walking', "
                  "kind: 'active', role: null}]; window.__rehabloop.display.protocol = 'set'; }")
    shown = {"unit": "W", "target": 12.0, "estimate": 11.6, "band": [10.8, 13.2], "scale_max": 30, "message": ""}
    _feed(page, phase="active", patient_view="target", display={**shown, "estimate_sd": 1.76})
    expect(page.locator("#d-estimate")).to_have_text("12")
    expect(page.locator("#d-estimate-unit")).to_have_text(" ± 1.8 W")
    _feed(page, phase="active", patient_view="target", display={**shown, "estimate_sd": None})
    expect(page.locator("#d-estimate-unit")).to_have_text("W")

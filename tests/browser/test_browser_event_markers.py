"""Issue 18 "clinician event markers": marked on the live page while the session runs, listed with the events,
drawn on the results plot and in the report's event log."""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def test_event_marker_from_the_live_page_to_the_report(page: Page, server: LiveServer, api: httpx.Client,
                                                       patient: dict[str, Any], rearmed: None) -> None:
    r = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check", "clock": "realtime",
                                    "preset": "bench", "params": {"tare_s": 1, "duration_s": 4}})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    try:
        login(page, server, hash_=f"#/sessions/{sid}/live")
        page.locator("#btn-start").click()
        expect(page.locator("#session-state")).to_have_text("running")
        page.locator("#marker-card button[data-marker='patient stumbled']").click()
        expect(page.locator("#events li[data-kind=note]")).to_contain_text("patient stumbled")
        page.locator("#marker-text").fill("adjusted the left strap")
        page.locator("#marker-add").click()
        expect(page.locator("#events li[data-kind=note]")).to_have_count(2)
        audit(page, "65_live_event_markers")
        expect(page.locator("#session-state")).to_have_text("completed", timeout=20_000)
        page.goto(f"{server.url}/#/sessions/{sid}/results")
        expect(page.locator("#recorded-plot")).to_have_attribute("data-marks", "2")
        expect(page.locator("#events-table")).to_contain_text("adjusted the left strap")
    finally:
        if api.get(f"/sessions/{sid}").json()["state"] in ("created", "running", "paused"):
            api.post(f"/sessions/{sid}/abort", json={"reason": "test over"})

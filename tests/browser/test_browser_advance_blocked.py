"""The live page's Next-phase button says why it cannot advance now (issue 11, finding 5): in A of a trainer
aba_gait, B waits for the gait detector's calibration, and the reason comes from the live frames."""

from __future__ import annotations

import re
from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def test_next_phase_shows_why_b_cannot_start(page: Page, server: LiveServer, api: httpx.Client,
                                             patient: dict[str, Any], rearmed: None) -> None:
    body = {"patient_id": patient["id"], "protocol": "aba_gait", "clock": "realtime",
            "preset": "ndt_patient_1", "seed": 1,
            "params": {"guide": "trainer", "tare_s": 1.0, "a1_s": 60, "b_s": 20, "a2_s": 20}}
    r = api.post("/sessions", json=body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    login(page, server, "clinician", f"#/sessions/{sid}/live")
    expect(page.locator("#session-state")).to_have_text("created")
    expect(page.locator("#advance-blocked")).to_be_hidden()
    page.locator("#btn-start").click()
    note = page.locator("#advance-blocked")
    expect(note).to_contain_text("phase B needs the gait detector's calibration", timeout=20_000)
    # the reason moves on as the walking goes (recorded seconds, calibrating, strides seen): any of its stages;
    # the button's title and the note read in one go (a frame may change both between two reads)
    expect(note).to_have_text(re.compile(r"calibration: (\d+ of 10 s of walking recorded|calibrating|"
                                         r"\d+ of \d+ strides seen)"))
    expect(page.locator("#btn-advance")).to_be_disabled()
    title, text = page.evaluate("() => [document.querySelector('#btn-advance').title, "
                                "document.querySelector('#advance-blocked').innerText]")
    assert title == text
    # the API agrees with the button
    refused = api.post(f"/sessions/{sid}/advance")
    assert refused.status_code == 409 and refused.json()["detail"].startswith("phase B needs")
    assert api.post(f"/sessions/{sid}/abort").status_code == 200
    expect(page.locator("#session-state")).to_have_text("aborted", timeout=10_000)
    expect(note).to_be_hidden()

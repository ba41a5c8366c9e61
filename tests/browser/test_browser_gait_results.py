"""aba_gait results in the dashboard: the phase table, Table II with its improvement marks, the Fig. 8 plot."""

from __future__ import annotations

import time
from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def test_aba_gait_visit_results_page(page: Page, server: LiveServer, api: httpx.Client,
                                     patient: dict[str, Any]) -> None:
    body = {"patient_id": patient["id"], "protocol": "aba_gait", "clock": "fast", "preset": "ndt_patient_2",
            "seed": 2, "params": {"visit": "therapist_then_trainer", "a1_s": 40, "b_s": 60, "a2_s": 40,
                                  "rest_phase_s": 5}}
    r = api.post("/sessions", json=body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert api.post(f"/sessions/{sid}/start").status_code == 200
    deadline = time.monotonic() + 90
    while api.get(f"/sessions/{sid}").json()["state"] != "completed":
        assert time.monotonic() < deadline
        time.sleep(0.3)
    login(page, server, "clinician", f"#/sessions/{sid}/results")
    # both guides' blocks in the per-phase table (issue 18, found 15: it showed only the trainer's)
    expect(page.locator("#asymmetry-table tbody tr")).to_have_count(6, timeout=15_000)
    expect(page.locator("#asymmetry-table tbody tr[data-guide=therapist]")).to_have_count(3)
    # Table II's Mean row says that it drops the sign
    expect(page.locator("table.table-ii").first.locator("tfoot")).to_contain_text("sign dropped")
    expect(page.locator("table.table-ii")).to_have_count(2)
    # two guides x three phases per index, plus the subject column
    expect(page.locator("table.table-ii").first.locator("thead th")).to_have_count(7)
    expect(page.locator("#fig8 canvas").first).to_be_visible()
    audit(page, "31_aba_gait_results")

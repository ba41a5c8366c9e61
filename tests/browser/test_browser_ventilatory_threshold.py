"""The results page's ventilatory threshold (issue 18): an IET with the gas analyser shows the V-slope threshold
from its results (value, % of peak, work rate, method, confidence), not "not determined"; the text of a refusal
shows its reason."""

from __future__ import annotations

import time
import uuid

import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser

IET_PARAMS = {"rest_s": 30, "passive_s": 120, "final_passive_s": 10}


def test_iet_with_gas_analyser_shows_the_threshold(page: Page, server: LiveServer) -> None:
    api = server.client("clinician")
    try:
        r = api.post("/patients", json={"code": f"VT{uuid.uuid4().hex[:6].upper()}", "body_mass_kg": 72.0,
                                        "max_work_rate_w": 98.0, "vo2_peak_ml_min": 3456.0})
        r.raise_for_status()
        r = api.post("/sessions", json={"patient_id": r.json()["id"], "protocol": "iet", "clock": "fast",
                                        "preset": "vo2_sa", "seed": 1, "params": IET_PARAMS})
        assert r.status_code == 201, r.text
        sid = int(r.json()["id"])
        api.post(f"/sessions/{sid}/start").raise_for_status()
        deadline = time.monotonic() + 120
        while api.get(f"/sessions/{sid}").json()["state"] != "completed":
            assert time.monotonic() < deadline
            time.sleep(0.2)
        vt = api.get(f"/sessions/{sid}/results").json()["ventilatory_threshold"]
    finally:
        api.close()
    assert vt["vo2_ml_min"] is not None
    login(page, server, hash_=f"#/sessions/{sid}/results")
    row = page.locator("#cardiopulmonary-table tr[data-outcome='vt'] td")
    expect(row).to_contain_text(f"{round(vt['vo2_ml_min'])} ml/min")
    expect(row).to_contain_text("V-slope")
    expect(row).to_contain_text(f"confidence {vt['confidence']}")
    expect(row).to_contain_text(" W")
    expect(row).not_to_contain_text("not determined")


def test_refusal_text_gives_the_reason(page: Page, server: LiveServer) -> None:
    page.goto(f"{server.url}/")
    got = page.evaluate("""async () => {
      const m = await import('/static/js/views/results.js');
      return [m.ventilatoryThresholdText(undefined),
              m.ventilatoryThresholdText({vo2_ml_min: null,
                                          reason: "too few breaths above the threshold (7, need 20)"})];
    }""")
    assert got[0].startswith("not determined: needs an incremental test")
    assert got[1] == "not determined: too few breaths above the threshold (7, need 20)"

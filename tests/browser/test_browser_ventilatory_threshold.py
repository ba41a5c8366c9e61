"""The results page's ventilatory threshold (issue 18): an IET with the gas analyser shows the V-slope threshold
from its results (value, % of peak, work rate, method, confidence), not "not determined"; the text of a refusal
shows its reason."""

from __future__ import annotations

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import login, new_patient, run_fast
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser

IET_PARAMS = {"rest_s": 30, "passive_s": 120, "final_passive_s": 10}


def test_iet_with_gas_analyser_shows_the_threshold(page: Page, server: LiveServer, api: httpx.Client) -> None:
    pid = new_patient(api, "VT", body_mass_kg=72.0, max_work_rate_w=98.0, vo2_peak_ml_min=3456.0)
    sid = run_fast(api, pid, "iet", "vo2_sa", IET_PARAMS)
    vt = api.get(f"/sessions/{sid}/results").json()["ventilatory_threshold"]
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

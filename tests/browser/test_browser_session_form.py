"""Issue 18, found defect 13: the session forms.

- basic and advanced sections: VO2 control's ~45 settings and A-B-A's 17 are mostly folded under "Advanced
  settings", which opens by itself when one of them is wrong;
- no regular expression shown to a clinician (a pattern error says which characters are allowed: tested on the
  patient form in test_browser_dashboard.py);
- the VO2-ceiling warning is in the pre-start checklist, before the session is created (not in the event log after
  Start); the checklist follows the settings;
- "repeat last session's settings" fills the form with the patient's latest session of the protocol;
- the virtual patient is tied to the patient record: the one of the patient's latest sessions is offered first, a
  different one is flagged.
"""

from __future__ import annotations

import time
import uuid

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def _visible_fields(page: Page) -> int:
    return int(page.evaluate("""() => [...document.querySelectorAll('#ns-params .field')]
        .filter((f) => f.checkVisibility()).length"""))


def test_session_form_basic_advanced_and_checklist(page: Page, server: LiveServer, api: httpx.Client) -> None:
    p = api.post("/patients", json={"code": f"F{uuid.uuid4().hex[:6].upper()}", "paretic_side": "left",
                                    "body_mass_kg": 70.0, "max_work_rate_w": 60.0}).json()
    login(page, server, hash_=f"#/sessions/new?patient={p['id']}")
    page.locator("#ns-protocol").select_option("vo2_control")
    total = page.locator("#ns-params .field").count()
    assert total > 30 and _visible_fields(page) <= 10, (total, _visible_fields(page))
    expect(page.locator("#param-advanced")).not_to_have_attribute("open", "")
    # no VO2 peak on the record: the suspender's VO2 ceiling is off, said before Create
    warn = page.locator("#ns-checklist [data-check=vo2-ceiling]")
    expect(warn).to_have_class("check-warn")
    expect(warn).to_contain_text("VO2 ceiling of the suspender will be off")
    expect(page.locator("#ns-checklist [data-check=max-work-rate]")).to_contain_text("60.0 W")
    audit(page, "61_session_form_vo2_checklist")
    page.locator("#param-vo2_peak_ml_min").fill("2100")
    page.locator("#param-vo2_peak_ml_min").dispatch_event("change")
    expect(warn).to_have_class("check-ok")
    expect(warn).to_contain_text("2100 ml/min")

    # A-B-A: the basic settings in view, a wrong advanced one opens its section and is said in words
    page.locator("#ns-protocol").select_option("aba_gait")
    expect(page.locator("#param-a1_s")).to_be_visible()
    expect(page.locator("#param-loop_rate_hz")).to_be_hidden()
    page.locator("#param-advanced > summary").click()
    page.locator("#param-loop_rate_hz").fill("99999")
    page.locator("#param-advanced > summary").click()
    expect(page.locator("#param-loop_rate_hz")).to_be_hidden()
    page.locator("#ns-create").click()
    expect(page.locator("#param-advanced")).to_have_attribute("open", "")
    err = page.locator("[data-field=param-loop_rate_hz] .field-error")
    expect(err).to_contain_text("Must be at most")
    expect(err).not_to_contain_text("less than or equal")
    audit(page, "62_session_form_advanced_error")

    # "repeat last session's settings": the patient's latest session of the protocol that ran
    r = api.post("/sessions", json={"patient_id": p["id"], "protocol": "device_check", "clock": "fast",
                                    "params": {"tare_s": 1, "duration_s": 3, "patient_attached": True}})
    sid = r.json()["id"]
    api.post(f"/sessions/{sid}/start").raise_for_status()
    deadline = time.monotonic() + 30
    while api.get(f"/sessions/{sid}").json()["state"] != "completed":
        assert time.monotonic() < deadline
        time.sleep(0.2)
    page.goto(f"{server.url}/#/sessions/new?patient={p['id']}&protocol=device_check")
    expect(page.locator("#param-duration_s")).to_have_value("10")
    page.locator("#ns-repeat-last").click()
    expect(page.locator("#ns-repeated")).to_contain_text(f"#{sid}")
    expect(page.locator("#param-duration_s")).to_have_value("3")
    expect(page.locator("#param-patient_attached")).to_have_value("true")


def test_virtual_patient_follows_the_record(page: Page, server: LiveServer) -> None:
    """The checklist's logic on a known history (checklist.js): the latest completed session's virtual patient is
    offered first; choosing another one of the same station kind while the record holds its numbers is flagged."""
    page.goto(f"{server.url}/")
    got = page.evaluate("""async () => {
        const m = await import('/static/js/checklist.js');
        const presets = [{id: 'lokomat_s1', station: 'lokomat'}, {id: 'lokomat_s3', station: 'lokomat'},
                         {id: 'vo2_sa', station: 'vo2'}];
        const history = [{id: 9, preset: 'lokomat_s1', state: 'completed'},
                         {id: 8, preset: 'lokomat_s3', state: 'aborted'}];
        const patient = {max_work_rate_w: 27.5, body_mass_kg: 80};
        const checks = (preset) => m.preStartChecks({protocol: 'set', patient, preset, presets, history})
            .filter((c) => c.id === 'virtual-patient').map((c) => c.text);
        return {first: m.presetFromHistory(history, presets), s3: checks('lokomat_s3'), s1: checks('lokomat_s1')};
    }""")
    assert got["first"] == "lokomat_s1"
    assert got["s1"] == []
    assert len(got["s3"]) == 1 and "lokomat_s1 (#9)" in got["s3"][0] and "lokomat_s3" in got["s3"][0]

"""FES trike views in the dashboard (issue 16): a fast fes_identification shows the ARX order table (thesis
Table 3.1) and stores the cadence model; a fast fes_cadence on that stored model shows tracking per segment, the
steps, saturation, the motor-voltage plot and the dose per muscle; on a realtime fes_cadence in its "throttle"
mode the clinician's set point is changed from the live page (and refused with the field's message outside its
bounds), the FES live charts draw, and the change is in the event log with the user."""

from __future__ import annotations

import time
from typing import Any, Iterator

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def _run_fast(api: httpx.Client, body: dict[str, Any], timeout_s: float = 120) -> int:
    r = api.post("/sessions", json={"clock": "fast", **body})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert api.post(f"/sessions/{sid}/start").status_code == 200
    deadline = time.monotonic() + timeout_s
    while (state := api.get(f"/sessions/{sid}").json()["state"]) != "completed":
        assert state in ("running", "created") and time.monotonic() < deadline, state
        time.sleep(0.3)
    return sid


@pytest.fixture
def cleanup(api: httpx.Client) -> Iterator[list[int]]:
    """Sessions a test started: aborted at its end whatever happened (a realtime one holds the trike)."""
    sids: list[int] = []
    yield sids
    for sid in sids:
        if api.get(f"/sessions/{sid}").json()["state"] in ("running", "paused"):
            api.post(f"/sessions/{sid}/abort")


def test_identification_then_cadence_results(page: Page, server: LiveServer, api: httpx.Client,
                                             patient: dict[str, Any]) -> None:
    ident = _run_fast(api, {"patient_id": patient["id"], "protocol": "fes_identification",
                            "preset": "fes_trike_empty", "seed": 2,
                            "params": {"rest_s": 1, "spin_up_s": 4, "prbs_s": 40, "coast_s": 1}})
    login(page, server, "clinician", f"#/sessions/{ident}/results")
    rows = page.locator("#fes-order-table tbody tr")
    expect(rows).to_have_count(12, timeout=15_000)  # arx111 .. arx413, as Table 3.1
    expect(page.locator("#fes-order-table tbody tr[data-selected='1']")).to_have_count(1)
    expect(page.locator("#fes-order-table tbody tr[data-model='arx112'] td").nth(4)).to_have_text("89.0")
    expect(page.locator("#fes-model-vs-eq31")).to_contain_text("-0.7456")
    expect(page.locator("#fes-ident-summary")).to_contain_text("fes_cadence_model")
    audit(page, "40_fes_identification_results")
    # the controller on the model just stored on the patient: square steps
    cad = _run_fast(api, {"patient_id": patient["id"], "protocol": "fes_cadence", "preset": "fes_trike_empty",
                          "seed": 1, "params": {"model": "stored", "reference": "square", "rest_s": 2,
                                                "track_s": 40, "period_s": 20}})
    page.goto(f"{server.url}/#/sessions/{cad}/results")
    expect(page.locator("#fes-segments tbody tr")).to_have_count(4, timeout=15_000)  # the start + 3 levels
    steps = page.locator("#fes-steps tbody tr")
    expect(steps).to_have_count(3)
    for i in range(3):
        rise = float(steps.nth(i).locator("td").nth(2).inner_text())
        assert 1.0 <= rise <= 3.0, rise  # designed: 2 s (10-90 %)
    expect(page.locator("#fes-saturation-summary")).to_contain_text("At a throttle limit for")
    expect(page.locator("#fes-dose tbody tr")).to_have_count(6)
    expect(page.locator("#fes-design")).to_contain_text("published: 1.00")
    expect(page.locator("#fes-voltage-trend canvas").first).to_be_visible()
    assert int(page.locator("#fes-voltage-trend").get_attribute("data-points") or 0) >= 200  # 47 s at 5 Hz
    expect(page.locator("#recorded-plot canvas").first).to_be_visible()  # reference and cadence by default
    audit(page, "41_fes_cadence_results")


def test_the_clinicians_throttle_from_the_live_page(page: Page, server: LiveServer, api: httpx.Client,
                                                    patient: dict[str, Any], rearmed: None,
                                                    cleanup: list[int]) -> None:
    r = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "fes_cadence", "clock": "realtime",
                                    "preset": "fes_trike_empty", "seed": 3,
                                    "params": {"reference": "throttle", "level_rpm": 15, "rest_s": 1,
                                               "track_s": 120}})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    cleanup.append(sid)
    login(page, server, "clinician", f"#/sessions/{sid}/live")
    page.locator("#btn-start").click()
    expect(page.locator("#conn")).to_contain_text("live")
    form = page.locator("#fes-setpoints")
    expect(form).to_be_visible(timeout=15_000)
    expect(page.locator("#sp-reference_rpm-current")).to_have_text("15.0 rpm")
    # outside the bounds: the field's message from the API's 422, nothing changed
    page.locator("#sp-reference_rpm").fill("70")
    page.locator("#sp-reference_rpm-set").click()
    expect(page.locator("#sp-reference_rpm-error")).to_contain_text("within 0-56 rpm")
    expect(page.locator("#sp-reference_rpm-current")).to_have_text("15.0 rpm")
    # within: applied by the session's loop, shown back from its live frames
    page.locator("#sp-reference_rpm").fill("25")
    page.locator("#sp-reference_rpm-set").click()
    expect(page.locator("#sp-reference_rpm-current")).to_have_text("25.0 rpm")
    expect(page.locator("#sp-reference_rpm-error")).to_have_text("")
    expect(page.locator("#fes-reference-now")).to_have_text("25.0", timeout=10_000)
    # the FES charts draw: cadence against reference, throttle, stimulation by angle, torque
    for chart in ("cadence", "voltage", "stim", "torque"):
        expect(page.locator(f"#fes-{chart}-chart canvas").first).to_be_visible()
    # the cadence follows the new reference (the motor spins the empty trike up)
    page.wait_for_function("() => { const c = window.__rehabloop.fesLive.charts.cadence.cols[0];"
                           " return c.length && Math.abs(c[c.length - 1] - 25) < 2; }", timeout=20_000)
    expect(page.locator("#fes-setpoint-history li")).to_have_count(1)
    expect(page.locator("#fes-setpoint-history li").first).to_contain_text("setpoint reference_rpm = 25 rpm")
    expect(page.locator("#fes-setpoint-history li").first).to_contain_text("clinician")
    audit(page, "42_fes_cadence_live_throttle")
    assert api.post(f"/sessions/{sid}/abort").status_code == 200
    events = api.get(f"/sessions/{sid}/events").json()
    sets = [(e["message"], e["username"]) for e in events if e["message"].startswith("setpoint")]
    assert sets == [("setpoint reference_rpm = 25 rpm", "clinician")]


def test_the_stimulation_by_crank_angle_on_a_rider(page: Page, server: LiveServer, api: httpx.Client,
                                                   patient: dict[str, Any], rearmed: None,
                                                   cleanup: list[int]) -> None:
    r = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "fes_cadence", "clock": "realtime",
                                    "preset": "fes_child_sci_a", "seed": 4,
                                    "params": {"session": "clinical", "rest_s": 0, "passive_s": 5,
                                               "zero_watt_s": 120}})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    cleanup.append(sid)
    login(page, server, "clinician", f"#/sessions/{sid}/live")
    page.locator("#btn-start").click()
    expect(page.locator("#fes-stim-chart canvas").first).to_be_visible()
    expect(page.locator("#fes-setpoints")).to_be_hidden()  # no throttle outside the throttle mode
    # once "0 W" stimulates: currents in some crank-angle bins (the windows), none in others
    page.wait_for_function("() => { const c = window.__rehabloop.fesLive.charts.stim.cols;"
                           " return c.some((col) => col.filter((v) => v > 0).length >= 3); }", timeout=30_000)
    bins = page.evaluate("() => window.__rehabloop.fesLive.charts.stim.cols.map("
                         "(col) => col.filter((v) => v !== null && v > 0).length)")
    seen = page.evaluate("() => window.__rehabloop.fesLive.charts.stim.cols.map("
                         "(col) => col.filter((v) => v !== null).length)")
    assert max(bins) < 72 and max(seen) > max(bins), (bins, seen)  # stimulated in the windows only
    audit(page, "43_fes_cadence_live_stimulation")
    assert api.post(f"/sessions/{sid}/abort").status_code == 200

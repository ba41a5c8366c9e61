"""Issue 18 "what to build": the key-variable panel per protocol at the top of the live page, fed known frames
(the shapes the protocols publish: aba_gait_live.py ``cycles``/``display``, vo2_loop.py ``vo2``,
work_rate_feedback.display_frame).  The charts below them are tested on running sessions in
test_browser_clinician_views.py."""

from __future__ import annotations

import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser

MOUNT = """async ([protocol, session]) => {
    const { protocolHooks } = await import('/static/js/protocols/index.js');
    const host = document.createElement('div');
    document.getElementById('main').replaceChildren(host);
    window.__panel = protocolHooks(protocol).live(host, {session});
}"""


def _feed(page: Page, frame: dict) -> None:  # type: ignore[type-arg]
    page.evaluate("(f) => window.__panel.onFrame(f)", frame)


def test_key_variable_panels(page: Page, server: LiveServer) -> None:
    login(page, server)
    # A-B-A: where the trial is, its progress, the cycles, the asymmetry against its band
    page.evaluate(MOUNT, ["aba_gait", {"phases": [{"name": "B", "role": "B", "guide": "trainer"}]}])
    _feed(page, {"phase": "B", "phase_elapsed_s": 90, "phase_duration_s": 360,
                 "live": {"cycles": 41, "display": {"asymmetry_pct": 12.5, "asymmetry_band_pct": [-10, 10]}}})
    expect(page.locator("#aba-where")).to_have_text("B · trainer")
    expect(page.locator("#aba-cycles")).to_have_text("41")
    expect(page.locator("#aba-asym")).to_have_text("12.5")
    expect(page.locator("#aba-band")).to_contain_text("outside")
    assert page.evaluate("() => document.getElementById('aba-progress').value") == pytest.approx(0.25)
    audit(page, "60_live_panel_aba")
    # VO2: the average against the reference and the ideal, the target it sets, the heart rate against its ceiling
    page.evaluate(MOUNT, ["vo2_control", {"phases": []}])
    _feed(page, {"live": {"vo2": {"average_ml_min": 1234.4, "reference_ml_min": 1300, "ideal_ml_min": 1270.2,
                                  "target_w": 41.26, "hr_bpm": 101, "hr_ceiling_bpm": 150}}})
    for sel, text in (("#vo2-avg", "1234"), ("#vo2-ref", "1300"), ("#vo2-ideal", "1270"), ("#vo2-target-w", "41.3"),
                      ("#vo2-hr", "101 / 150")):
        expect(page.locator(sel)).to_have_text(text)
    # SET/IET: target against the estimate the patient sees, and the band it is in
    page.evaluate(MOUNT, ["iet", {"phases": []}])
    _feed(page, {"live": {"display": {"target": 20.0, "estimate": 17.0, "band": [18.0, 22.0], "unit": "W"}}})
    expect(page.locator("#wr-target")).to_have_text("20.0")
    expect(page.locator("#wr-estimate")).to_have_text("17.0")
    expect(page.locator("#wr-band")).to_contain_text("below the band 18.0 to 22.0 W")


def test_3d_view_says_when_there_is_nothing_to_draw(page: Page, server: LiveServer) -> None:
    """Found 10: a session without markers or hip/knee angles gets a sentence, not a floor and a dot."""
    page.goto(f"{server.url}/")
    got = page.evaluate("""async () => { const m = await import('/static/js/views/live.js');
        return [m.hasKinematics([{role: 'marker', part: 'LASI'}]),
                m.hasKinematics([{role: 'joint_angle', part: 'hip'}]),
                m.hasKinematics([{role: 'measured', part: null}, {role: 'joint_angle', part: 'ankle'}]),
                m.hasKinematics([])]; }""")
    assert got == [True, True, False, False]

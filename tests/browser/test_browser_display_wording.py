"""Issue 18, found defect 9: the patient display's wording, drawn from known frames (no session has to run).

- no "Well done!" after an abort or a fault: the end message follows how the session ended;
- plain phase titles from what the phase does (kind, role), not the protocol's engineering title;
- the asymmetry bar's ends are labelled left and right (the marker on the side whose swing is longer);
- no cue and no marker in a baseline A phase (the A of A-B-A has no feedback);
- max effort (no target) shows no "TARGET – W";
- VO2 control shows the oxygen uptake and its goal beside the work rate to follow.
"""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from backend.api.routes.live import display_frame
from tests.browser.conftest import audit
from tests.browser.live_server import LiveServer
from tests.browser.test_browser_display import new_session

pytestmark = pytest.mark.browser

ABA_PHASES = [{"name": "tare", "title": "Tare: ropes slack, patient standing", "kind": "tare", "role": None},
              {"name": "A1", "title": "A: walking before treatment (NDT trainer block)", "kind": "walk", "role": "A1"},
              {"name": "B", "title": "B: walking guided by the NDT trainer", "kind": "guided_walk", "role": "B"},
              {"name": "A2", "title": "A': walking after treatment (NDT trainer block)", "kind": "walk", "role": "A2"}]
BASE = {"type": "frame", "state": "running", "phase_elapsed_s": 10.0, "phase_duration_s": 70.0,
        "sample_wall_time_s": None, "t_s": 10.0}


def _feed(page: Page, **frame: Any) -> None:
    page.evaluate("(f) => window.__rehabloop.display.feed(f)", {**BASE, **frame})


def test_display_frames_carry_vo2_and_the_session_its_phase_kinds(dserver: LiveServer, dapi: httpx.Client) -> None:
    frame = {"state": "running", "phase": "active", "live": {"display": {"target": 30.0}, "vo2": {
        "average_ml_min": 1234.5, "reference_ml_min": 1300.0, "hr_bpm": 101.0, "target_w": 30.0}}}
    assert display_frame(frame)["vo2"] == {"average_ml_min": 1234.5, "reference_ml_min": 1300.0}
    assert "vo2" not in display_frame({"live": {"display": None}})
    sid = new_session(dapi)
    tok = dapi.post(f"/sessions/{sid}/display-token").json()["token"]
    meta = httpx.get(f"{dserver.url}/api/v1/display/{tok}/session").json()
    assert {"kind", "role"} <= set(meta["phases"][0]), meta["phases"]


def test_display_wording_for_the_patient(page: Page, dserver: LiveServer, dapi: httpx.Client) -> None:
    sid = new_session(dapi)
    tok = dapi.post(f"/sessions/{sid}/display-token").json()["token"]
    page.goto(f"{dserver.url}/display/{tok}")
    expect(page.locator("#d-info-text")).to_have_text("Get ready…")
    page.evaluate("(p) => { window.__rehabloop.display.phases = p; window.__rehabloop.display.protocol = 'aba_gait'; }",
                  ABA_PHASES)
    gait = {"asymmetry_pct": 8.0, "asymmetry_band_pct": [-10, 10], "message": "Take longer steps with your left leg",
            "paretic_side": "left"}

    # baseline A: plain title, no cue, no marker (the protocol's frame still carries them)
    _feed(page, phase="A1", patient_view="phase", display=gait)
    expect(page.locator("#d-phase")).to_have_text("Walk as you normally do")
    expect(page.locator("#d-asym")).to_be_hidden()
    expect(page.locator("#d-message")).to_have_text("")
    audit(page, "54_display_baseline_no_feedback")
    # B: the feedback, with the bar's ends labelled; the left (paretic) leg's longer swing is drawn on the left
    _feed(page, phase="B", patient_view="phase", display=gait)
    expect(page.locator("#d-phase")).to_have_text("Walk with the guidance")
    expect(page.locator("#d-asym")).to_be_visible()
    expect(page.locator("#d-asym-left")).to_have_text("◀ LEFT longer")
    expect(page.locator("#d-asym-right")).to_have_text("RIGHT longer ▶")
    expect(page.locator("#d-message")).to_contain_text("left leg")
    left = page.evaluate("() => parseFloat(document.getElementById('d-asym-marker').style.left)")
    assert left == pytest.approx(50 - 50 * 8 / 30, abs=0.01)
    audit(page, "55_display_asymmetry_left_right")
    _feed(page, phase="A2", patient_view="phase", display=gait)
    expect(page.locator("#d-asym")).to_be_hidden()

    # max effort: the patient's own value only, no TARGET number, line or legend key
    page.evaluate("() => { window.__rehabloop.display.phases = [{name: 'bout_1', title: 'Bout 1: maximal effort', "
                  "kind: 'active', role: 'bout'}]; window.__rehabloop.display.protocol = 'max_effort'; }")
    _feed(page, phase="bout_1", patient_view="target",
          display={"unit": "W", "target": None, "estimate": 21.0, "band": None, "scale_max": 60, "message": ""})
    expect(page.locator("#d-phase")).to_have_text("Push as hard as you can")
    expect(page.locator("#d-estimate")).to_have_text("21")
    expect(page.locator(".d-num-target")).to_be_hidden()
    expect(page.locator("#d-target-line")).to_be_hidden()
    expect(page.locator("#d-key-target")).to_be_hidden()
    assert "TARGET" not in page.locator("#d-target").inner_text()
    audit(page, "56_display_max_effort_no_target")

    # VO2 control: the oxygen uptake and its goal beside the work rate
    page.evaluate("() => { window.__rehabloop.display.phases = [{name: 'active', title: 'Active walking: follow the "
                  "target', kind: 'control', role: null}]; window.__rehabloop.display.protocol = 'vo2_control'; }")
    _feed(page, phase="active", patient_view="target", display={"unit": "W", "target": 35.0, "estimate": None},
          vo2={"average_ml_min": 1234.4, "reference_ml_min": 1300.0})
    expect(page.locator("#d-vo2")).to_be_visible()
    expect(page.locator("#d-vo2")).to_contain_text("1234 ml/min")
    expect(page.locator("#d-vo2")).to_contain_text("goal 1300 ml/min")
    expect(page.locator("#d-target-value")).to_have_text("35")
    audit(page, "57_display_vo2_shows_vo2")

    # the end message follows the outcome
    for state, text in (("aborted", "The session has ended."),
                        ("faulted", "The session was stopped. Please wait for your therapist."),
                        ("completed", "Session finished. Well done!")):
        _feed(page, phase="active", patient_view="target", state=state, display=None)
        expect(page.locator("#d-info-text")).to_have_text(text)

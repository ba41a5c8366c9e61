"""Issue 17 item 5-6 (dashboard and display of ``sckafo_walk``), drawn from known data: a 1 kHz orthosis session
takes minutes to simulate, so the views are fed a results object of the shape ``sckafo_results.py`` documents and
live frames of the shape ``sckafo_walk.py`` publishes (``display: {part, cue, fault}``).

- results: the outcome (phase detection accuracy and latency, lock timing) and the controllers side by side (knee
  RMSE overall and per swing part, cadence, stride), the paper's Figs. 13-14 comparison;
- live: each leg's period of the gait cycle and its lock from the detected part (Table 2: the left leg's part i
  is the right's i + 4; own parts 1-5 stance, locked), the sensor fault;
- the patient display: a large stance/swing indicator per leg and a cue; a fault tells the patient to stand still.
"""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer
from tests.browser.test_browser_display import new_session

pytestmark = pytest.mark.browser

RESULTS: dict[str, Any] = {
    "partial": False,
    "controllers": {k: {"phase": f"walk_{p}", "knee_rmse_deg": rmse, "max_abs_v": 1.9,
                        "by_part": [{"part": "initial_swing", "rmse_deg": rmse * 1.2, "n": 900},
                                    {"part": "mid_swing", "rmse_deg": rmse, "n": 800},
                                    {"part": "terminal_swing", "rmse_deg": rmse * 0.8, "n": 900}]}
                    for k, p, rmse in (("i_alpha_pd", "ipd", 1.25), ("pi_lambda", "pi", 1.5), ("pid", "pid", 2.0))},
    "gait": {"i_alpha_pd": {"steps": 40, "cadence_steps_min": 80.0, "stride_s_mean": 1.5, "stride_s_sd": 0.1}},
    "phase_detection": {"accuracy": 0.9512, "latency_ms": 23.0, "changes": 200, "detected": 198},
    "lock": {"locked_in_swing_s": 0.0, "unlocked_in_stance_s": 0.0, "lock_after_heel_strike_ms": 31.0,
             "release_after_toe_off_ms": 44.0},
    "paper_simulation": {"paper_mse": {"pi_lambda": 0.0025, "i_alpha_pd": 0.0031},
                         "i_alpha_pd": {"mse_rad2": 5.4e-5, "rmse_deg": 0.42},
                         "pi_lambda": {"mse_rad2": 2.2e-5, "rmse_deg": 0.27}},
    "alarms": [],
}


def test_sckafo_results_and_live_panel(page: Page, server: LiveServer) -> None:
    login(page, server)
    page.evaluate("""async (r) => {
        const { protocolHooks } = await import('/static/js/protocols/index.js');
        const hooks = protocolHooks('sckafo_walk');
        const main = document.getElementById('main'); main.replaceChildren();
        const box = document.createElement('section'); box.className = 'card'; box.setAttribute('aria-label', 'x');
        main.append(box);
        hooks.summary(box, r, {session: {protocol: 'sckafo_walk'}});
        hooks.results(box, r, {});
        const liveHost = document.createElement('div'); main.append(liveHost);
        window.__sck = hooks.live(liveHost, {});
        window.__sckTrend = hooks.trend(r);
    }""", RESULTS)
    expect(page.locator("#sckafo-summary [data-outcome=accuracy] td")).to_have_text("95.1 %")
    expect(page.locator("#sckafo-summary [data-outcome=latency] td")).to_have_text("23 ms")
    rows = page.locator("#sckafo-controllers tbody tr")
    expect(rows).to_have_count(3)
    expect(page.locator("#sckafo-controllers tr[data-controller=i_alpha_pd]")).to_contain_text("1.25°")
    expect(page.locator("#sckafo-controllers tr[data-controller=i_alpha_pd]")).to_contain_text("80.0")
    expect(page.locator("#sckafo-controllers tr[data-controller=i_alpha_pd] td").nth(1)).to_have_text("1.50°")
    expect(page.locator("#sckafo-paper tbody tr")).to_have_count(2)
    trend = page.evaluate("() => window.__sckTrend.map((m) => m.metric + ':' + m.unit)")
    assert trend == ["rmse_i_alpha_pd:deg", "rmse_pi_lambda:deg", "rmse_pid:deg", "detection_accuracy:%"]
    # part 6 of the cycle: the right leg's initial swing (free), the left leg's own part 2 (mid stance, locked)
    page.evaluate("() => window.__sck.onFrame({live: {display: {part: 6, cue: 2, fault: 0}}})")
    expect(page.locator("#sckafo-period-right")).to_have_text("initial swing")
    expect(page.locator("#sckafo-lock-right")).to_contain_text("free")
    expect(page.locator("#sckafo-period-left")).to_have_text("mid stance")
    expect(page.locator("#sckafo-lock-left")).to_contain_text("locked")
    expect(page.locator("#sckafo-fault")).to_be_hidden()
    page.evaluate("() => window.__sck.onFrame({live: {display: {part: 1, cue: 2, fault: 1}}})")
    expect(page.locator("#sckafo-fault")).to_be_visible()
    audit(page, "58_sckafo_results_and_live_panel")


def test_sckafo_patient_display(page: Page, dserver: LiveServer, dapi: httpx.Client) -> None:
    sid = new_session(dapi)
    tok = dapi.post(f"/sessions/{sid}/display-token").json()["token"]
    page.goto(f"{dserver.url}/display/{tok}")
    expect(page.locator("#d-info-text")).to_have_text("Get ready…")
    page.evaluate("""() => { const v = window.__rehabloop.display; v.protocol = 'sckafo_walk';
        v.phases = [{name: 'walk_ipd', title: 'Walking, I^alpha(PD)', kind: 'walk', role: 'i_alpha_pd'}]; }""")
    base = {"type": "frame", "state": "running", "phase": "walk_ipd", "patient_view": "phase", "phase_elapsed_s": 5.0,
            "phase_duration_s": 30.0, "sample_wall_time_s": None, "t_s": 20.0}
    page.evaluate("(f) => window.__rehabloop.display.feed(f)", {**base, "display": {"part": 6, "cue": 2, "fault": 0}})
    expect(page.locator("#d-phase")).to_have_text("Walk")
    expect(page.locator("#d-gait")).to_be_visible()
    expect(page.locator("#d-leg-right-state")).to_have_text("SWING")
    expect(page.locator("#d-leg-left-state")).to_have_text("STANCE")
    expect(page.locator("#d-message")).to_have_text("Walk with your crutches")
    audit(page, "59_display_sckafo_walking")
    page.evaluate("(f) => window.__rehabloop.display.feed(f)", {**base, "display": {"part": 2, "cue": 2, "fault": 1}})
    expect(page.locator("#d-message")).to_have_text("Stop and stand still: both knees are locked")

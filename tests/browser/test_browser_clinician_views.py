"""Issue 18, found defects 1, 5, 6 and 7: the clinician's dashboard as a clinician reads a session.

1. a VO2 control session is created from the form with its default settings (the untouched optional custom-model
   group is not sent);
5. the results pages plot the key variables by default: max effort's estimate (not its 500 W ceiling), SET/IET
   target against estimate, VO2 control's VO2 against its reference, VO2 identification's model against the
   measurement;
6. live VO2 charts draw the 20 s average (its window comes from the stream's rate or the protocol, not a fixed 10 s);
7. the live page is ordered by the channels' roles: the protocol's key variables first (gait asymmetry with its
   band, rope force against reference), motor commands after, flags as 0/1 step charts, markers and their values
   folded away, the control loop's timing events folded into one line.
"""

from __future__ import annotations

import json
import math
import time
import uuid
from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login, rearm_all, run_fast
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def _patient(api: httpx.Client, **extra: Any) -> dict[str, Any]:
    body = {"code": f"C{uuid.uuid4().hex[:6].upper()}", "paretic_side": "right", "body_mass_kg": 72.0, **extra}
    r = api.post("/patients", json=body)
    r.raise_for_status()
    return r.json()


def _run_fast(api: httpx.Client, pid: int, protocol: str, preset: str, params: dict[str, Any], seed: int = 1) -> int:
    return run_fast(api, pid, protocol, preset, params, seed=seed)


def _abort(api: httpx.Client, sid: int) -> None:
    if api.get(f"/sessions/{sid}").json()["state"] in ("created", "running", "paused"):
        api.post(f"/sessions/{sid}/abort", json={"reason": "test over"})


def _results_plot(page: Page) -> dict[str, Any]:
    """Labels and value range of the recorded-signals plot the results page drew by default."""
    page.wait_for_function("() => window.__rehabloop.resultsPlot && document.querySelector('#recorded-plot canvas')")
    return page.evaluate("""() => { const u = window.__rehabloop.resultsPlot;
        const vals = u.data.slice(1).flat().filter((v) => typeof v === 'number');
        return {labels: u.series.slice(1).map((s) => s.label), max: Math.max(...vals), n: vals.length}; }""")


# ------------------------------------------------------------------------------------------------------ defect 1
def test_vo2_control_created_from_the_form_with_default_settings(page: Page, server: LiveServer,
                                                                 api: httpx.Client) -> None:
    p = _patient(api, max_work_rate_w=98, vo2_peak_ml_min=3456)
    login(page, server, hash_=f"#/sessions/new?patient={p['id']}")
    page.locator("#ns-protocol").select_option("vo2_control")
    expect(page.locator("#ns-preset")).to_have_value("vo2_sa")
    with page.expect_request(lambda r: r.url.endswith("/api/v1/sessions") and r.method == "POST") as req:
        page.locator("#ns-create").click()
    sent = json.loads(req.value.post_data or "{}")
    assert "custom_model" not in sent["params"], sent["params"]
    # the optional custom model is shown pre-filled with its inner defaults, and marked optional
    expect(page.locator("fieldset[data-optional] legend", has_text="optional")).to_have_count(1)
    expect(page.locator("#session-state")).to_have_text("created")
    sid = int(page.url.split("/sessions/")[1].split("/")[0])
    assert api.get(f"/sessions/{sid}").json()["params"]["design_model"] == "auto"
    # a group the clinician did change is still sent (here: incomplete, so the server names the missing fields)
    page.goto(f"{server.url}/#/sessions/new?patient={p['id']}")
    page.locator("#ns-protocol").select_option("vo2_control")
    page.locator("#param-design_model").fill("custom")
    page.locator("#param-advanced > summary").click()  # the custom model is an advanced setting (found 13)
    page.locator("#param-custom_model-label").fill("from the lab")
    with page.expect_request(lambda r: r.url.endswith("/api/v1/sessions") and r.method == "POST") as req2:
        page.locator("#ns-create").click()
    assert json.loads(req2.value.post_data or "{}")["params"]["custom_model"]["label"] == "from the lab"
    expect(page.locator("[data-field=param-custom_model-A] .field-error")).to_contain_text("required")
    _abort(api, sid)


# ------------------------------------------------------------------------------------------------------ defect 5
def test_results_pages_plot_the_key_variables_by_default(page: Page, server: LiveServer, api: httpx.Client) -> None:
    loko = _patient(api, body_mass_kg=102.0)
    me = _run_fast(api, loko["id"], "max_effort", "lokomat_s1",
                   {"rest_s": 5, "passive_s": 60, "bouts": 2, "bout_s": 8, "bout_settle_s": 3, "recovery_s": 15})
    set_ = _run_fast(api, loko["id"], "set", "lokomat_s1",
                     {"rest_s": 5, "passive_s": 60, "active_s": 60, "final_passive_s": 20, "tracking_settle_s": 20})
    iet = _run_fast(api, loko["id"], "iet", "lokomat_s1", {})
    vp = _patient(api, max_work_rate_w=98, vo2_peak_ml_min=3456)
    ident = _run_fast(api, vp["id"], "vo2_identification", "vo2_sa",
                      {"rest_s": 20, "passive_s": 60, "prbs_s": 420, "discard_s": 20, "settle_s": 10,
                       "passive_vo2_window_s": 40})
    ctl = _run_fast(api, vp["id"], "vo2_control", "vo2_sa",
                    {"rest_s": 20, "passive_s": 60, "armed_s": 40, "active_s": 120, "square_period_s": 120,
                     "settle_s": 10, "passive_vo2_window_s": 40})

    # max effort: the bouts' work-rate estimate, not the 500 W ceiling that flattened it
    login(page, server, hash_=f"#/sessions/{me}/results")
    plot = _results_plot(page)
    assert plot["labels"] and not any("target" in lab for lab in plot["labels"]), plot
    assert all(lab.startswith("work_rate_estimate") for lab in plot["labels"]), plot
    assert plot["max"] < 200, plot
    audit(page, "40_max_effort_results_key_plot")

    # SET and IET: target against the estimate
    for sid in (set_, iet):
        page.goto(f"{server.url}/#/sessions/{sid}/results")
        expect(page.locator("#report-title")).to_contain_text(f"#{sid}")
        plot = _results_plot(page)
        assert any(lab.endswith("target w") for lab in plot["labels"]), plot
        assert any("corrected w" in lab for lab in plot["labels"]), plot
        assert len(plot["labels"]) == 2, plot
    audit(page, "41_iet_results_target_vs_estimate")

    # VO2 control: the 20 s VO2 average against its reference and ideal response
    page.goto(f"{server.url}/#/sessions/{ctl}/results")
    expect(page.locator("#report-title")).to_contain_text(f"#{ctl}")
    plot = _results_plot(page)
    assert {"vo2_loop · vo2 avg ml min", "vo2_loop · reference ml min", "vo2_loop · ideal ml min"} <= set(
        plot["labels"]), plot
    # which model the RST was designed on, and the check over that model's uncertainty (issue 15)
    res = api.get(f"/sessions/{ctl}/results").json()
    summary = page.locator("#vo2-control-summary")
    expect(summary.locator("tr[data-outcome='designed_on'] td")).to_contain_text(res["design_model"]["source"])
    check = res["arming"]["uncertainty"]
    expect(summary.locator("tr[data-outcome='uncertainty_check'] td")).to_contain_text(
        ("passed" if check["passed"] else "failed") if check["checked"] else "not checked")
    audit(page, "42_vo2_control_results_vo2_vs_reference")

    # VO2 identification: the selected model simulated against the measured VO2
    page.goto(f"{server.url}/#/sessions/{ident}/results")
    expect(page.locator("#vo2-model-fit canvas").first).to_be_visible(timeout=15_000)
    fit = page.evaluate("""() => { const u = window.__rehabloop.vo2ModelPlot;
        return {labels: u.series.slice(1).map((s) => s.label), data: u.data.slice(1)}; }""")
    assert fit["labels"] == ["measured VO2 (ml/min)", "model VO2 (ml/min)"]
    measured, model = fit["data"]
    assert len(measured) == len(model) >= 10 and all(math.isfinite(v) for v in model)
    # the model runs around the measured operating point (not deviations from it, not zeros)
    assert abs(sum(model) / len(model) - sum(measured) / len(measured)) < 0.5 * (sum(measured) / len(measured))
    audit(page, "43_vo2_identification_model_vs_measured")


# ------------------------------------------------------------------------------------------------------ defect 6
def test_live_vo2_chart_draws_the_20s_average_over_the_session(page: Page, server: LiveServer, api: httpx.Client,
                                                               rearmed: None) -> None:
    p = _patient(api, max_work_rate_w=98, vo2_peak_ml_min=3456)
    r = api.post("/sessions", json={"patient_id": p["id"], "protocol": "vo2_identification", "clock": "realtime",
                                    "preset": "vo2_sa", "seed": 3,
                                    "params": {"rest_s": 60, "passive_s": 60, "prbs_s": 420, "discard_s": 20}})
    assert r.status_code == 201, r.text
    sid = int(r.json()["id"])
    try:
        login(page, server, hash_=f"#/sessions/{sid}/live")
        page.locator("#btn-start").click()
        expect(page.locator("#session-state")).to_have_text("running")
        card = page.locator("#charts .chart-card[data-group='vo2_loop|ml/min']")
        expect(card).to_have_count(1, timeout=40_000)
        # the VO2 chart is the first chart, and keeps the whole session (a 20 s average at a 10 s window: 1 point)
        expect(page.locator("#charts .chart-card").first).to_have_attribute("data-group", "vo2_loop|ml/min")
        expect(card).to_have_attribute("data-window", "Infinity")
        expect(card.locator("select.window-select")).to_have_value("Infinity")
        deadline = time.monotonic() + 60
        drawn: dict[str, Any] = {}
        while time.monotonic() < deadline:
            drawn = page.evaluate("""() => { const g = window.__rehabloop.charts.groups.get('vo2_loop|ml/min');
                if (!g || !g.plot) return {};
                const i = g.keys.indexOf('vo2_loop.vo2_avg_ml_min');
                return {n: i < 0 ? 0 : g.plot.data[i + 1].filter((v) => typeof v === 'number').length,
                        rate: g.rateHz}; }""")
            if drawn.get("n", 0) >= 2:
                break
            page.wait_for_timeout(1000)
        assert drawn.get("n", 0) >= 2 and drawn["rate"] < 1, drawn  # a slow stream: drawn with its points
        # the breath-by-breath VO2 follows it, also over the whole session
        expect(page.locator("#charts .chart-card").nth(1)).to_have_attribute("data-group", "breath|ml/min")
        audit(page, "44_live_vo2_identification")
    finally:
        _abort(api, sid)


# ------------------------------------------------------------------------------------------------------ defect 7
def test_live_page_is_ordered_by_role_with_markers_folded(page: Page, server: LiveServer, api: httpx.Client,
                                                          rearmed: None) -> None:
    p = _patient(api)
    r = api.post("/sessions", json={"patient_id": p["id"], "protocol": "aba_gait", "clock": "realtime",
                                    "preset": "ndt_patient_2", "seed": 2,
                                    "params": {"visit": "single", "a1_s": 60, "b_s": 60, "a2_s": 60}})
    assert r.status_code == 201, r.text
    sid = int(r.json()["id"])
    try:
        login(page, server, hash_=f"#/sessions/{sid}/live")
        page.locator("#btn-start").click()
        expect(page.locator("#session-state")).to_have_text("running")
        cards = page.locator("#charts > .chart-card")
        expect(page.locator("#charts .chart-card[data-group='force_ref|lb']")).to_have_count(1, timeout=40_000)
        expect(page.locator("#charts .chart-card[data-group='gait_cycles|%']")).to_have_count(1, timeout=40_000)
        groups = [c.get_attribute("data-group") or "" for c in cards.all()]
        # the protocol's key variables first: asymmetry per cycle, then the rope force against its reference
        assert groups[:2] == ["gait_cycles|%", "force_ref|lb"], groups
        # the motor commands (kHz) come after every measurement
        ranks = [int(c.get_attribute("data-rank") or 0) for c in cards.all()]
        assert ranks == sorted(ranks), list(zip(groups, ranks))
        commands = [g for g in groups if g.endswith("|kHz")]
        assert commands and groups.index(commands[0]) > groups.index("force_ref|lb"), groups
        expect(page.locator(f"#charts .chart-card[data-group='{commands[0]}'] h3")).to_contain_text("(kHz)")
        # the asymmetry chart has its band around symmetry
        band = page.evaluate("() => window.__rehabloop.charts.groups.get('gait_cycles|%').band")
        assert band == {"lo": -10, "hi": 10}
        # on/off flags: 0/1 step charts, not 0-100 axes
        flags = page.evaluate("""() => [...window.__rehabloop.charts.groups.values()].filter((g) => g.flag)
            .map((g) => ({id: g.id, range: g.plot ? [g.plot.scales.y.min, g.plot.scales.y.max] : null}))""")
        assert flags, "the NDT station streams overload flags"
        for f in flags:
            if f["range"] is not None:
                assert -0.5 <= f["range"][0] and f["range"][1] <= 1.5, f
        # the latest values in the same order: the key variables first, the motor commands after the forces
        keys = page.locator("#values > tbody:not([hidden]) tr").evaluate_all("(rows) => rows.map((r) => r.dataset.key)")
        assert keys[0].startswith("gait_cycles."), keys
        first_command = next(i for i, k in enumerate(keys) if k.startswith("commands."))
        assert first_command > max(i for i, k in enumerate(keys) if k.startswith("force_ref.")), keys
        # one sample per gait cycle: the asymmetry chart shows its points (a lone sample has no line)
        assert page.evaluate("() => window.__rehabloop.charts.groups.get('gait_cycles|%').rateHz") <= 1
        # bookkeeping values (the governor's admitted fraction) are charted in the collapsed raw section
        expect(page.locator("#raw-streams")).to_be_visible()
        expect(page.locator("#raw-streams")).not_to_have_attribute("open", "")
        expect(page.locator("#charts-raw .chart-card[data-group='governor|fraction']")).to_have_count(1)
        audit(page, "45_live_aba_gait_ordered")
        # the control loop's timing events fold into one line (the events list is for what happened)
        folded = page.evaluate("""async () => { const m = await import('/static/js/views/live.js');
            const ev = (id, kind, message) => ({id, kind, message, t_s: id, at: '', username: null});
            return m.foldEvents([ev(1, 'command', 'start'), ev(2, 'timing', 'control loop woke 5.1 ms late'),
              ev(3, 'timing', 'control loop woke 6.0 ms late'), ev(4, 'phase', 'B'),
              ev(5, 'timing', 'control loop woke 7.2 ms late')]).map((e) => e.kind + ': ' + e.message); }""")
        assert folded == ["command: start", "phase: B",
                          "timing: 3 control-loop timing events, latest: control loop woke 7.2 ms late"], folded
    finally:
        _abort(api, sid)
        rearm_all(server)


def test_live_markers_are_folded_away(page: Page, server: LiveServer, api: httpx.Client, patient: dict[str, Any],
                                      rearmed: None) -> None:
    """The bench's motion capture: its 12 marker coordinates are charted in the collapsed raw section and their
    values folded in the table (the load cells stay in view)."""
    r = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check", "clock": "realtime",
                                    "preset": "bench", "params": {"tare_s": 1, "duration_s": 30}})
    assert r.status_code == 201, r.text
    sid = int(r.json()["id"])
    try:
        login(page, server, hash_=f"#/sessions/{sid}/live")
        page.locator("#btn-start").click()
        expect(page.locator("#session-state")).to_have_text("running")
        expect(page.locator("#charts-raw .chart-card[data-group='mocap|mm|x']")).to_have_count(1, timeout=15_000)
        expect(page.locator("#charts > .chart-card[data-group^='mocap']")).to_have_count(0)
        expect(page.locator("#raw-streams")).not_to_have_attribute("open", "")
        expect(page.locator("#values tr[data-key='mocap.RHEE_z_mm']")).to_be_hidden()
        expect(page.locator("#values tr[data-key='load_cells.left_force_lb']")).to_be_visible()
        toggle = page.locator("#values-markers-toggle")
        expect(toggle).to_have_text("Show 12 marker values")
        toggle.click()
        expect(page.locator("#values tr[data-key='mocap.RHEE_z_mm']")).to_be_visible()
        expect(toggle).to_have_attribute("aria-expanded", "true")
        audit(page, "46_live_markers_folded")
    finally:
        _abort(api, sid)
        rearm_all(server)


# ------------------------------------------------------------------------------------------------------ defect 2
def test_station_in_use_running_indicator_and_leaving_a_live_page(page: Page, server: LiveServer,
                                                                  api: httpx.Client, patient: dict[str, Any],
                                                                  rearmed: None) -> None:
    r = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check", "clock": "realtime",
                                    "preset": "bench", "params": {"tare_s": 1, "duration_s": 60}})
    assert r.status_code == 201, r.text
    sid = int(r.json()["id"])
    api.post(f"/sessions/{sid}/start").raise_for_status()
    try:
        login(page, server, hash_="#/stations")
        row = page.locator("[data-station=bench]")
        expect(row).to_contain_text("in use")
        expect(page.locator("#station-session-bench")).to_have_text(f"in use by #{sid} (clinician)")
        indicator = page.locator("#running-indicator")
        expect(indicator).to_be_visible()
        expect(indicator).to_contain_text("running")
        audit(page, "47_stations_in_use")
        # the indicator leads to the live page; leaving it while the session runs says so, with the way back
        page.locator("#station-session-bench a").click()
        expect(page.locator("#session-state")).to_have_text("running")
        expect(page.locator("[data-banner=left-live]")).to_have_count(0)
        page.locator("#nav a", has_text="Patients").click()
        warning = page.locator("[data-banner=left-live]")
        expect(warning).to_contain_text(f"session #{sid}")
        expect(warning).to_contain_text("still running")
        audit(page, "48_left_a_running_live_page")
        warning.locator("button").click()
        expect(page.locator("#session-state")).to_have_text("running")
        expect(warning).to_have_count(0)
        # ended: the station is free again, the indicator goes
        page.locator("#btn-abort").click()
        page.locator("#confirm-ok").click()
        expect(page.locator("#session-state")).to_have_text("aborted")
        expect(indicator).to_be_hidden()
        page.locator("#nav a", has_text="Stations").click()
        expect(page.locator("[data-station=bench]")).to_contain_text("ready")
        expect(page.locator("#station-session-bench")).to_have_text("–")
    finally:
        _abort(api, sid)

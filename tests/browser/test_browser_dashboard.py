"""The clinician dashboard in headless Chromium: login and roles, patients, a live device_check session (chart draws,
pause/resume, e-stop), results, CSV export and the printable report, re-arming, the idle-timeout warning.

Every page is photographed (test-artifacts/screenshots/) and audited for accessibility (conftest.audit).
"""

from __future__ import annotations

import csv
import io
import re
import time
from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import SCREENSHOTS, audit, login, rearm_all
from tests.browser.live_server import PASSWORDS, LiveServer

pytestmark = pytest.mark.browser


def chart_points(page: Page) -> dict[str, int]:
    """Points currently held by each live chart (the uPlot data of the dashboard)."""
    return page.evaluate("""() => {
        const c = window.__rehabloop.charts; const out = {};
        if (!c) return out;
        for (const [id, g] of c.groups) out[id] = g.plot ? g.plot.data[0].length : 0;
        return out; }""")


def drawn_until(page: Page) -> float:
    """Newest session time drawn in the load-cell chart."""
    return page.evaluate("""() => { const g = window.__rehabloop.charts.groups.get('load_cells|lb');
        return g && g.plot && g.plot.data[0].length ? g.plot.data[0][g.plot.data[0].length - 1] : -1; }""")


def wait_state(api: httpx.Client, sid: int, state: str, timeout_s: float = 10.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        s = api.get(f"/sessions/{sid}").json()
        if s["state"] == state or time.monotonic() > deadline:
            return s
        time.sleep(0.1)


# ---------------------------------------------------------------------------------------------------- login, roles
def test_login_by_keyboard_and_role_aware_menus(page: Page, server: LiveServer) -> None:
    page.goto(server.url + "/")
    expect(page.locator("#login-username")).to_be_focused()
    expect(page.locator("#estop")).to_be_hidden()
    expect(page.locator("#estop-note")).to_contain_text("hardware stop")
    audit(page, "01_login")
    # wrong password: refused, the message is shown, focus back in the password field
    page.keyboard.type("clinician")
    page.keyboard.press("Tab")
    page.keyboard.type("not-the-password")
    page.keyboard.press("Enter")
    expect(page.locator("#login-error")).to_have_text("Wrong username or password.")
    expect(page.locator("#login-password")).to_be_focused()
    page.keyboard.type(PASSWORDS["clinician"])
    page.keyboard.press("Enter")
    expect(page.locator("#whoami")).to_have_text("clinician")
    nav = page.locator("#nav a")
    expect(nav).to_have_text(["Patients", "Sessions", "Gait analysis", "Stations"])
    expect(page.locator("#new-patient")).to_be_visible()
    # from the top of the page: the skip link, then the E-STOP, then the menu.  The router moves the focus to the
    # main region once a view has rendered; wait for that first so it cannot race the key presses on a busy machine
    page.wait_for_function("() => document.activeElement && document.activeElement.id === 'main'")
    page.evaluate("""() => { document.activeElement.blur(); document.body.tabIndex = -1; document.body.focus();
                             document.body.removeAttribute('tabindex'); }""")
    page.keyboard.press("Tab")
    expect(page.locator(".skip-link")).to_be_focused()
    page.keyboard.press("Tab")
    expect(page.locator("#estop")).to_be_focused()
    page.keyboard.press("Tab")
    expect(page.locator("#nav a").first).to_be_focused()
    audit(page, "02_patients_clinician")
    page.locator("#logout").click()
    expect(page.locator("#login-username")).to_be_visible()

    login(page, server, "researcher")
    expect(page.locator("#new-patient")).to_have_count(0)  # researchers read patients, they do not create them
    expect(page.locator("#nav a")).to_have_text(["Patients", "Sessions", "Gait analysis", "Stations"])
    page.locator("#logout").click()

    login(page, server, "admin")
    expect(page.locator("#nav a")).to_have_text(["Patients", "Sessions", "Gait analysis", "Stations", "Users",
                                                 "Audit"])
    page.locator("#nav a", has_text="Users").click()
    page.locator("#nu-username").fill("physio2")
    page.locator("#nu-password").fill("short")
    page.locator("#user-form button[type=submit]").click()
    expect(page.locator("[data-field=nu-password] .field-error")).to_contain_text("at least 10 characters")
    page.locator("#nu-password").fill("a-long-enough-password")
    page.locator("#user-form button[type=submit]").click()
    expect(page.locator("#users-table")).to_contain_text("physio2")
    audit(page, "03_users_admin")


# ---------------------------------------------------------------------------------------------------- patients
def test_create_and_edit_patient_with_field_errors(page: Page, server: LiveServer) -> None:
    login(page, server)
    page.locator("#new-patient").click()
    expect(page.locator("#patient-form")).to_be_visible()
    page.locator("#pf-code").fill("Ann Smith")  # a name, not a code: refused by the server's pattern
    page.locator("#pf-body_mass_kg").fill("5")  # below 15 kg
    page.locator("#pf-paretic_side").select_option("left")
    page.locator("#pf-save").click()
    code_err = page.locator("[data-field=pf-code] .field-error")
    mass_err = page.locator("[data-field=pf-body_mass_kg] .field-error")
    # in words, never the server's regular expression (issue 18, found 13)
    expect(code_err).to_have_text("Use only letters, digits, _ - (no spaces).")
    expect(mass_err).to_contain_text("at least 15")
    expect(page.locator("#pf-code")).to_have_attribute("aria-invalid", "true")
    audit(page, "04_patient_form_errors")
    page.locator("#pf-code").fill("P-EDIT-1")
    page.locator("#pf-body_mass_kg").fill("64.5")
    page.locator("#pf-max_work_rate_w").fill("38")
    page.locator("#pf-save").click()
    expect(page.locator("h1")).to_have_text("Patient P-EDIT-1")
    expect(page.locator("text=64.5 kg")).to_be_visible()
    # the same code again is a conflict, shown at the code field
    page.locator("#nav a", has_text="Patients").click()
    page.locator("#new-patient").click()
    page.locator("#pf-code").fill("P-EDIT-1")
    page.locator("#pf-save").click()
    expect(page.locator("[data-field=pf-code] .field-error")).to_contain_text("exists")
    # edit
    page.goto(server.url + "/#/patients")
    page.locator("#patient-search").fill("EDIT")
    expect(page.locator("#patients-table tbody tr")).to_have_count(1)
    expect(page.locator("#patient-count")).to_contain_text("1 patient")
    page.locator("#patients-table a", has_text="P-EDIT-1").click()
    page.locator("#edit-patient").click()
    expect(page.locator("#pf-body_mass_kg")).to_have_value("64.5")
    page.locator("#pf-vo2_peak_ml_min").fill("1850")
    page.locator("#pf-notes").fill("tolerates 30 % BWS")
    page.locator("#pf-save").click()
    expect(page.locator("text=1850 ml/min")).to_be_visible()
    expect(page.locator("text=tolerates 30 % BWS")).to_be_visible()
    audit(page, "05_patient_page")


# ---------------------------------------------------------------------------------------------------- live session
def test_live_device_check_pause_resume_estop_results_csv_report_rearm(
        page: Page, server: LiveServer, api: httpx.Client, patient: dict[str, Any], rearmed: None) -> None:
    login(page, server, hash_=f"#/patients/{patient['id']}")
    page.locator("#new-session").click()
    expect(page.locator("#ns-patient")).to_have_value(str(patient["id"]))
    page.locator("#ns-protocol").select_option("device_check")
    expect(page.locator("#ns-preset")).to_have_value("bench")
    page.locator("#param-tare_s").fill("1")
    page.locator("#param-duration_s").fill("9999")  # above the schema's 600 s: the server says so at the field
    page.locator("#ns-create").click()
    expect(page.locator("[data-field=param-duration_s] .field-error")).to_contain_text("at most 600")  # in words
    audit(page, "06_new_session_error")
    page.locator("#param-duration_s").fill("20")
    page.locator("#ns-create").click()

    expect(page.locator("#session-state")).to_have_text("created")
    sid = int(page.url.split("/sessions/")[1].split("/")[0])
    expect(page.locator("#countdown")).to_have_text("0:21")
    expect(page.locator("#btn-pause")).to_be_disabled()
    page.locator("#btn-start").click()
    expect(page.locator("#session-state")).to_have_text("running")
    expect(page.locator("#conn")).to_contain_text("live")

    # the chart draws new data: the newest drawn sample time moves on
    expect(page.locator("[data-group='load_cells|lb'] canvas")).to_have_count(1, timeout=15_000)
    t1 = _wait_drawn(page, 0.5)
    page.wait_for_timeout(700)
    t2 = drawn_until(page)
    assert t2 > t1 + 0.3, (t1, t2)
    points = chart_points(page)
    assert {"load_cells|lb", "mocap|mm|x", "mocap|mm|y", "mocap|mm|z"} <= set(points)
    assert points["load_cells|lb"] > 20
    expect(page.locator("#values tr[data-key='load_cells.left_force_lb'] td.num")).not_to_have_text("–")
    # unit, side and role come from the channel descriptors the socket sent first (issue 12), not the name
    left_row = page.locator("#values tr[data-key='load_cells.left_force_lb']")
    expect(left_row).to_have_attribute("data-role", "force")
    expect(left_row.locator("th")).to_have_class(re.compile(r"\bside-left\b"))
    expect(left_row.locator("td").last).to_have_text("lb")
    right_marker = page.locator("#values tr[data-key='mocap.RHEE_z_mm'] th")
    expect(right_marker).to_have_class(re.compile(r"\bside-right\b"))
    expect(page.locator("#values tr[data-key='tared.right_force_lb_tared']")).to_have_attribute("data-role",
                                                                                                "tared_force")
    described = page.evaluate(
        "() => window.__rehabloop.live.channels.find((c) => c.key === 'mocap.LASI_x_mm')")
    assert described["role"] == "marker" and described["part"] == "LASI" and described["axis"] == "x"
    expect(page.locator("[data-banner=stale]")).to_have_count(0)
    audit(page, "07_live_running")

    # pause and resume
    page.locator("#btn-pause").click()
    expect(page.locator("#session-state")).to_have_text("paused")
    expect(page.locator("[data-banner=ended]")).to_contain_text("paused")
    assert wait_state(api, sid, "paused")["state"] == "paused"
    expect(page.locator("#btn-advance")).to_be_enabled()
    audit(page, "08_live_paused")
    page.locator("#btn-resume").click()
    expect(page.locator("#session-state")).to_have_text("running")
    assert wait_state(api, sid, "running")["state"] == "running"
    t3 = drawn_until(page)
    page.wait_for_timeout(500)
    assert drawn_until(page) > t3

    # latency of what was drawn, sensor to screen (the bench measures it properly)
    lat = page.evaluate("() => window.__rehabloop.metrics.samples.dashboard.slice()")
    assert len(lat) > 20 and 0 < sorted(lat)[len(lat) // 2] < 250, lat[:10]

    # the e-stop: one click, no confirmation
    page.locator("#estop").click()
    expect(page.locator("[data-banner=estop]")).to_contain_text("EMERGENCY STOP done")
    expect(page.locator("#session-state")).to_have_text("aborted")
    expect(page.locator("[data-banner=ended]")).to_contain_text("estop")
    s = api.get(f"/sessions/{sid}").json()
    assert (s["state"], s["reason"]) == ("aborted", "estop")
    expect(page.locator("#alarm-list")).to_contain_text("emergency stop")
    audit(page, "09_live_estopped")

    # results of the stopped session, CSV export
    page.locator("#results-link").click()
    expect(page.locator("#report-title")).to_contain_text(f"#{sid}")
    expect(page.locator("#report-patient")).to_have_text(patient["code"])
    expect(page.locator("#report-user")).to_have_text("clinician")
    expect(page.locator("#settings-table")).to_contain_text("20 s")
    expect(page.locator("#verdict")).to_be_visible()
    # the runner's own account of its deadlines (a real-time session), as the API gives it
    timing = api.get(f"/sessions/{sid}/results").json()["loop_timing"]
    assert timing["ticks"] > 100 and timing["period_ms"] == 5.0  # device_check runs at 200 Hz
    expect(page.locator("#timing-missed")).to_have_text(str(timing["missed_deadlines"]))
    assert float(page.locator("#timing-max").inner_text().removesuffix(" ms")) == timing["lateness_max_ms"]
    expect(page.locator("#channels-table tbody tr")).to_have_count(14)  # 2 load cells + 4 markers x 3 axes
    expect(page.locator("#recorded-plot canvas")).to_have_count(1)
    # the tared channels were not computed while paused: the plot breaks their lines there (null), never bridges
    plotted = page.evaluate("""() => { const u = window.__rehabloop.resultsPlot;
        return {labels: u.series.slice(1).map((s) => s.label), x: u.data[0],
                nulls: u.data.slice(1).map(
                  (y) => y.map((v, i) => v === null ? u.data[0][i] : -1).filter((t) => t >= 0))}; }""")
    assert all("tared" in lab for lab in plotted["labels"])
    assert all(len(n) >= 1 for n in plotted["nulls"]), plotted["nulls"]
    page.locator("#channel-picker input[value='load_cells.left_force_lb']").check()
    with page.expect_download() as dl:
        page.locator("#csv-export").click()
    text = open(dl.value.path(), encoding="utf-8").read()
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0][0] == "t_s" and "load_cells.left_force_lb" in rows[0] and "tared.left_force_lb_tared" in rows[0]
    ts = [float(r[0]) for r in rows[1:]]
    assert len(ts) > 60 * 2 and ts == sorted(ts)  # > 2 s of 60 Hz load-cell samples, in time order
    direct = api.get(f"/sessions/{sid}/samples.csv", params={"channels": ",".join(rows[0][1:])}).text
    assert direct == text  # the browser's download is the recorded data, unchanged
    audit(page, "10_results")

    # the printable report: the print stylesheet hides the controls and keeps the report
    page.emulate_media(media="print")
    expect(page.locator("#estop")).to_be_hidden()
    expect(page.locator("#print-report")).to_be_hidden()
    expect(page.locator("#report-head")).to_be_visible()
    audit(page, "11_report_print", a11y=False)
    pdf = page.pdf(path=str(SCREENSHOTS / "11_report.pdf"), format="A4")
    assert pdf[:4] == b"%PDF"
    page.emulate_media(media="screen")

    # stations are latched by the e-stop; a new session cannot start until a clinician re-arms
    page.locator("#nav a", has_text="Stations").click()
    expect(page.locator("[data-station=bench]")).to_contain_text("latched")
    audit(page, "12_stations_latched")
    page.locator("#rearm-bench").click()
    expect(page.locator("#confirm-dialog")).to_be_visible()
    page.locator("#confirm-ok").click()
    expect(page.locator("[data-station=bench]")).to_contain_text("ready")


def _wait_drawn(page: Page, after_s: float, timeout_s: float = 15.0) -> float:
    deadline = time.monotonic() + timeout_s
    while True:
        t = drawn_until(page)
        if t > after_s or time.monotonic() > deadline:
            return t
        page.wait_for_timeout(100)


def test_abort_asks_first_and_is_keyboard_operable(page: Page, server: LiveServer, api: httpx.Client,
                                                   patient: dict[str, Any], rearmed: None) -> None:
    sid = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check",
                                      "params": {"tare_s": 1, "duration_s": 30}}).json()["id"]
    login(page, server, hash_=f"#/sessions/{sid}/live")
    page.locator("#btn-start").focus()
    page.keyboard.press("Enter")
    expect(page.locator("#session-state")).to_have_text("running")
    page.locator("#btn-abort").focus()
    page.keyboard.press("Enter")
    dialog = page.locator("#confirm-dialog")
    expect(dialog).to_be_visible()
    expect(page.locator("#confirm-cancel")).to_be_focused()  # the safe choice is the default
    audit(page, "13_abort_confirm")
    page.keyboard.press("Escape")
    expect(dialog).to_be_hidden()
    assert api.get(f"/sessions/{sid}").json()["state"] == "running"
    page.locator("#btn-abort").click()
    page.locator("#abort-reason").fill("patient tired")
    page.locator("#confirm-ok").click()
    expect(page.locator("#session-state")).to_have_text("aborted")
    s = wait_state(api, sid, "aborted")
    assert (s["state"], s["reason"]) == ("aborted", "patient tired")
    expect(page.locator("#btn-pause")).to_be_disabled()

    # a modal dialog makes the page behind it inert: the dialog's own E-STOP is still one click away
    sid2 = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check",
                                       "params": {"tare_s": 1, "duration_s": 30}}).json()["id"]
    page.goto(f"{server.url}/#/sessions/{sid2}/live")
    page.locator("#btn-start").click()
    expect(page.locator("#session-state")).to_have_text("running")
    page.locator("#btn-abort").click()
    expect(dialog).to_be_visible()
    dialog.locator("[data-estop]").click()
    expect(dialog).to_be_hidden()
    expect(page.locator("[data-banner=estop]")).to_contain_text("EMERGENCY STOP done")
    s = wait_state(api, sid2, "aborted")
    assert (s["state"], s["reason"]) == ("aborted", "estop")


def test_stale_banner_and_reconnection_after_a_network_drop(page: Page, server: LiveServer, api: httpx.Client,
                                                           patient: dict[str, Any], rearmed: None) -> None:
    """The network between the screen and the service freezes, then drops: STALE, then reconnection."""
    state = {"forward": True, "routes": [], "connections": 0}

    def handler(ws: Any) -> None:
        state["connections"] += 1
        srv = ws.connect_to_server()
        srv.on_message(lambda m: ws.send(m) if state["forward"] else None)
        state["routes"].append(ws)

    page.route_web_socket("**/api/v1/ws/sessions/*", handler)
    sid = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check",
                                      "params": {"tare_s": 1, "duration_s": 40}}).json()["id"]
    login(page, server, hash_=f"#/sessions/{sid}/live")
    page.locator("#btn-start").click()
    _wait_drawn(page, 0.5)
    expect(page.locator("[data-banner=stale]")).to_have_count(0)

    state["forward"] = False  # frames stop arriving, the socket stays open
    expect(page.locator("[data-banner=stale]")).to_contain_text("STALE", timeout=3000)
    age = page.evaluate("() => window.__rehabloop.live.ageMs")
    assert age > 250
    audit(page, "14_live_stale")

    state["routes"][-1].close(code=1006, reason="network drop")  # the connection dies
    expect(page.locator("[data-banner=conn]")).to_contain_text("CONNECTION LOST")
    audit(page, "15_live_connection_lost", a11y=False)  # transient banner text changes while being measured
    state["forward"] = True
    expect(page.locator("[data-banner=conn]")).to_have_count(0, timeout=10_000)
    assert state["connections"] >= 2
    before = drawn_until(page)
    page.wait_for_timeout(600)
    assert drawn_until(page) > before  # new data again, the session never stopped
    expect(page.locator("[data-banner=stale]")).to_have_count(0)
    assert api.get(f"/sessions/{sid}").json()["state"] == "running"
    api.post(f"/sessions/{sid}/abort", json={"reason": "test done"})


def test_device_fault_raises_a_high_alarm_until_acknowledged(page: Page, dserver: LiveServer,
                                                            dapi: httpx.Client) -> None:
    """A load cell goes silent: the watchdog faults the session, a high-priority alarm flashes until acknowledged.

    Runs on the thread-runner server (conftest.dserver), whose simulated station is reachable for fault injection.
    """
    pid = dapi.post("/patients", json={"code": "FAULT1"}).json()["id"]
    sid = dapi.post("/sessions", json={"patient_id": pid, "protocol": "device_check",
                                       "params": {"tare_s": 1, "duration_s": 30}}).json()["id"]
    try:
        login(page, dserver, hash_=f"#/sessions/{sid}/live")
        page.locator("#btn-start").click()
        _wait_drawn(page, 0.5)
        dserver.app.state.manager.runners[sid].station.inject_fault("load_cells", "silent")
        alarm_banner = page.locator("[data-banner=alarm]")
        expect(alarm_banner).to_have_class(re.compile("banner-alarm-high"))
        expect(alarm_banner).to_contain_text("HIGH ALARM: stream load_cells silent")
        expect(page.locator("#session-state")).to_have_text("faulted")
        expect(page.locator("[data-banner=ended]")).to_contain_text("watchdog")
        item = page.locator("#alarm-list li.alarm-high")
        expect(item).to_have_count(1)
        expect(item).to_have_class(re.compile("unacked"))
        audit(page, "29_live_fault_alarm")
        alarm_banner.get_by_role("button", name="Acknowledge").click()
        expect(alarm_banner).to_have_count(0)
        expect(item).to_have_class(re.compile(r"\backed\b"))
        expect(item).to_contain_text("acknowledged")
        page.reload()  # the alarm comes back from the session's events, still acknowledged in this browser
        expect(page.locator("#alarm-list li.alarm-high.acked")).to_have_count(1)
        expect(page.locator("[data-banner=alarm]")).to_have_count(0)
        # the acknowledgement is recorded on the server (who, when) ...
        deadline = time.monotonic() + 5
        while not [e for e in dapi.get(f"/sessions/{sid}/events").json() if e["kind"] == "alarm_ack"]:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        ack = [e for e in dapi.get(f"/sessions/{sid}/events").json() if e["kind"] == "alarm_ack"][0]
        assert ack["username"] == "clinician" and ack["data"]["code"] == "watchdog"
        # ... so a screen without this browser's memory shows it acknowledged too
        page.evaluate("() => sessionStorage.clear()")
        page.reload()
        expect(page.locator("#alarm-list li.alarm-high.acked")).to_have_count(1)
        page.locator("#nav a", has_text="Stations").click()
        expect(page.locator("[data-station=bench]")).to_contain_text("watchdog")
    finally:
        rearm_all(dserver)


# ---------------------------------------------------------------------------------------------------- results, trends
def test_fast_sessions_results_and_patient_trends(page: Page, server: LiveServer, api: httpx.Client,
                                                  patient: dict[str, Any], rearmed: None) -> None:
    ids = []
    for seed in (11, 12):
        s = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check", "clock": "fast",
                                        "seed": seed, "params": {"tare_s": 1, "duration_s": 5}}).json()
        api.post(f"/sessions/{s['id']}/start").raise_for_status()
        assert wait_state(api, s["id"], "completed")["state"] == "completed"
        ids.append(s["id"])
    results = api.get(f"/sessions/{ids[0]}/results").json()
    login(page, server, hash_=f"#/sessions/{ids[0]}/results")
    expect(page.locator("#verdict")).to_have_text("PASS" if results["pass"] else "FAIL")
    rows = page.locator("#channels-table tbody tr")
    expect(rows).to_have_count(len(results["channels"]))
    first = results["channels"][0]
    row = page.locator(f"#channels-table tr[data-channel='{first['stream']}.{first['channel']}']")
    expect(row).to_contain_text(f"{first['noise_sd']:.3f}")
    expect(page.locator("#streams-table")).to_contain_text(f"{results['streams'][1]['achieved_rate_hz']:.2f}")
    audit(page, "16_results_fast")
    page.goto(f"{server.url}/#/patients/{patient['id']}")
    expect(page.locator("#history-table tbody tr")).to_have_count(2)
    expect(page.locator("#trends table.data tbody tr")).to_have_count(2)
    expect(page.locator("#trends canvas")).to_have_count(1)
    audit(page, "17_patient_trends")
    page.locator("#nav a", has_text="Sessions").click()
    expect(page.locator("#sessions-table")).to_contain_text(patient["code"])
    audit(page, "18_sessions")


def test_results_before_the_end_are_refused_politely(page: Page, server: LiveServer, api: httpx.Client,
                                                     patient: dict[str, Any]) -> None:
    sid = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check",
                                      "params": {}}).json()["id"]
    login(page, server, hash_=f"#/sessions/{sid}/results")
    expect(page.locator("#results-not-ready")).to_contain_text("it is created")


# ---------------------------------------------------------------------------------------------------- idle timeout
def test_idle_timeout_warns_then_logs_out(page: Page, server: LiveServer) -> None:
    page.clock.install()
    login(page, server)
    idle_s = server.app.state.settings.session_idle_timeout_s
    warn_lead_s = min(120, max(15, idle_s / 4))
    limit_s = idle_s - 15  # the dashboard logs out 15 s before the server would (its idle clock lags up to 15 s)
    page.clock.fast_forward(int((limit_s - warn_lead_s - 5) * 1000))
    page.wait_for_timeout(200)
    expect(page.locator("#idle-dialog")).to_be_hidden()
    page.clock.fast_forward(10_000)
    expect(page.locator("#idle-dialog")).to_be_visible()
    expect(page.locator("#idle-count")).to_have_text(re.compile(r"^\d+:\d\d$"))
    expect(page.locator("#idle-stay")).to_be_focused()
    audit(page, "19_idle_warning")
    page.locator("#idle-stay").click()
    expect(page.locator("#idle-dialog")).to_be_hidden()
    page.clock.fast_forward(int((limit_s - 10) * 1000))
    expect(page.locator("#idle-dialog")).to_be_visible()
    page.clock.fast_forward(20_000)
    expect(page.locator("#login-username")).to_be_visible()
    expect(page.locator(".login-wrap")).to_contain_text("without activity")
    r = page.request.get(f"{server.url}/api/v1/users/me")
    assert r.status == 401  # logged out on the server too, not only hidden

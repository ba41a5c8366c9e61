"""Stations in the browser (issue 13 items 1 and 4, issue 18 item 2): the Stations page says "in use by #N (user)"
while a session runs, the header shows the running sessions on every page, a station's own Stop latches it and
a clinician re-arms it; the connection-check panel on the Stations, new-session and live pages, with a missing
stream named and a start refused naming it."""

from __future__ import annotations

from typing import Any, Iterator, Sequence

import httpx
import pytest
from playwright.sync_api import Page, expect

from backend.domain.devices import station_config
from backend.domain.devices.station_config import StationConfig, StreamHealth
from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer


def _abort(api: httpx.Client, sid: int) -> None:
    if api.get(f"/sessions/{sid}").json()["state"] in ("created", "running", "paused"):
        api.post(f"/sessions/{sid}/abort", json={"reason": "test over"})


def test_in_use_label_header_indicator_station_stop_and_rearm(page: Page, server: LiveServer, api: httpx.Client,
                                                              patient: dict[str, Any], rearmed: None) -> None:
    r = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check", "clock": "realtime",
                                    "station": "bench", "params": {"tare_s": 1, "duration_s": 60}})
    assert r.status_code == 201, r.text
    sid = int(r.json()["id"])
    api.post(f"/sessions/{sid}/start").raise_for_status()
    try:
        login(page, server, hash_="#/stations")
        expect(page.locator("[data-station=bench]")).to_have_attribute("data-state", "in_use")
        expect(page.locator("#station-session-bench")).to_have_text(f"in use by #{sid} (clinician)")
        expect(page.locator("#running-indicator")).to_contain_text("1 session running")
        # the connection check of a simulated station: every stream connected at its nominal rate
        page.locator("[id='check-bench']").click()
        panel = page.locator("#station-check")
        expect(panel).to_have_attribute("data-ready", "true")
        expect(panel.locator("[data-stream=load_cells]")).to_have_attribute("data-connected", "true")
        expect(panel.locator("[data-stream=mocap]")).to_contain_text("100 Hz")
        audit(page, "60_stations_in_use_connection_check")
        # the header says it on every page
        page.locator("#nav a", has_text="Patients").click()
        expect(page.locator("#running-indicator")).to_contain_text("1 session running")
        page.locator("#nav a", has_text="Stations").click()
        # the station's own Stop: its session ends, the station latches, a clinician re-arms it
        page.locator("[id='stop-bench']").click()
        page.locator("#confirm-ok").click()
        expect(page.locator("[data-station=bench]")).to_have_attribute("data-state", "latched")
        # its devices are safe at once; the session process reports "aborted" when its loop has ended
        expect(page.locator("#running-indicator")).to_be_hidden(timeout=30_000)
        assert api.get(f"/sessions/{sid}").json()["state"] == "aborted"
        page.locator("[id='rearm-bench']").click()
        page.locator("#confirm-ok").click()
        expect(page.locator("[data-station=bench]")).to_have_attribute("data-state", "ready")
        expect(page.locator("#station-session-bench")).to_have_text("–")
    finally:
        _abort(api, sid)


@pytest.fixture
def missing_mocap(monkeypatch: pytest.MonkeyPatch, server: LiveServer) -> Iterator[str]:
    """A station ``Lab bench`` on a driver ``fake`` (in the test service's process) whose connection check finds its
    mocap stream missing."""

    def probe(config: StationConfig, info: Any) -> Sequence[StreamHealth]:
        return [StreamHealth(name="load_cells", expected_rate_hz=60.0, measured_rate_hz=59.9, connected=True,
                             last_sample_age_s=0.02, dropouts=1, clock_offset_s=0.0012, channel_count=2)]

    monkeypatch.setitem(station_config._DRIVERS, "fake", lambda config, info, patient: None)
    monkeypatch.setitem(station_config._PROBES, "fake", probe)
    admin = server.client("admin")
    try:
        admin.post("/stations", json={"name": "Lab bench", "kind": "bench", "driver": "fake",
                                      "location": "lab 1"}).raise_for_status()
        yield "Lab bench"
    finally:
        admin.delete("/stations/Lab bench")
        admin.close()


def test_connection_check_on_new_session_and_live_pages_and_a_refused_start(
        page: Page, server: LiveServer, api: httpx.Client, patient: dict[str, Any], rearmed: None,
        missing_mocap: str) -> None:
    login(page, server, hash_=f"#/sessions/new?patient={patient['id']}")
    page.locator("#ns-protocol").select_option("device_check")
    check = page.locator("#ns-check")
    expect(check).to_have_attribute("data-ready", "true")  # the default station: simulated
    page.locator("#ns-station").select_option(missing_mocap)
    expect(check).to_have_attribute("data-ready", "false")
    expect(page.locator("#ns-check-problems")).to_have_text("stream 'mocap' is not connected")
    expect(check.locator("[data-stream=mocap]")).to_have_attribute("data-connected", "false")
    expect(check.locator("[data-stream=load_cells]")).to_contain_text("59.9 Hz")
    expect(page.locator("#ns-preset")).to_be_disabled()
    audit(page, "61_new_session_connection_check_missing_stream")
    page.locator("#ns-create").click()
    page.wait_for_url("**/live")
    sid = int(page.url.split("/sessions/")[1].split("/")[0])
    try:
        assert api.get(f"/sessions/{sid}").json()["station"] == missing_mocap
        expect(page.locator("#live-check")).to_have_attribute("data-ready", "false")
        expect(page.locator("#live-check-problems")).to_contain_text("'mocap' is not connected")
        page.locator("#btn-start").click()
        expect(page.locator("#toast")).to_contain_text("'mocap' is not connected")
        expect(page.locator("#session-state")).to_have_text("created")
        audit(page, "62_live_start_refused_missing_stream")
        # a running session's own stream health, as its live frames carry it (about 1 Hz): the panel shows it
        page.evaluate("(f) => window.__rehabloop.live.feed(f)", {**_FRAME, "session_id": sid, "station_health": {
            "ready": True, "checked": True, "driver": "lsl", "session_id": sid, "problems": [], "streams": [
                {"name": "load_cells", "expected_rate_hz": 60.0, "measured_rate_hz": 60.02, "connected": True,
                 "last_sample_age_s": 0.01, "dropouts": 3, "clock_offset_s": 0.0004, "clock_drift_ppm": 12.5,
                 "jitter_ms": 0.31, "channel_count": 2, "problem": None}]}})
        panel = page.locator("#live-check")
        expect(panel).to_have_attribute("data-ready", "true")
        expect(panel).to_have_attribute("data-session", str(sid))
        expect(page.locator("#live-check-status")).to_contain_text(f"Measured by session {sid}")
        row = panel.locator("[data-stream=load_cells]")
        for text in ("60.02 Hz", "0.01 s ago", "0.31 ms", "0.40 ms", "12.5 ppm"):
            expect(row).to_contain_text(text)
    finally:
        _abort(api, sid)


#: a live frame of a running session (values and series empty), as the live socket sends it
_FRAME = {"type": "frame", "t_s": 5.0, "sample_t_s": 5.0, "sample_wall_time_s": None, "wall_time_s": 0.0,
          "state": "created", "reason": None, "phase": None, "phase_index": None, "phase_elapsed_s": 0.0,
          "phase_duration_s": None, "patient_view": "relax", "values": {}, "series": {}, "live": {}, "alarms": []}


def test_admin_adds_a_station_with_errors_at_their_fields_and_deletes_it(page: Page, server: LiveServer) -> None:
    login(page, server, role="admin", hash_="#/stations")
    page.locator("#station-add").click()
    page.locator("#st-name").fill("Bench 3")
    page.locator("#st-kind").select_option("ndt")
    page.locator("#st-location").fill("room 3")
    page.locator("#station-form details summary").click()
    page.locator("#st-limits").fill('[{"actuator": "left_motor_rate_khz", "low": 0, "high": 99, "safe_value": 0}]')
    audit(page, "63_station_form")
    page.locator("#st-save").click()
    # the server's field-level 422 goes next to the field it names
    expect(page.locator("#st-limits-error")).to_contain_text("limits.0.high")
    expect(page.locator("#st-limits-error")).to_contain_text("only narrow")
    page.locator("#st-limits").fill('[{"actuator": "left_motor_rate_khz", "low": 0, "high": 2, "safe_value": 0}]')
    page.locator("#st-save").click()
    row = page.locator("[data-station='Bench 3']")
    expect(row).to_have_attribute("data-state", "ready")
    expect(row).to_contain_text("room 3")
    page.locator("[id='disable-Bench 3']").click()
    expect(row).to_have_attribute("data-state", "offline")
    page.locator("[id='delete-Bench 3']").click()
    page.locator("#confirm-ok").click()
    expect(row).to_have_count(0)

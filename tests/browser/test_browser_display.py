"""The patient biofeedback display (/display/<token>) in headless Chromium.

It must show what the phase's ``patient_view`` says: the target and estimate ("target"), the phase and guidance
("phase"), nothing but "Relax" ("relax"); follow the session by itself; and refuse an expired or foreign token.

device_check's phases are all "relax", and the work-rate protocols are not written yet, so these tests run the small
``display_demo`` protocol of demo_protocol.py on the thread-runner server (conftest.dserver).  The numbers on the
screen are checked against the frames the page received.
"""

from __future__ import annotations

import time
from datetime import datetime, timedelta, timezone
from typing import Any, Iterator

import httpx
import pytest
from playwright.sync_api import BrowserContext, Page, expect
from sqlalchemy import update

from backend.storage.models import DisplayToken
from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


ENDED = {"completed", "aborted", "faulted", "interrupted"}
#: a display whose newest frame is older than this (session time) is frozen, whatever the machine's load
FROZEN_S = 2.0


@pytest.fixture(autouse=True)
def abort_left_running(dserver: LiveServer) -> Iterator[None]:
    """Abort every session this test created and left running or paused, and wait until it has ended.

    A realtime session holds its station until it has ended (one per station), so a test that fails halfway would
    otherwise make the next test's start a 409 instead of letting it pass or fail on its own merits."""
    c = dserver.client("clinician")
    try:
        known = {s["id"] for s in c.get("/sessions", params={"limit": 1000}).json()}
        yield
        left = [s["id"] for s in c.get("/sessions", params={"limit": 1000}).json()
                if s["id"] not in known and s["state"] in ("running", "paused")]
        for sid in left:
            c.post(f"/sessions/{sid}/abort")  # a 409 means it has ended meanwhile
        deadline = time.monotonic() + 15.0
        while left and time.monotonic() < deadline:
            left = [sid for sid in left if c.get(f"/sessions/{sid}").json()["state"] not in ENDED]
            time.sleep(0.05)
        assert not left, f"sessions {left} did not end after their abort"
    finally:
        c.close()


def new_session(api: httpx.Client, **params: float) -> int:
    codes = api.get("/patients").json()
    pid = codes[0]["id"] if codes else api.post("/patients", json={"code": "D001"}).json()["id"]
    r = api.post("/sessions", json={"patient_id": pid, "protocol": "display_demo", "preset": "display_demo_bench",
                                    "params": params})
    r.raise_for_status()
    return r.json()["id"]


def displayed(page: Page) -> dict[str, Any]:
    return page.evaluate("""() => { const v = window.__rehabloop.display; const f = v.frame || {};
        return {mode: v.mode, view: f.patient_view, phase: f.phase, state: f.state, display: f.display || null,
                estimate: document.getElementById('d-estimate').textContent,
                target: document.getElementById('d-target-value').textContent,
                unit: document.getElementById('d-target-unit').textContent,
                text: document.body.innerText}; }""")


#: One consistent look at the display: the page's socket handler is held (its frames queued) while the render of the
#: newest frame already received (if one is pending) runs, then the numbers on the screen are read with that frame,
#: then the queued frames are delivered in order.  Without the hold, a frame arriving between the render and the
#: read makes a correct display look wrong.  A render that does not come within 5 s is a frozen display: null.
SNAPSHOT_JS = """async () => {
    const v = window.__rehabloop.display; const s = window.__rehabloop.displaySocket;
    const deliver = s.onFrame; const held = [];
    s.onFrame = (f) => { held.push(f); };
    try {
        const deadline = performance.now() + 5000;
        while (v.raf && performance.now() < deadline) {
            await new Promise((r) => { requestAnimationFrame(() => r()); setTimeout(r, 50); });
        }
        if (v.raf) return null;
        const f = v.frame || {};
        return {mode: v.mode, view: f.patient_view, phase: f.phase, state: f.state, t_s: f.t_s,
                phase_elapsed_s: f.phase_elapsed_s, display: f.display || null,
                estimate: document.getElementById('d-estimate').textContent,
                target: document.getElementById('d-target-value').textContent,
                unit: document.getElementById('d-target-unit').textContent, scale: v.scaleMax,
                fill: parseFloat(document.getElementById('d-fill').style.height),
                line: parseFloat(document.getElementById('d-target-line').style.bottom)};
    } finally {
        s.onFrame = deliver;
        for (const f of held) deliver(f);
    }
}"""


def check_target_snapshot(disp: Page, api: httpx.Client, sid: int) -> dict[str, Any]:
    """The display in its target view shows the newest frame it received, that frame is the protocol's value for
    its own time stamp, and it is not older than FROZEN_S of session time.

    Times are the runner's session time (the frame's ``t_s`` and the API's ``t_s``, one clock), read API first and
    display second: a slow machine only makes the frame look newer, never staler, so no wall-clock race is left."""
    api_t = api.get(f"/sessions/{sid}").json()["t_s"]
    snap = disp.evaluate(SNAPSHOT_JS)
    assert snap is not None, "the display did not render its newest frame within 5 s"
    after = api.get(f"/sessions/{sid}").json()
    assert (snap["mode"], snap["view"], snap["phase"]) == ("target", "target", "work"), snap
    d = snap["display"]
    # the numbers on the screen are those of the newest frame it received (rounded for reading at 4 m)
    assert abs(float(snap["target"]) - d["target"]) <= 0.5 + 1e-9, snap
    assert abs(float(snap["estimate"]) - d["estimate"]) <= 0.5 + 1e-9, snap
    assert snap["unit"] == "W"
    # the bar (the estimate) and the target line at their heights on the scale, in % of the bar's height
    assert snap["fill"] == pytest.approx(100 * d["estimate"] / snap["scale"], abs=0.01), snap
    assert snap["line"] == pytest.approx(100 * d["target"] / snap["scale"], abs=0.01), snap
    # ...and that frame's values are display_demo's for the frame's time (target 20 W + 5 W/s, estimate +-5 %)
    assert d["target"] == pytest.approx(20.0 + 5.0 * snap["phase_elapsed_s"], abs=0.1), snap
    assert 0.95 * d["target"] - 1e-9 <= d["estimate"] <= 1.05 * d["target"] + 1e-9, snap
    # ...and it is the session's present, not a frozen picture of its past
    assert api_t - FROZEN_S <= snap["t_s"] <= after["t_s"] + 1e-6, (api_t, snap["t_s"], after["t_s"])
    return snap


def wait_mode(page: Page, mode: str, timeout_s: float = 10.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        d = displayed(page)
        if d["mode"] == mode or time.monotonic() > deadline:
            return d
        page.wait_for_timeout(50)


def test_display_follows_the_phases_target_then_relax(page: Page, context: BrowserContext, dserver: LiveServer,
                                                      dapi: httpx.Client) -> None:
    sid = new_session(dapi, warmup_s=1.5, work_s=4.0, relax_s=3.0)
    login(page, dserver, hash_=f"#/sessions/{sid}/live")
    page.locator("#btn-display").click()
    expect(page.locator("#display-dialog")).to_be_visible()
    url = page.locator("#display-url").input_value()
    assert url.startswith(f"{dserver.url}/display/")
    audit(page, "20_display_link_dialog")
    with context.expect_page() as popup:
        page.locator("#display-open").click()
    disp = popup.value
    errors: list[str] = []
    disp.on("pageerror", lambda exc: errors.append(str(exc)))
    disp.set_viewport_size({"width": 1280, "height": 720})
    expect(disp.locator("#d-info-text")).to_have_text("Get ready…")
    assert disp.evaluate("() => document.querySelectorAll('button, a[href], input, select, textarea').length") == 0
    audit(disp, "21_display_ready")

    page.locator("#btn-start").click()
    d = wait_mode(disp, "phase")
    assert (d["mode"], d["view"], d["phase"]) == ("phase", "phase", "warmup")
    expect(disp.locator("#d-phase")).to_have_text("Warm-up")
    expect(disp.locator("#d-message")).to_have_text("Walk with the machine")
    audit(disp, "22_display_phase")

    d = wait_mode(disp, "target")
    assert (d["view"], d["phase"]) == ("target", "work")
    # three looks, 0.5 s apart, in the 4 s work phase: each the newest frame's numbers, for its time, not stale
    looks = []
    for _ in range(3):
        disp.wait_for_timeout(500)
        looks.append(check_target_snapshot(disp, dapi, sid))
    assert looks[0]["t_s"] < looks[1]["t_s"] < looks[2]["t_s"], [x["t_s"] for x in looks]
    assert 20.0 < float(looks[-1]["target"]) < 41.0
    expect(disp.locator("#d-target-line")).to_be_visible()
    expect(disp.locator("#d-fill")).to_be_visible()
    trace = disp.evaluate("() => window.__rehabloop.display.trace.length")
    assert trace > 20
    audit(disp, "23_display_target")

    d = wait_mode(disp, "relax", timeout_s=8)
    assert (d["view"], d["phase"]) == ("relax", "relax")
    # the protocol still publishes numbers in this phase: none of them may reach the patient's eyes
    assert d["display"]["target"] == 99.0
    expect(disp.locator("#d-target")).to_be_hidden()
    expect(disp.locator("#d-relax")).to_be_visible()
    assert "99" not in d["text"] and "98" not in d["text"] and "TARGET" not in d["text"]
    audit(disp, "24_display_relax")

    expect(disp.locator("#d-info-text")).to_have_text("Session finished. Well done!", timeout=10_000)
    lat = disp.evaluate("() => window.__rehabloop.metrics.samples.display.slice()")
    assert len(lat) > 30 and 0 < sorted(lat)[len(lat) // 2] < 250
    assert not errors, errors


def test_display_refuses_expired_foreign_and_unknown_tokens(
    page: Page, dserver: LiveServer, dapi: httpx.Client
) -> None:
    a = new_session(dapi)
    b = new_session(dapi)
    tok_a = dapi.post(f"/sessions/{a}/display-token").json()["token"]
    tok_b = dapi.post(f"/sessions/{b}/display-token").json()["token"]

    # a foreign token: session a's token cannot open session b's live stream
    page.goto(f"{dserver.url}/display/{tok_a}")
    expect(page.locator("#d-info-text")).to_have_text("Get ready…")
    outcome = page.evaluate("""([b, tok]) => new Promise((resolve) => {
        const ws = new WebSocket(`ws://${location.host}/api/v1/ws/sessions/${b}?token=${encodeURIComponent(tok)}`);
        let frames = 0;
        ws.onmessage = () => { frames += 1; };
        ws.onclose = (ev) => resolve({frames, code: ev.code});
        setTimeout(() => resolve({frames, code: 'timeout'}), 5000); })""", [b, tok_a])
    # the server accepts the handshake only to close it with 4401 (refused), before any frame
    assert outcome == {"frames": 0, "code": 4401}, outcome
    # ...nor read anything of the dashboard's API
    r = page.request.get(f"{dserver.url}/api/v1/sessions/{b}", headers={"Authorization": f"Bearer {tok_a}"})
    assert r.status == 401

    # an expired token
    with dserver.app.state.session_factory() as db:
        db.execute(update(DisplayToken).values(expires_at=datetime.now(timezone.utc) - timedelta(seconds=1))
                   .where(DisplayToken.session_id == b))
        db.commit()
    page.goto(f"{dserver.url}/display/{tok_b}")
    expect(page.locator("#d-info-text")).to_contain_text("expired or is not valid")
    assert page.evaluate("() => document.body.dataset.refused") == "true"
    audit(page, "25_display_refused")

    # a made-up one
    page.goto(f"{dserver.url}/display/not-a-real-token")
    expect(page.locator("#d-info-text")).to_contain_text("expired or is not valid")

    # an open display whose token expires is refused at its next reconnection
    sid = new_session(dapi, warmup_s=30)
    tok = dapi.post(f"/sessions/{sid}/display-token").json()["token"]
    page.goto(f"{dserver.url}/display/{tok}")
    expect(page.locator("#d-info-text")).to_have_text("Get ready…")
    # "Get ready…" shows before the socket has opened: wait until it is open (on a loaded machine it may not be yet)
    page.wait_for_function("() => Boolean(window.__rehabloop.displaySocket?.connected)")
    with dserver.app.state.session_factory() as db:
        db.execute(update(DisplayToken).values(expires_at=datetime.now(timezone.utc) - timedelta(seconds=1))
                   .where(DisplayToken.session_id == sid))
        db.commit()
    # a drop (if the socket's own silence watchdog has dropped it meanwhile, its reconnection is under way already)
    page.evaluate("() => { const s = window.__rehabloop.displaySocket; if (s.ws) s.ws.close(); }")
    expect(page.locator("#d-info-text")).to_contain_text("expired or is not valid")


def test_display_reconnects_by_itself(page: Page, dserver: LiveServer, dapi: httpx.Client) -> None:
    sid = new_session(dapi, warmup_s=20)
    tok = dapi.post(f"/sessions/{sid}/display-token").json()["token"]
    conns: dict[str, Any] = {"n": 0, "routes": []}

    def handler(ws: Any) -> None:
        conns["n"] += 1
        ws.connect_to_server()
        conns["routes"].append(ws)

    page.route_web_socket("**/api/v1/ws/sessions/*", handler)
    page.goto(f"{dserver.url}/display/{tok}")
    dapi.post(f"/sessions/{sid}/start").raise_for_status()
    assert wait_mode(page, "phase")["phase"] == "warmup"
    # the "reconnecting…" notice shows for the retry delay only (~0.25 s), shorter than a poll from here takes on a
    # loaded machine: the page itself records each change of its visibility
    page.evaluate("""() => { const el = document.getElementById('d-conn'); window.__connShown = [];
        new MutationObserver(() => window.__connShown.push(!el.hidden))
            .observe(el, {attributes: true, attributeFilter: ['hidden']}); }""")
    conns["routes"][-1].close(code=1006, reason="network drop")
    page.wait_for_function("""() => { const log = window.__connShown; const i = log.indexOf(true);
        return i >= 0 && log.slice(i).includes(false); }""", timeout=10_000)
    expect(page.locator("#d-conn")).to_be_hidden()
    assert conns["n"] >= 2
    before = page.evaluate("() => window.__rehabloop.display.frame.t_s")
    page.wait_for_timeout(500)
    assert page.evaluate("() => window.__rehabloop.display.frame.t_s") > before
    dapi.post(f"/sessions/{sid}/abort").raise_for_status()
    expect(page.locator("#d-info-text")).to_have_text("The session has ended.")  # no "Well done!" after an abort


def test_display_views_drawn_from_known_frames(page: Page, dserver: LiveServer, dapi: httpx.Client) -> None:
    """Gait asymmetry band (phase view) and VO2 control's target-only bar, from frames with known values."""
    sid = new_session(dapi)
    tok = dapi.post(f"/sessions/{sid}/display-token").json()["token"]
    page.goto(f"{dserver.url}/display/{tok}")
    expect(page.locator("#d-info-text")).to_have_text("Get ready…")
    base = {"type": "frame", "state": "running", "phase": "warmup", "phase_elapsed_s": 10.0, "phase_duration_s": 70.0,
            "sample_wall_time_s": None, "t_s": 10.0}
    # gait trial: asymmetry 8 % with a +-5 % band -> the marker outside, at 50 + 50 * 8 / 30 % of the bar
    page.evaluate("(f) => window.__rehabloop.display.feed(f)", {**base, "patient_view": "phase",
                  "display": {"kind": "gait", "asymmetry_pct": 8.0, "asymmetry_band_pct": [-5, 5]}})
    expect(page.locator("#d-asym")).to_be_visible()
    expect(page.locator("#d-asym-value")).to_have_text("◆ outside the band (8 %)")
    expect(page.locator("#d-time")).to_have_text("1:00")
    left = page.evaluate("() => parseFloat(document.getElementById('d-asym-marker').style.left)")
    assert left == pytest.approx(50 + 50 * 8 / 30, abs=0.01)
    band_left = page.evaluate("() => parseFloat(document.getElementById('d-asym-band').style.left)")
    assert band_left == pytest.approx(50 - 50 * 5 / 30, abs=0.01)
    audit(page, "27_display_gait_band")
    page.evaluate("(f) => window.__rehabloop.display.feed(f)", {**base, "patient_view": "phase",
                  "display": {"kind": "gait", "asymmetry_pct": -2.0, "asymmetry_band_pct": [-5, 5]}})
    expect(page.locator("#d-asym-value")).to_have_text("● inside the band (-2 %)")
    # VO2 control: the work-rate target only, no estimate shown
    page.evaluate("(f) => window.__rehabloop.display.feed(f)", {**base, "patient_view": "target",
                  "display": {"kind": "vo2", "unit": "W", "target": 35.0, "estimate": None}})
    expect(page.locator("#d-target-value")).to_have_text("35")
    expect(page.locator(".d-num-you")).to_be_hidden()
    expect(page.locator("#d-fill")).to_be_hidden()
    expect(page.locator("#d-target-line")).to_be_visible()
    audit(page, "28_display_vo2_target_only")
    # a paused session says so, and hides nothing it should not
    page.evaluate("(f) => window.__rehabloop.display.feed(f)", {**base, "state": "paused", "patient_view": "relax",
                  "display": {"target": 35.0}})
    expect(page.locator("#d-relax")).to_be_visible()
    expect(page.locator("#d-target")).to_be_hidden()

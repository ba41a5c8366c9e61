"""The viser 3D view: the live page embeds it, the browser's viser client connects, and the scene shows the bench's
markers where the live stream says they are; it stops when the session ends."""

from __future__ import annotations

import math
import time
from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from backend.api.scene import build_model, channels_from_message
from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def test_live_page_embeds_the_viser_scene_fed_by_the_live_stream(
        page: Page, server: LiveServer, api: httpx.Client, patient: dict[str, Any], rearmed: None) -> None:
    scene = server.app.state.scene
    assert scene is not None and scene.host == "127.0.0.1"  # loopback, never all interfaces
    r = httpx.get(scene.url, timeout=5)
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]

    sid = api.post("/sessions", json={"patient_id": patient["id"], "protocol": "device_check",
                                      "params": {"tare_s": 1, "duration_s": 30}}).json()["id"]
    api.post(f"/sessions/{sid}/start").raise_for_status()
    login(page, server, hash_=f"#/sessions/{sid}/live")
    expect(page.locator("#session-state")).to_have_text("running")
    page.locator("#btn-scene").click()
    expect(page.locator("#btn-scene")).to_have_attribute("aria-expanded", "true")
    frame = page.locator("#scene-frame")
    # another loopback name than the dashboard's, so the 3D view renders in its own browser process
    expect(frame).to_have_attribute("src", f"http://localhost:{scene.port}{scene.path}")  # the secret path
    expect(frame).to_have_attribute("title", "3D view of the patient (viser)")

    deadline = time.monotonic() + 30
    while (not scene.server.get_clients() or scene.updates < 3 or scene.session_id != sid) \
            and time.monotonic() < deadline:
        page.wait_for_timeout(200)
    assert scene.server.get_clients(), "the embedded viser client never connected"
    assert scene.session_id == sid and scene.updates >= 3

    # the scene shows what the stream says: the bench's 4 markers, centred on the pelvis, in metres
    model = scene.model
    assert len(model.points) == 4 and set(model.point_sides) == {"left", "right"}
    hub = server.app.state.live_hub
    # with the descriptors the hub sends first
    truth = build_model(sid, hub.latest[sid], channels_from_message(hub.channels[sid]))
    for p, q in zip(model.points, truth.points):
        assert math.dist(p, q) < 0.005  # frames 1/30 s apart: marker noise is 0.5 mm RMS
    assert len(model.segments) == 1  # LASI-RASI: the bench has no knees, ankles or toes
    assert model.label.startswith(f"session {sid} · running")
    page.wait_for_timeout(1500)  # the viser client fades the scene in
    ages = []
    for _ in range(20):
        ages.append(page.evaluate("() => window.__rehabloop.live.ageMs"))
        page.wait_for_timeout(50)
    # the software-rendered 3D view runs in its own browser process: the charts stay live (median age < 250 ms)
    assert sorted(ages)[len(ages) // 2] < 250, ages
    audit(page, "26_live_3d_view", a11y=False)  # viser's own UI inside the frame is not ours to audit
    audit(page, "26b_live_page_with_3d_card")  # but the page around it is

    api.post(f"/sessions/{sid}/abort", json={"reason": "test done"}).raise_for_status()
    deadline = time.monotonic() + 10
    while not scene.ended and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert scene.ended and "view stopped" in scene.model.label
    n = scene.updates
    page.wait_for_timeout(500)
    assert scene.updates == n  # nothing more is drawn for an ended session

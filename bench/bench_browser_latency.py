"""Sensor-to-screen latency in the browser, with the clinician dashboard and the patient display open.

A realtime device_check runs on the simulated bench; headless Chromium shows its live page (uPlot charts) and, in a
second browser context (another device), its patient display.  For every frame a page draws:

    latency = wall clock at draw - frame.sample_wall_time_s      (the wall time the newest sample was taken)

"At draw" is after uPlot has repainted its canvases (dashboard, frontend_static/js/charts.js) or after the display's
DOM update in its animation frame (frontend_static/js/display.js); both use performance.timeOrigin + now(),
anchored to Date.now(), the same system clock as the server's time.time().  For context the arrival of each frame
in the page is recorded as well (WebSocket message event), which splits the latency into sample->socket and
socket->screen.  Target: p99 <= 50 ms.

    .venv/bin/python -m bench.bench_browser_latency --seconds 20
"""

from __future__ import annotations

import argparse
import sys
import time

import httpx
from playwright.sync_api import sync_playwright

from bench._service import PASSWORD, Service, percentiles

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
TARGET_P99_MS = 50.0

#: records, in the page, when each live frame arrives (before the app's own handler runs)
ARRIVAL_HOOK = r"""
window.__arrivals = [];
const NativeWS = window.WebSocket;
window.WebSocket = function (url, protocols) {
  const ws = new NativeWS(url, protocols);
  ws.addEventListener('message', (ev) => {
    const m = /"sample_wall_time_s":\s*([0-9.eE+-]+)/.exec(ev.data);
    if (m) window.__arrivals.push(performance.timeOrigin + performance.now() - parseFloat(m[1]) * 1000);
  });
  return ws;
};
window.WebSocket.prototype = NativeWS.prototype;
Object.assign(window.WebSocket, NativeWS);
"""


def fmt(name: str, xs: list[float]) -> str:
    if not xs:
        return f"{name:<34} no samples"
    p = percentiles(xs)
    return f"{name:<34} p50 {p['p50']:6.1f} ms   p99 {p['p99']:6.1f} ms   max {p['max']:6.1f} ms   n {p['n']}"


def svc_wait_ended(svc: Service, sid: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if httpx.get(f"{svc.base}/sessions/{sid}", headers=svc.h).json()["state"] not in ("running", "paused"):
            return
        time.sleep(0.1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window (s)")
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds of the session not measured (s)")
    args = ap.parse_args()

    svc = Service()
    try:
        sid = svc.session("device_check", {"tare_s": 1.0, "duration_s": args.warmup + args.seconds + 5})
        token = httpx.post(f"{svc.base}/sessions/{sid}/display-token", headers=svc.h).json()["token"]
        base = f"http://127.0.0.1:{svc.port}"
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            dash_ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
            disp_ctx = browser.new_context(viewport={"width": 1280, "height": 720})  # another device: the TV
            dash = dash_ctx.new_page()
            disp = disp_ctx.new_page()
            for pg in (dash, disp):
                pg.add_init_script(ARRIVAL_HOOK)
            dash.goto(f"{base}/#/sessions/{sid}/live")
            dash.locator("#login-username").fill("bench")
            dash.locator("#login-password").fill(PASSWORD)
            dash.locator("#login-submit").click()
            dash.locator("#btn-start").wait_for()
            disp.goto(f"{base}/display/{token}")
            disp.locator("#d-info-text").wait_for()
            dash.locator("#btn-start").click()
            dash.wait_for_timeout(args.warmup * 1000)
            for pg in (dash, disp):
                pg.evaluate("() => { window.__rehabloop.metrics.reset(); window.__arrivals = []; }")
            dash.wait_for_timeout(args.seconds * 1000)
            dash_draw = dash.evaluate("() => window.__rehabloop.metrics.samples.dashboard.slice()")
            dash_arrive = dash.evaluate("() => window.__arrivals.slice()")
            disp_draw = disp.evaluate("() => window.__rehabloop.metrics.samples.display.slice()")
            disp_arrive = disp.evaluate("() => window.__arrivals.slice()")
            state = dash.evaluate("() => window.__rehabloop.live && window.__rehabloop.live.state")
            httpx.post(f"{svc.base}/sessions/{sid}/abort", json={"reason": "benchmark done"}, headers=svc.h)
            svc_wait_ended(svc, sid)
            browser.close()
    finally:
        svc.close()

    print(f"browser sensor-to-screen latency, realtime device_check, {args.seconds:g} s window "
          f"(session {state} at the end), dashboard + patient display open")
    print(fmt("dashboard: sample -> socket", dash_arrive))
    print(fmt("dashboard: sample -> chart drawn", dash_draw))
    print(fmt("display:   sample -> socket", disp_arrive))
    print(fmt("display:   sample -> screen updated", disp_draw))
    worst = max(percentiles(dash_draw)["p99"] if dash_draw else float("inf"),
                percentiles(disp_draw)["p99"] if disp_draw else float("inf"))
    verdict = "met" if worst <= TARGET_P99_MS else "NOT met"
    print(f"target p99 <= {TARGET_P99_MS:g} ms: {verdict} (worst p99 {worst:.1f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

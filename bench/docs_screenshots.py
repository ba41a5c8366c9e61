"""The screenshots in docs/frontend.md, made again from a seeded demo (not a benchmark: it prints what it wrote).

A fresh service on 127.0.0.1 (bench/_service.py: a temporary migrated database, one clinician) gets one demo
patient with a saved template, two completed max-effort tests on the simulated Lokomat (fast clock, seeds 1 and 2),
and a real-time device check that is still running; headless Chromium (Debian's, through Playwright) at 1280 x 800
shows the pages, and each viewport is written to ``docs/img/frontend/<name>.png`` as a 256-colour PNG.

    .venv/bin/python -m bench.docs_screenshots            # about a minute on the 2-core machine
"""

from __future__ import annotations

import argparse
import io
import time
from pathlib import Path

import httpx
from PIL import Image
from playwright.sync_api import Page, sync_playwright

from bench._service import PASSWORD, Service

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
OUT = Path(__file__).resolve().parents[1] / "docs" / "img" / "frontend"
WIDTH, HEIGHT = 1280, 800
#: the browser tests' short max-effort test (tests/browser/test_browser_report.py)
ME_PARAMS = {"rest_s": 5, "passive_s": 40, "settle_s": 5, "bouts": 2, "bout_s": 8, "bout_settle_s": 3,
             "recovery_s": 10}


def save(page: Page, name: str, out: Path) -> Path:
    """The viewport as a 256-colour PNG (dashboard pages are flat colours: a few tens of kB)."""
    img = Image.open(io.BytesIO(page.screenshot(full_page=False))).convert("RGB")
    path = out / f"{name}.png"
    img.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    return path


def wait_ended(svc: Service, sid: int, timeout_s: float = 180.0) -> None:
    r = httpx.get(f"{svc.base}/sessions/{sid}/wait", params={"timeout": timeout_s}, headers=svc.h,
                  timeout=timeout_s + 10)
    r.raise_for_status()
    if r.json()["state"] != "completed":
        raise RuntimeError(f"session {sid} ended {r.json()['state']}: {r.json().get('reason')}")


def seed(svc: Service) -> dict[str, int]:
    """The demo: a patient record, a template, two completed max-effort tests and a running device check."""
    pid = svc.patient_id
    httpx.patch(f"{svc.base}/patients/{pid}", headers=svc.h, json={
        "paretic_side": "right", "body_mass_kg": 72.5, "max_work_rate_w": 45.0,
        "notes": "Demo patient (simulated)."}).raise_for_status()
    httpx.post(f"{svc.base}/patients/{pid}/templates", headers=svc.h, json={
        "name": "Week 2 short test", "protocol": "max_effort", "params": ME_PARAMS}).raise_for_status()
    done = []
    for seed_ in (1, 2):
        r = httpx.post(f"{svc.base}/sessions", headers=svc.h, json={
            "patient_id": pid, "protocol": "max_effort", "clock": "fast", "preset": "lokomat_s1", "seed": seed_,
            "params": ME_PARAMS})
        r.raise_for_status()
        sid = int(r.json()["id"])
        svc.start(sid)
        wait_ended(svc, sid)
        done.append(sid)
    live = svc.session("device_check", {"tare_s": 1.0, "duration_s": 120})
    svc.start(live)
    return {"patient": pid, "results": done[-1], "live": live}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    svc = Service()
    written: list[Path] = []
    try:
        ids = seed(svc)
        base = f"http://127.0.0.1:{svc.port}"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
            page.goto(f"{base}/#/patients")
            page.locator("#login-username").fill("bench")
            page.locator("#login-password").fill(PASSWORD)
            page.locator("#login-submit").click()
            page.locator("#whoami").wait_for()
            page.wait_for_load_state("networkidle")
            written.append(save(page, "patients", args.out))

            page.goto(f"{base}/#/sessions/{ids['live']}/live")
            page.locator("canvas").first.wait_for()
            time.sleep(4)  # a few seconds of signal in the charts
            written.append(save(page, "live", args.out))
            httpx.post(f"{svc.base}/sessions/{ids['live']}/abort", headers=svc.h,
                       json={"reason": "screenshots taken"}).raise_for_status()

            page.goto(f"{base}/#/sessions/{ids['results']}/results")
            page.locator("#outcome").wait_for()
            page.wait_for_load_state("networkidle")
            written.append(save(page, "results", args.out))

            page.goto(f"{base}/#/patients/{ids['patient']}")
            page.locator("#trends").wait_for()
            page.wait_for_load_state("networkidle")
            page.locator("#trends .trend-group[data-protocol=max_effort]").evaluate("(e) => e.scrollIntoView()")
            written.append(save(page, "patient_trends", args.out))

            page.goto(f"{base}/#/sessions/new?patient={ids['patient']}&protocol=max_effort")
            page.locator("#ns-template-apply").click()
            page.locator("#ns-templates").scroll_into_view_if_needed()
            written.append(save(page, "session_new_template", args.out))

            page.goto(f"{base}/api/v1/redoc")
            page.locator("[data-section-id^='operation/']").first.wait_for(timeout=30_000)
            written.append(save(page, "api_redoc", args.out))
            browser.close()
    finally:
        svc.close()
    for p in written:
        with Image.open(p) as im:
            print(f"{p.relative_to(OUT.parents[2])}  {im.width} x {im.height}  {p.stat().st_size / 1024:.0f} kB")


if __name__ == "__main__":
    main()

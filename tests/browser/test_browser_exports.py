"""The results page's Export menu (issue 20) in headless Chromium: it offers the formats that fit the session (C3D
only with markers or joint angles), the PDF report and the FHIR Bundle download as the files the server makes (a
PDF that pypdf reads, with its pages; a Bundle that ``fhir.resources`` parses), and a cart file that cannot be read
shows the 422's message naming the file, the row and the field.

Two short fast-clock sessions made once for the module: an FES trike identification (no markers, no joint
angles), and a device check on the default bench station (markers)."""

from __future__ import annotations

import io
import json
import time
import uuid
from pathlib import Path
from typing import Any, Iterator

import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def _run(api: Any, pid: int, **body: Any) -> int:
    r = api.post("/sessions", json={"patient_id": pid, "protocol": "device_check", "clock": "fast", "seed": 1,
                                    "params": {"tare_s": 0.5, "duration_s": 2}, **body})
    assert r.status_code == 201, r.text
    sid = int(r.json()["id"])
    api.post(f"/sessions/{sid}/start").raise_for_status()
    deadline = time.monotonic() + 60
    while (state := api.get(f"/sessions/{sid}").json()["state"]) != "completed":
        assert time.monotonic() < deadline, state
        time.sleep(0.2)
    return sid


@pytest.fixture(scope="module")
def sessions(server: LiveServer) -> Iterator[dict[str, int]]:
    api = server.client("clinician")
    try:
        r = api.post("/patients", json={"code": f"X{uuid.uuid4().hex[:6].upper()}", "paretic_side": "left",
                                        "body_mass_kg": 70.0})
        r.raise_for_status()
        pid = int(r.json()["id"])
        plain = _run(api, pid, protocol="fes_identification", preset="fes_trike_empty",
                     params={"rest_s": 0, "spin_up_s": 2, "prbs_s": 20, "coast_s": 0})
        yield {"plain": plain, "spatial": _run(api, pid)}
    finally:
        api.close()


def _menu(page: Page, server: LiveServer, sid: int, first: bool = True) -> None:
    if first:
        login(page, server, "clinician", f"#/sessions/{sid}/results")
    else:
        page.goto(f"{server.url}/#/sessions/{sid}/results")
    page.locator("#export-menu > summary").click()
    expect(page.locator("#export-pdf")).to_be_visible(timeout=15_000)


def test_export_menu_offers_what_fits_and_downloads_pdf_and_fhir(page: Page, server: LiveServer,
                                                                 sessions: dict[str, int], tmp_path: Path) -> None:
    from fhir.resources.R4B.bundle import Bundle
    from pypdf import PdfReader

    sid = sessions["plain"]
    _menu(page, server, sid)
    for lid in ("export-pdf", "export-bids", "export-fhir"):
        expect(page.locator(f"#{lid}")).to_be_visible()
    expect(page.locator("#export-c3d")).to_have_count(0)  # no markers, no joint angles: no C3D file
    expect(page.locator("#export-c3d-ma")).to_have_count(0)
    audit(page, "60_export_menu")

    with page.expect_download() as dl:
        page.locator("#export-pdf").click()
    assert dl.value.suggested_filename == f"session-{sid}-report.pdf"
    pdf = Path(dl.value.path()).read_bytes()
    assert pdf.startswith(b"%PDF-")
    reader = PdfReader(io.BytesIO(pdf))
    assert len(reader.pages) >= 2  # the summary on page 1, the detail from page 2
    first = reader.pages[0].extract_text()
    assert f"page 1 of {len(reader.pages)}" in first and "fes_identification" in first, first[:500]

    with page.expect_download() as dl:
        page.locator("#export-fhir").click()
    assert dl.value.suggested_filename == f"session-{sid}-fhir.json"
    data = json.loads(Path(dl.value.path()).read_text())
    bundle = Bundle.model_validate(data)
    assert bundle.type == "collection"
    kinds = [e.resource.get_resource_type() for e in bundle.entry or []]
    assert kinds[:2] == ["Patient", "Procedure"], kinds

    _menu(page, server, sessions["spatial"], first=False)  # markers: C3D in both event conventions
    expect(page.locator("#export-c3d")).to_have_attribute("href", f"/api/v1/sessions/{sessions['spatial']}"
                                                                   f"/export/c3d?events=vicon")
    expect(page.locator("#export-c3d-ma")).to_be_visible()


def test_bad_cart_file_shows_the_message_naming_file_row_and_field(page: Page, server: LiveServer,
                                                                  sessions: dict[str, int],
                                                                  tmp_path: Path) -> None:
    rows = ["t [s]\tV'O2 [mL/min]\tHR [1/min]"] + [f"{5.0 * i:.2f}\t{800 + i:.1f}\t90" for i in range(30)]
    rows[5] = rows[5].replace("804.0", "80x4")  # the 6th row of the file, as a spreadsheet counts them
    bad = tmp_path / "breaths.csv"
    bad.write_text("\n".join(rows) + "\n", encoding="utf-8")
    _menu(page, server, sessions["plain"])
    page.locator("#cart-file").set_input_files(str(bad))
    page.locator("#cart-upload").click()
    alert = page.locator("#cart-result [role=alert]")
    expect(alert).to_contain_text("breaths.csv", timeout=15_000)
    text = alert.inner_text()
    assert "row 6" in text and "V'O2" in text, text
    audit(page, "61_export_cart_error")

"""Dashboard upload of a recorded gait trial (CSV, and a broken file) through the real page and API."""

from __future__ import annotations

from pathlib import Path

import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import audit, login
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser
DATA = Path(__file__).resolve().parents[1] / "unit" / "analysis" / "data"


def test_upload_real_trial_and_a_broken_one(page: Page, server: LiveServer, tmp_path: Path) -> None:
    login(page, server, "researcher", "#/gait")
    expect(page.locator("h1")).to_have_text("Gait analysis of a recorded trial")
    # no file: the field says so
    page.locator("#ga-submit").click()
    expect(page.locator("#ga-file-error")).to_be_visible()
    page.locator("#ga-file").set_input_files(str(DATA / "gaitkit_parkinson_markers.csv"))
    page.locator("#ga-side").select_option("left")
    page.locator("#ga-submit").click()
    # the first analysis may start the sandbox worker (imports scipy, ezc3d: over 20 s on a loaded 2-core machine)
    expect(page.locator("#ga-summary h2")).to_contain_text("gait cycles (paretic left)", timeout=60_000)
    assert page.locator("#ga-cycles tbody tr").count() >= 1
    audit(page, "30_gait_upload_result")
    broken = tmp_path / "broken.csv"
    broken.write_text("t_s,LTOE_x,LTOE_y,LTOE_z\n0,1,2,3\n0.01,1,2,3\n")
    page.locator("#ga-file").set_input_files(str(broken))
    page.locator("#ga-submit").click()
    expect(page.locator("#ga-file-error")).to_contain_text("heel")
    expect(page.locator("#ga-summary")).to_have_count(0)


def test_lab_names_mapping_events_plot_and_export(page: Page, server: LiveServer, tmp_path: Path) -> None:
    """Issue 14: names no convention knows are refused with the markers found; a mapping in the form fixes it; the
    page shows the mapping used, the events over the heel/toe heights, the warnings of a one-stride trial, and
    exports the events as CSV."""
    text = (DATA / "ktk_walk_forceplate.csv").read_text()
    head, rest = text.split("\n", 1)
    trial = tmp_path / "lab.csv"
    trial.write_text(head.replace("LHEE_", "HeelA_").replace("RHEE_", "HeelB_") + "\n" + rest)
    login(page, server, "researcher", "#/gait")
    page.locator("#ga-file").set_input_files(str(trial))
    page.locator("#ga-submit").click()
    expect(page.locator("#ga-file-error")).to_contain_text("HeelA", timeout=60_000)
    page.locator("#ga-advanced summary").click()
    page.locator("#ga-map").fill("HeelA = LHEE\nHeelB = RHEE")
    page.locator("#ga-submit").click()
    expect(page.locator("#ga-summary h2")).to_contain_text("1 gait cycles (paretic left)", timeout=60_000)
    expect(page.locator("#ga-mapping")).to_contain_text("your mapping")
    expect(page.locator("#ga-warnings")).to_contain_text("complete left gait cycle")
    expect(page.locator("#ga-trial-indices")).to_contain_text("swings: paretic 2, non-paretic 1")
    expect(page.locator("#ga-chart canvas").first).to_be_visible()
    with page.expect_download() as dl:
        page.locator("#ga-export-csv").click()
    path = tmp_path / "events.csv"
    dl.value.save_as(path)
    assert path.read_text().startswith("record,side,kind,t_s")
    audit(page, "31_gait_upload_mapping")
    page.locator("#ga-map").fill("HeelA LHEE")
    page.locator("#ga-submit").click()
    expect(page.locator("#ga-map-error")).to_contain_text("lab name = LHEE")

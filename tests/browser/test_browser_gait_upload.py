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
    expect(page.locator("#ga-summary h2")).to_contain_text("gait cycles (paretic left)", timeout=20_000)
    assert page.locator("#ga-cycles tbody tr").count() >= 1
    audit(page, "30_gait_upload_result")
    broken = tmp_path / "broken.csv"
    broken.write_text("t_s,LTOE_x,LTOE_y,LTOE_z\n0,1,2,3\n0.01,1,2,3\n")
    page.locator("#ga-file").set_input_files(str(broken))
    page.locator("#ga-submit").click()
    expect(page.locator("#ga-file-error")).to_contain_text("heel")
    expect(page.locator("#ga-summary")).to_have_count(0)
